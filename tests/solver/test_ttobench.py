"""TTOBench converter: units, stop slicing, curvatures, force envelopes, errors, bundled data."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from schemas import Curve, Gradient, PlanOptions, SpeedLimit, TrainSpec
from solver.planner import minimum_running_time
from solver.train import TrainModel
from solver.ttobench import line_from_ttobench, request_from_ttobench, train_from_ttobench

TTOBENCH_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ttobench"

TRAIN: dict[str, Any] = {
    "metadata": {"id": "tiny_emu"},
    "mass": {"unit": "kg", "value": 200_000.0},
    "rho": {"unit": "%", "value": 8.0},
    "max traction force": {"unit": "kN", "value": 200.0},
    "max traction power": {"unit": "kW", "value": 3_000.0},
    "max reg braking force": {"unit": "kN", "value": 150.0},
    "max reg braking power": {"unit": "kW", "value": 4_000.0},
    "max pn braking force": {"unit": "kN", "value": 250.0},
    "max speed": {"unit": "km/h", "value": 160},
    "rolling resistance r0": {"unit": "kN", "value": 2.0},
    "rolling resistance r1": {"unit": "kN/(km/h)", "value": 0.01},
    "rolling resistance r2": {"unit": "kN/(km/h)^2", "value": 0.0005},
}

TRACK: dict[str, Any] = {
    "metadata": {"id": "tiny_line"},
    "stops": {"unit": "m", "values": [0.0, 1_000.0, 3_000.0, 6_000.0]},
    "speed limits": {
        "units": {"position": "m", "velocity": "km/h"},
        "values": [[0.0, 80], [500.0, 120], [2_500.0, 100], [4_000.0, 60]],
    },
    "gradients": {
        "units": {"position": "m", "slope": "permil"},
        "values": [[0.0, 0.0], [1_000.0, 5.0], [2_000.0, -3.0], [3_000.0, 2.0]],
    },
}

KMH = 1 / 3.6
LINEAR = "F <= k * v + b. F(kN). v(m/s)"
INVERSE = "F <= a / v + c. F(kN). v(m/s)"


def train_with(**entries: Any) -> dict[str, Any]:
    """The tiny train with some TTOBench keys replaced (underscores stand for spaces)."""
    train = copy.deepcopy(TRAIN)
    train.update({key.replace("_", " "): value for key, value in entries.items()})
    return train


def test_train_units_are_converted_to_si() -> None:
    spec = train_from_ttobench(TRAIN)
    assert spec.name == "tiny_emu"
    assert spec.mass_kg == 200_000
    assert spec.rotating_mass_factor == pytest.approx(0.08)
    assert spec.max_traction_force_n == pytest.approx(200e3)
    assert spec.max_traction_power_w == pytest.approx(3e6)
    assert spec.max_regen_force_n == pytest.approx(150e3)
    assert spec.max_regen_power_w == pytest.approx(4e6)
    assert spec.max_mechanical_brake_force_n == pytest.approx(250e3)
    assert spec.max_speed_kmh == 160
    assert spec.davis_a_n == pytest.approx(2e3)
    assert spec.davis_b_n_per_mps == pytest.approx(0.01e3 * 3.6)
    assert spec.davis_c_n_per_mps2 == pytest.approx(0.0005e3 * 3.6**2)
    assert spec.traction_curve is None and spec.regen_curve is None


def test_optional_keys_keep_the_defaults_or_are_converted() -> None:
    defaults = TrainSpec.model_fields
    spec = train_from_ttobench(TRAIN)
    assert spec.traction_efficiency == defaults["traction_efficiency"].default
    assert spec.regen_efficiency == defaults["regen_efficiency"].default
    assert spec.max_deceleration_mps2 is None
    given = train_with(
        efficiency_traction={"unit": "%", "value": 90.0},
        efficiency_reg_brake={"unit": "%", "value": 65.0},
        max_deceleration={"unit": "m/s^2", "value": 0.8},
    )
    spec = train_from_ttobench(given)
    assert spec.traction_efficiency == pytest.approx(0.90)
    assert spec.regen_efficiency == pytest.approx(0.65)
    assert spec.max_deceleration_mps2 == pytest.approx(0.8)


def test_other_units_are_honoured() -> None:
    spec = train_from_ttobench(
        train_with(
            mass={"unit": "t", "value": 200.0},
            max_traction_power={"unit": "MW", "value": 3.0},
            rolling_resistance_r1={"unit": "N/(m/s)", "value": 36.0},
            max_speed={"unit": "m/s", "value": 40.0},
        )
    )
    assert spec.mass_kg == pytest.approx(200e3)
    assert spec.max_traction_power_w == pytest.approx(3e6)
    assert spec.davis_b_n_per_mps == pytest.approx(36.0)
    assert spec.max_speed_kmh == pytest.approx(144.0)


def crh_style_train() -> dict[str, Any]:
    """A train whose envelopes are written like the CRH380AL's (kN, v in m/s)."""
    return train_with(
        max_traction_force={"unit": "kN", "value": 520.0},
        max_traction_power={"unit": "kW", "value": 19_418.1},
        max_reg_braking_force={"unit": "kN", "value": 509.6},
        max_reg_braking_power={"unit": "kW", "value": 33_033.0},
        max_speed={"unit": "km/h", "value": 300},
        max_traction_constraint_formula=[
            {
                "type": "linear",
                "formula": LINEAR,
                "params": [{"k": -2.52, "b": 555.0}, {"k": -6.6737, "b": 728.194}],
            },
            {"type": "inverse", "formula": INVERSE, "params": [{"a": 19_418.1, "c": 0.0}]},
        ],
        max_braking_constraint_formula=[
            {"type": "linear", "formula": LINEAR, "params": [{"k": -1.787, "b": 544.34}]},
            {
                "type": "inverse",
                "formula": INVERSE,
                "params": [{"a": 42_942.9, "c": -121.0}, {"a": 33_033.0, "c": 0.0}],
            },
        ],
    )


