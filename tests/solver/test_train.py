"""The train model: its motor envelopes' branches and one model per distinct spec."""

from __future__ import annotations

import numpy as np

from solver.train import MODELS_KEPT, ON_GRID_STEP_MPS, Envelope, TrainModel
from tests.conftest import CRH380AL


def _brute_binding(env: Envelope, lo: float, hi: float) -> np.ndarray:
    """Which branches are the envelope at some of 4 001 speeds in [lo, hi] (lines, hyperbolas),
    but for a branch the same as an earlier one."""
    v = np.maximum(np.linspace(lo, hi, 4001), 1e-3)
    lines = env.slopes[:, None] * v[None, :] + env.intercepts[:, None]
    hyp = env.hyperbola_a[:, None] / v[None, :] + env.hyperbola_c[:, None]
    branches = np.concatenate([lines, hyp])
    seen = (branches <= branches.min(axis=0) * (1 + 1e-9) + 1e-6).any(axis=1)
    same = [(k0, c0) for k0, c0 in zip(env.slopes, env.intercepts, strict=True)]
    same += [(-a0, c0) for a0, c0 in zip(env.hyperbola_a, env.hyperbola_c, strict=True)]
    repeated = np.array([same[k] in same[:k] for k in range(len(same))])
    return seen & ~repeated


def test_branch_ranges_find_every_branch_that_is_the_envelope_in_an_interval() -> None:
    """Against dense sampling: every branch the samples see is found, and a branch found beyond
    them is the envelope within a grid step of the interval."""
    train = TrainModel.from_spec(CRH380AL)
    rng = np.random.default_rng(3)
    lo = rng.uniform(0.0, 95.0, 300)
    hi = lo + rng.exponential(8.0, 300)
    for env in (train.traction, train.regen):
        lines, hyps = env.binding_between(lo, hi)
        found = np.concatenate([lines, hyps])
        for j in range(len(lo)):
            seen = _brute_binding(env, lo[j], hi[j])
            assert not (seen & ~found[:, j]).any(), (lo[j], hi[j])
            wider = _brute_binding(env, max(lo[j] - 2 * ON_GRID_STEP_MPS, 0.0), hi[j] + 0.02)
            assert not (found[:, j] & ~wider).any(), (lo[j], hi[j])
        assert found.any(axis=0).all()  # some branch is the envelope everywhere


def test_one_model_per_distinct_spec() -> None:
    first = TrainModel.from_spec(CRH380AL)
    assert TrainModel.from_spec(CRH380AL.model_copy()) is first
    heavier = CRH380AL.model_copy(update={"mass_kg": CRH380AL.mass_kg + 1_000.0})
    other = TrainModel.from_spec(heavier)
    assert other is not first and other.mass_kg == first.mass_kg + 1_000.0
    for k in range(MODELS_KEPT):  # the oldest go first
        TrainModel.from_spec(CRH380AL.model_copy(update={"mass_kg": 300_000.0 + k}))
    assert TrainModel.from_spec(CRH380AL) is not first
