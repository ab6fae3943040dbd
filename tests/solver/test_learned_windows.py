"""Refined windows learned on one line start a refined plan on another (docs/model.md §3.5)."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.line import RailCondition
from schemas.replan import RunState
from solver.bounds import BANDS, SPEED_BAND_MPS, BoundsCache, LearnedWindows
from solver.planner import plan
from solver.replan import replan
from solver.runstate import StandingPlan
from solver.surrogates import REFINE_TARGET_ERR
from solver.train import TrainModel
from tests.conftest import failed_enforced_checks, make_request

MIXED = ((1_000.0, 4_000.0, "wet"),)


def test_learned_widths_are_kept_per_class_and_speed_band() -> None:
    speed = np.array([5.0, 7.0, 55.0, 58.0, 56.0])
    grip = np.array([False, False, False, False, True])
    learned = LearnedWindows.from_segments(
        speed,
        grip,
        np.array([0.02, 0.01, 0.004, 0.002, 0.0005]),
        np.array([0.2, 0.1, 0.04, 0.08, 0.001]),
        solves=7,
    )
    free = np.zeros(4, bool)
    psi, gamma = learned.at(np.array([6.0, 56.0, 30.0, 500.0]), free)
    assert psi[:2] == pytest.approx([0.015, 0.003])  # the band's median
    assert gamma[:2] == pytest.approx([0.15, 0.06])
    # An empty band takes the nearest seen: 30 m/s is nearer band 5 than band 0.
    assert psi[2] == pytest.approx(0.003) and psi[3] == pytest.approx(0.003)
    # At the grip: its own widths in every band, learned from the one segment there.
    psi_g, gamma_g = learned.at(np.array([6.0, 56.0]), np.ones(2, bool))
    assert psi_g == pytest.approx([0.0005, 0.0005]) and gamma_g == pytest.approx([0.001, 0.001])
    assert learned.psi_half.shape == (2, BANDS) and SPEED_BAND_MPS > 0


def test_a_refined_plan_on_another_line_starts_from_the_learned_windows() -> None:
    cache = BoundsCache()
    teacher = make_request(rail_conditions=MIXED, accuracy="refined")
    taught = plan(teacher, cache=cache).response
    assert taught.adhesion_accuracy is not None
    assert [b.windows_from_cache for b in taught.bounds] == [False, False]
    # Another line (other limits, gradients and wet stretch) in the same modes.
    pupil = make_request(
        limits=((0, 200), (4_000, 250)),
        gradients=((0, 0.0), (2_000, -8.0), (5_000, 6.0)),
        rail_conditions=((5_000.0, 9_000.0, "wet"),),
        running_time_s=310.0,
        accuracy="refined",
    )
    cold = plan(pupil, cache=BoundsCache()).response
    warm = plan(pupil, cache=cache).response
    assert cold.adhesion_accuracy is not None and warm.adhesion_accuracy is not None
    assert [b.windows_from_cache for b in warm.bounds] == [True, True]
    assert warm.adhesion_accuracy.err_max < REFINE_TARGET_ERR
    assert warm.adhesion_accuracy.solves_saved == max(
        taught.adhesion_accuracy.solves - warm.adhesion_accuracy.solves, 0
    )
    assert not failed_enforced_checks(warm)
    # Narrower windows tighten the relaxation: never below the cold plan's energy by more than
    # the solver's tolerance, and as close to it as the envelope's 1 %.
    assert warm.energy_kwh == pytest.approx(cold.energy_kwh, rel=2e-3)
    counts = cache.counts
    assert (counts.window_misses, counts.window_hits) == (2, 2)  # per mode: dry and wet
    assert counts.solves_saved == warm.adhesion_accuracy.solves_saved


def test_windows_of_another_safety_factor_are_not_taken() -> None:
    cache = BoundsCache()
    plan(make_request(rail_conditions=MIXED, accuracy="refined"), cache=cache)
    other = plan(
        make_request(rail_conditions=MIXED, accuracy="refined", safety_factor=0.8), cache=cache
    ).response
    assert [b.windows_from_cache for b in other.bounds] == [False, False]
    train = TrainModel.from_spec(make_request().train_spec)
    assert cache.windows(train, RailCondition.low_adhesion, 0.8) is not None  # learned for 0.8 now


def test_fast_plans_ask_nothing_of_the_learned_windows() -> None:
    cache = BoundsCache()
    fast = plan(make_request(rail_conditions=MIXED), cache=cache).response
    assert [b.windows_from_cache for b in fast.bounds] == [None, None]
    assert (cache.counts.window_hits, cache.counts.window_misses) == (0, 0)


def test_a_refined_replan_with_learned_windows_needs_fewer_solves() -> None:
    """Dry plan, then the rail wet ahead: the re-plan from the standing plan's tangents refines
    in fewer solves from windows learned on another line that braked on wet rail too than from
    the default ones."""
    cache = BoundsCache()
    # The teacher brakes on wet rail for its 140 km/h restriction at 6 km.
    plan(
        make_request(rail_conditions=((3_000.0, 8_000.0, "wet"),), accuracy="refined"), cache=cache
    )
    line = {
        "limits": ((0, 200), (4_000, 250)),
        "gradients": ((0, 0.0), (2_000, -8.0), (5_000, 6.0)),
        "running_time_s": 310.0,
        "accuracy": "refined",
    }
    dry = plan(make_request(**line), cache=BoundsCache())
    nodes = dry.response.profile.nodes
    k = int(np.argmin(np.abs(np.asarray(nodes.position_m) - 3_000.0)))
    state = RunState(
        position_m=nodes.position_m[k], speed_mps=nodes.speed_mps[k], elapsed_s=nodes.time_s[k]
    )
    wet = make_request(**line, rail_conditions=((5_000.0, 9_000.0, "wet"),))
    standing = StandingPlan.from_response(dry.response, dry.windows)
    out = {}
    for name, c in (("cold", BoundsCache()), ("warm", cache)):
        out[name] = replan(
            wet,
            state,
            plan_id=name,
            replanned_from="dry",
            time_limit_s=60.0,
            standing=standing,
            cache=c,
        ).response
    cold, warm = out["cold"].adhesion_accuracy, out["warm"].adhesion_accuracy
    assert cold is not None and warm is not None
    assert warm.err_max < REFINE_TARGET_ERR and cold.err_max < REFINE_TARGET_ERR
    assert warm.solves < cold.solves
    assert out["warm"].energy_kwh == pytest.approx(out["cold"].energy_kwh, rel=2e-3)