def test_formulas_reproduce_the_minimum_of_their_branches() -> None:
    spec = train_from_ttobench(crh_style_train())
    model = TrainModel.from_spec(spec)
    v = np.array([0.0, 5.0, 13.0, 14.5, 30.0, 41.0, 42.5, 60.0, 300 * KMH])
    traction_kn = np.minimum.reduce(
        [
            np.full_like(v, 520.0),
            555 - 2.52 * v,
            728.194 - 6.6737 * v,
            19_418.1 / np.maximum(v, 1e-9),
        ]
    )
    regen_kn = np.minimum.reduce(
        [
            np.full_like(v, 509.6),
            544.34 - 1.787 * v,
            42_942.9 / np.maximum(v, 1e-9) - 121,
            33_033 / np.maximum(v, 1e-9),
        ]
    )
    np.testing.assert_allclose(model.traction.limit(v), 1e3 * traction_kn, rtol=1e-9)
    np.testing.assert_allclose(model.regen.limit(v), 1e3 * regen_kn, rtol=1e-9)
    assert [p.speed_mps for p in spec.traction_curve or []] == pytest.approx(
        [0.0, 35 / 2.52, 173.194 / 4.1537, 300 * KMH]
    )
    assert spec.traction_hyperbolas == []
    assert [(h.power_w, h.offset_n) for h in spec.regen_hyperbolas] == [(42_942.9e3, -121e3)]


def test_redundant_and_concurrent_lines_give_a_concave_curve() -> None:
    # All three sloped lines meet the 200 kN maximum at v = 20 m/s; 400 - v never binds.
    lines = [
        {"k": -2.0, "b": 240.0},
        {"k": -1.0, "b": 220.0},
        {"k": -3.0, "b": 260.0},
        {"k": -1.0, "b": 400.0},
    ]
    train = train_with(
        max_traction_constraint_formula=[{"type": "linear", "formula": LINEAR, "params": lines}]
    )
    spec = train_from_ttobench(train)
    points = [(p.speed_mps, p.force_n) for p in spec.traction_curve or []]
    expected = [(0, 200e3), (20, 200e3), (160 * KMH, 260e3 - 3e3 * 160 * KMH)]
    np.testing.assert_allclose(points, expected, rtol=1e-9)


