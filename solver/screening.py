"""Which segments carry the force-limit rows: where a reference plan pulls or brakes near a limit.

The motor envelope at the mean and at the node speeds, the pneumatic limit and all-axle braking
(docs/model.md §2.5–2.7, §3.3) bind only where the train pulls or brakes hard; elsewhere they
are a fifth of the program's rows and about a tenth of Clarabel's time. A program placed at a
reference plan (a guide, the standing plan) carries them on the segments where that plan loads
a limit to `LOADED_SHARE`, on its first `REACH_M`, and within `REACH_M` of those; it sets the
others aside. A plan that crosses a row set aside is solved again with the rows of the segments
it crossed on (and their reach), and one that crosses again then with every row: a plan that
crosses none is the optimum of the program with every row, whose other rows it meets.
"""

from __future__ import annotations

import numpy as np

from solver.adhesion import adhesion_coefficient_max
from solver.mesh import Mesh
from solver.train import G, TrainModel

LOADED_SHARE = 0.5
"""A segment whose reference force reaches this share of its traction or regeneration envelope,
or of the powered axles' grip k μ_max W g, carries the force-limit rows."""
REACH_M = 1_000.0
"""Segments within this distance (m) of a loaded one carry them too: the fine plan's changes of
regime move by a guide segment or two from the reference's."""
CROSS_TOL = 1e-6
"""A row set aside is crossed when the plan exceeds it by more than this (scaled force, F0)."""


def loaded_segments(
    mesh: Mesh,
    train: TrainModel,
    speed_mps: np.ndarray,
    force_n: np.ndarray,
    safety_factor: float | None = None,
) -> np.ndarray:
    """Segments that carry the force-limit rows (mask), from a reference's speed (m/s) and rail
    force (N) per segment; `safety_factor` k adds the grip criterion (adhesion model)."""
    loaded = (force_n >= LOADED_SHARE * train.traction.limit(speed_mps)) | (
        -force_n >= LOADED_SHARE * train.regen.limit(speed_mps)
    )
    if safety_factor is not None:
        mu = adhesion_coefficient_max(speed_mps, mesh.conditions)
        grip_n = safety_factor * mu * train.powered_mass_kg * G
        loaded |= np.abs(force_n) >= LOADED_SHARE * grip_n
    # The start: a re-plan's train leaves the reference there (its state, its new conditions).
    loaded |= mesh.nodes_m[1:] - mesh.nodes_m[0] <= REACH_M
    return within_reach(mesh, loaded)


def within_reach(mesh: Mesh, segments: np.ndarray) -> np.ndarray:
    """The segments whose midpoint lies within `REACH_M` of a marked segment's (mask)."""
    mid = 0.5 * (mesh.nodes_m[:-1] + mesh.nodes_m[1:])
    marked = mid[segments]
    if not len(marked):
        return np.zeros(mesh.n, bool)
    after = np.minimum(np.searchsorted(marked, mid), len(marked) - 1)
    before = np.maximum(after - 1, 0)
    nearest = np.minimum(np.abs(mid - marked[before]), np.abs(mid - marked[after]))
    return nearest <= REACH_M