def test_formula_units_in_km_per_h_are_honoured() -> None:
    train = train_with(
        max_traction_constraint_formula=[
            {
                "type": "linear",
                "formula": "F <= k * v + b. F(kN). v(km/h)",
                "params": [{"k": -1.0, "b": 250.0}],
            },
            {
                "type": "inverse",
                "formula": "F <= a / v + c. F(N). v(km/h)",
                "params": [{"a": 7.2e6, "c": 0.0}],
            },
        ]
    )
    spec = train_from_ttobench(train)
    v = np.array([10.0, 30.0, 44.0])
    expected = np.minimum.reduce([np.full_like(v, 200e3), 250e3 - 3.6e3 * v, 2e6 / v, 3e6 / v])
    np.testing.assert_allclose(TrainModel.from_spec(spec).traction.limit(v), expected, rtol=1e-9)


@pytest.mark.parametrize(
    ("entries", "match"),
    [
        ({"max_traction_force": {"unit": "lbf", "value": 45.0}}, "max traction force"),
        ({"mass": {"value": 2e5}}, "mass"),
        ({"rho": 6.0}, "rho"),
        (
            {"max_braking_constraint_formula": [{"type": "cubic", "params": []}]},
            "max braking constraint formula",
        ),
        (
            {"max_traction_constraint_formula": [{"type": "linear", "params": [{"k": -1.0}]}]},
            "'b'",
        ),
        (
            {
                "max_traction_constraint_formula": [
                    {"type": "linear", "params": [{"k": -5.0, "b": 200.0}]}
                ]
            },
            "max speed",
        ),
        (
            {
                "max_traction_constraint_formula": [
                    {"type": "linear", "formula": "F <= k v + b. F(kN). v(mph)", "params": []}
                ]
            },
            "mph",
        ),
    ],
)
def test_bad_train_entries_raise(entries: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        train_from_ttobench(train_with(**entries))


def test_missing_train_keys_are_named() -> None:
    train = copy.deepcopy(TRAIN)
    del train["mass"], train["max pn braking force"]
    with pytest.raises(ValueError, match="'mass', 'max pn braking force'"):
        train_from_ttobench(train)


def test_line_between_inner_stops_is_shifted_and_sliced() -> None:
    line = line_from_ttobench(TRACK, 1, 2)
    assert line.length_m == 2_000
    assert line.speed_limits == [
        SpeedLimit(start_m=0, limit_kmh=120),
        SpeedLimit(start_m=1_500, limit_kmh=100),
    ]
    # The gradient starting exactly at the from-stop holds from 0; the one at the to-stop is out.
    assert line.gradients == [
        Gradient(start_m=0, gradient_permille=5),
        Gradient(start_m=1_000, gradient_permille=-3),
    ]
    assert line.curves == []


def test_negative_stop_indices_count_from_the_end() -> None:
    line = line_from_ttobench(TRACK, -2, -1)
    assert line.length_m == 3_000
    assert [(s.start_m, s.limit_kmh) for s in line.speed_limits] == [(0, 100), (1_000, 60)]
    assert line_from_ttobench(TRACK).length_m == 6_000


def test_missing_gradients_mean_level_track() -> None:
    track = {key: value for key, value in TRACK.items() if key != "gradients"}
    assert line_from_ttobench(track).gradients == [Gradient(start_m=0, gradient_permille=0)]


def test_curvatures_take_the_tighter_absolute_radius_and_merge() -> None:
    track = copy.deepcopy(TRACK)
    track["curvatures"] = {
        "values": [
            [0.0, "infinity", "infinity"],
            [200.0, "infinity", 800.0],  # clothoid into the curve: its tightest radius
            [300.0, -800.0, -800.0],  # left turn, same radius: merged
            [500.0, 800.0, 800.0],
            [700.0, math.inf, "Infinity"],
            [1_200.0, 1_500.0, 600.0],
            [1_400.0, "infinity", "infinity"],
        ]
    }
    assert line_from_ttobench(track).curves == [
        Curve(start_m=0, radius_m=None),
        Curve(start_m=200, radius_m=800),
        Curve(start_m=700, radius_m=None),
        Curve(start_m=1_200, radius_m=600),
        Curve(start_m=1_400, radius_m=None),
    ]
    assert line_from_ttobench(track, 1, 2).curves == [
        Curve(start_m=0, radius_m=None),
        Curve(start_m=200, radius_m=600),
        Curve(start_m=400, radius_m=None),
    ]


def bad_track(**sections: Any) -> dict[str, Any]:
    track = copy.deepcopy(TRACK)
    track.update({key.replace("_", " "): value for key, value in sections.items()})
    return track


@pytest.mark.parametrize(
    ("track", "stops", "match"),
    [
        (TRACK, (0, 4), "to_stop = 4 is not a stop"),
        (TRACK, (2, 1), "not after from_stop"),
        (bad_track(speed_limits={"values": [[0.0, 80], [0.0, 90]]}), (0, -1), "sort"),
        (
            bad_track(speed_limits={"units": {"velocity": "mph"}, "values": [[0.0, 50]]}),
            (0, -1),
            "mph",
        ),
        (bad_track(gradients={"values": [[100.0, 2.0]]}), (0, -1), "position 0"),
        (bad_track(curvatures={"values": [[0.0, "straight", "straight"]]}), (0, -1), "infinity"),
        (bad_track(curvatures={"values": [[0.0, 500.0]]}), (0, -1), "3 items"),
        ({"stops": TRACK["stops"]}, (0, -1), "speed limits"),
    ],
)
def test_bad_tracks_raise(track: dict[str, Any], stops: tuple[int, int], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        line_from_ttobench(track, *stops)


def test_request_carries_timetable_and_options() -> None:
    options = PlanOptions(model="conventional", segments=50)
    request = request_from_ttobench(
        TRACK, TRAIN, 300.0, from_stop=1, to_stop=3, start_speed_kmh=3.6, options=options
    )
    assert request.line.length_m == 5_000
    assert request.timetable.running_time_s == 300
    assert request.timetable.start_speed_kmh == 3.6
    assert request.timetable.end_speed_kmh == 0
    assert request.options == options
    assert request.train_spec.name == "tiny_emu"


@pytest.fixture(scope="module")
def ttobench() -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """The TTOBench tracks and trains by file stem; skips when the data are not there."""
    if not TTOBENCH_DIR.is_dir():
        pytest.skip(f"TTOBench data not found at {TTOBENCH_DIR}")

    def load(kind: str) -> dict[str, dict[str, Any]]:
        return {
            p.stem: json.loads(p.read_text()) for p in sorted((TTOBENCH_DIR / kind).glob("*.json"))
        }

    return load("tracks"), load("trains")


def test_every_ttobench_track_converts_with_every_train(
    ttobench: tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]],
) -> None:
    tracks, trains = ttobench
    assert tracks and trains
    for track_id, track in tracks.items():
        for train_id, train in trains.items():
            request = request_from_ttobench(track, train, 3_600.0)
            stops = track["stops"]["values"]
            assert request.line.length_m == pytest.approx(stops[-1] - stops[0]), (
                track_id,
                train_id,
            )


def test_ttobench_minimum_running_time_is_finite(
    ttobench: tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]],
) -> None:
    tracks, trains = ttobench
    request = request_from_ttobench(
        tracks["00_var_speed_limit_100"],
        trains["NL_Intercity_VIRM6"],
        3_600.0,
        options=PlanOptions(model="conventional", segment_length_m=200),
    )
    t_min = minimum_running_time(request)
    # Above the time at the speed limits alone, well below the benchmark's 1541 s.
    assert 38_531 / (140 * KMH) + 10_000 / (100 * KMH) < t_min < 1_541
