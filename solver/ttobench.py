"""TTOBench track and train JSON → `PlanRequest` (format: TTOBench `tracks/README.md`).

A train file gives each quantity as `{"unit": …, "value": …}` and the force envelopes as
`linear` (F ≤ k v + b) and `inverse` (F ≤ a / v + c) formulas; a track file gives stops and
"position + value" change lists. Everything is converted to SI units (speed limits in km/h).
"""

from __future__ import annotations

import math
import re
from typing import Any, TypeVar

from schemas.line import Curve, Gradient, Line, SpeedLimit, Timetable
from schemas.plan import PlanOptions, PlanRequest
from schemas.train import CurvePoint, PowerHyperbola, TrainSpec

Value = TypeVar("Value")

LENGTH_M = {"m": 1.0, "km": 1e3}
SPEED_KMH = {"km/h": 1.0, "m/s": 3.6}
SPEED_PER_MPS = {"m/s": 1.0, "km/h": 3.6}
"""A speed in the unit is this many times the speed in m/s."""
FORCE_N = {"N": 1.0, "kN": 1e3}
POWER_W = {"W": 1.0, "kW": 1e3, "MW": 1e6}
MASS_KG = {"kg": 1.0, "t": 1e3}
FRACTION = {"%": 0.01, "-": 1.0}
ACCELERATION_MPS2 = {"m/s^2": 1.0, "m/s²": 1.0}
GRADIENT_PERMILLE = {"permil": 1.0, "permille": 1.0, "‰": 1.0, "%": 10.0}
DAVIS_B = {"kN/(km/h)": 1e3 * 3.6, "N/(m/s)": 1.0}
DAVIS_C = {"kN/(km/h)^2": 1e3 * 3.6**2, "N/(m/s)^2": 1.0}

TRAIN_QUANTITIES: dict[str, tuple[str, dict[str, float], bool]] = {
    "mass": ("mass_kg", MASS_KG, True),
    "rho": ("rotating_mass_factor", FRACTION, False),
    "max traction force": ("max_traction_force_n", FORCE_N, True),
    "max traction power": ("max_traction_power_w", POWER_W, True),
    "max reg braking force": ("max_regen_force_n", FORCE_N, True),
    "max reg braking power": ("max_regen_power_w", POWER_W, True),
    "max pn braking force": ("max_mechanical_brake_force_n", FORCE_N, True),
    "max speed": ("max_speed_kmh", SPEED_KMH, True),
    "max deceleration": ("max_deceleration_mps2", ACCELERATION_MPS2, False),
    "rolling resistance r0": ("davis_a_n", FORCE_N, True),
    "rolling resistance r1": ("davis_b_n_per_mps", DAVIS_B, True),
    "rolling resistance r2": ("davis_c_n_per_mps2", DAVIS_C, True),
    "efficiency traction": ("traction_efficiency", FRACTION, False),
    "efficiency reg brake": ("regen_efficiency", FRACTION, False),
}
"""TTOBench key → (TrainSpec field, unit factors to the field's unit, required)."""

SAME_SPEED_MPS = 1e-6
"""Envelope breakpoints closer than this are one breakpoint (m/s)."""


def _factor(unit: object, units: dict[str, float], where: str) -> float:
    if not isinstance(unit, str) or unit not in units:
        raise ValueError(
            f"{where}: unit {unit!r} is not supported: give it in one of {', '.join(units)}"
        )
    return units[unit]


def _number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: {value!r} is not a number: give a plain JSON number")
    return float(value)


def _quantity(train: dict[str, Any], key: str, units: dict[str, float]) -> float:
    entry = train[key]
    if not isinstance(entry, dict) or "value" not in entry:
        raise ValueError(f'train "{key}" must be an object {{"unit": …, "value": …}}')
    return _number(entry["value"], f'train "{key}"') * _factor(
        entry.get("unit"), units, f'train "{key}"'
    )


def _formula_units(entry: dict[str, Any], where: str) -> tuple[float, float]:
    """N per force unit and speed units per m/s, from the `F(…)`, `v(…)` text (default kN, m/s)."""
    text = str(entry.get("formula", ""))
    force = re.search(r"\bF\s*\(([^)]*)\)", text)
    speed = re.search(r"\bv\s*\(([^)]*)\)", text)
    return (
        _factor(force.group(1).strip() if force else "kN", FORCE_N, f"{where} force"),
        _factor(speed.group(1).strip() if speed else "m/s", SPEED_PER_MPS, f"{where} speed"),
    )


def _param(params: object, name: str, where: str) -> float:
    if not isinstance(params, dict) or name not in params:
        raise ValueError(f"{where}: every params entry needs {name!r}")
    return _number(params[name], f"{where} {name}")


def _concave_curve(
    lines: list[tuple[float, float]], max_force_n: float, max_speed_mps: float, key: str
) -> list[CurvePoint]:
    """Breakpoints of min(max force, k v + b) over [0, max speed] (N, v in m/s)."""
    lines = [(0.0, max_force_n), *lines]
    slope, intercept = min(lines, key=lambda line: (line[1], line[0]))
    v = 0.0
    points = [CurvePoint(speed_mps=0.0, force_n=intercept)]
    while True:
        steeper = [(k, b) for k, b in lines if k < slope]
        if not steeper:
            break
        crossing, (k, b) = min(
            ((max((b - intercept) / (slope - k), v), (k, b)) for k, b in steeper),
            key=lambda c: (c[0], c[1][0]),
        )
        if crossing >= max_speed_mps:
            break
        if crossing - v > SAME_SPEED_MPS:
            points.append(CurvePoint(speed_mps=crossing, force_n=slope * crossing + intercept))
        v, slope, intercept = crossing, k, b
    end_force_n = slope * max_speed_mps + intercept
    if end_force_n < 0:
        raise ValueError(
            f'train "{key}": the force limit is {end_force_n / 1e3:g} kN at "max speed" '
            f"({max_speed_mps * 3.6:g} km/h): lower the max speed to where the force is positive"
        )
    if max_speed_mps - v > SAME_SPEED_MPS:
        points.append(CurvePoint(speed_mps=max_speed_mps, force_n=end_force_n))
    return points


def _envelope(
    train: dict[str, Any], key: str, max_force_n: float, max_power_w: float, max_speed_mps: float
) -> tuple[list[CurvePoint] | None, list[PowerHyperbola]]:
    """A TTOBench constraint formula list → concave curve (N vs m/s) and power hyperbolas."""
    lines: list[tuple[float, float]] = []
    hyperbolas: list[PowerHyperbola] = []
    for n, entry in enumerate(train.get(key, [])):
        where = f'train "{key}"[{n}]'
        if not isinstance(entry, dict):
            raise ValueError(f'{where} must be an object {{"type": …, "params": […]}}')
        force_n, speed = _formula_units(entry, where)
        kind = entry.get("type")
        if kind not in ("linear", "inverse"):
            raise ValueError(f'{where}: type {kind!r} is not supported: use "linear" or "inverse"')
        for params in entry.get("params", []):
            if kind == "linear":
                k, b = _param(params, "k", where), _param(params, "b", where)
                lines.append((k * force_n * speed, b * force_n))
                continue
            a, c = _param(params, "a", where), _param(params, "c", where)
            power_w, offset_n = a * force_n / speed, c * force_n
            if offset_n == 0 and math.isclose(power_w, max_power_w, rel_tol=1e-9):
                continue
            hyperbolas.append(PowerHyperbola(power_w=power_w, offset_n=offset_n))
    curve = _concave_curve(lines, max_force_n, max_speed_mps, key) if lines else None
    return curve, hyperbolas


def train_from_ttobench(train: dict[str, Any]) -> TrainSpec:
    """A TTOBench train file → `TrainSpec` (SI units; missing optional keys keep the defaults)."""
    missing = [k for k, (_, _, required) in TRAIN_QUANTITIES.items() if required and k not in train]
    if missing:
        raise ValueError(
            f"train file lacks {', '.join(repr(k) for k in missing)}: add them "
            '(each as {"unit": …, "value": …})'
        )
    fields: dict[str, Any] = {
        name: _quantity(train, key, units)
        for key, (name, units, _) in TRAIN_QUANTITIES.items()
        if key in train
    }
    name = train.get("metadata", {}).get("id")
    if isinstance(name, str):
        fields["name"] = name
    max_speed_mps = fields["max_speed_kmh"] / 3.6
    fields["traction_curve"], fields["traction_hyperbolas"] = _envelope(
        train,
        "max traction constraint formula",
        fields["max_traction_force_n"],
        fields["max_traction_power_w"],
        max_speed_mps,
    )
    fields["regen_curve"], fields["regen_hyperbolas"] = _envelope(
        train,
        "max braking constraint formula",
        fields["max_regen_force_n"],
        fields["max_regen_power_w"],
        max_speed_mps,
    )
    return TrainSpec(**fields)


def _changes(
    track: dict[str, Any], key: str, width: int, value_units: dict[str, float]
) -> tuple[list[tuple[float, list[Any]]], float]:
    """Rows of a "position + values" section as (position m, values), and the values' factor."""
    section = track[key]
    if not isinstance(section, dict) or not isinstance(section.get("values"), list):
        raise ValueError(f'track "{key}" must be an object with a "values" list')
    units = section.get("units", {})
    position_m = _factor(units.get("position", "m"), LENGTH_M, f'track "{key}" position')
    value_factors = {
        _factor(unit, value_units, f'track "{key}" {field}')
        for field, unit in units.items()
        if field != "position"
    }
    if len(value_factors) > 1:
        raise ValueError(f'track "{key}": give all values in one unit')
    rows: list[tuple[float, list[Any]]] = []
    for n, row in enumerate(section["values"]):
        if not isinstance(row, list) or len(row) != width:
            raise ValueError(f'track "{key}"["values"][{n}] must be a list of {width} items')
        position = _number(row[0], f'track "{key}"["values"][{n}] position') * position_m
        if rows and position <= rows[-1][0]:
            raise ValueError(
                f'track "{key}"["values"][{n}] is at {position:g} m, not after the entry before: '
                "sort the entries by position and drop duplicates"
            )
        rows.append((position, row[1:]))
    if not rows:
        raise ValueError(f'track "{key}" has no values: give at least one at position 0')
    return rows, value_factors.pop() if value_factors else 1.0


def _slice(
    changes: list[tuple[float, Value]], from_m: float, to_m: float, key: str
) -> list[tuple[float, Value]]:
    """The changes holding on [from_m, to_m), shifted to start at 0, equal neighbours merged."""
    if changes[0][0] > from_m:
        raise ValueError(
            f'track "{key}" starts at {changes[0][0]:g} m, after the from-stop at {from_m:g} m: '
            "the first entry must be at position 0"
        )
    held = [(0.0, value) for position, value in changes if position <= from_m][-1:]
    inside = [(position - from_m, value) for position, value in changes if from_m < position < to_m]
    merged: list[tuple[float, Value]] = []
    for start, value in held + inside:
        if not merged or value != merged[-1][1]:
            merged.append((start, value))
    return merged


def _radius_m(value: object, where: str) -> float:
    """|radius| of a curvature entry; straight track ("infinity") is inf."""
    if isinstance(value, str):
        if value.strip().lower().lstrip("+-") in ("infinity", "inf"):
            return math.inf
        raise ValueError(f'{where}: {value!r} is not a radius: give a number or "infinity"')
    radius = abs(_number(value, where))
    if radius == 0 or math.isnan(radius):
        raise ValueError(f'{where}: radius {value!r} is not valid: give "infinity" for straight')
    return radius


def _stop_m(stops: list[float], index: int, what: str) -> float:
    if not -len(stops) <= index < len(stops):
        raise ValueError(
            f"{what} = {index} is not a stop: the track has {len(stops)} stops "
            f"(indices 0 to {len(stops) - 1}, or negative from the end)"
        )
    return stops[index]


def line_from_ttobench(track: dict[str, Any], from_stop: int = 0, to_stop: int = -1) -> Line:
    """The `Line` between two stops of a TTOBench track (m, km/h, ‰; curves by |radius| in m)."""
    for key in ("stops", "speed limits"):
        if key not in track:
            raise ValueError(f'track file lacks "{key}": add it (see the TTOBench track format)')
    stops_section = track["stops"]
    stop_m = _factor(stops_section.get("unit", "m"), LENGTH_M, 'track "stops"')
    stops = [_number(s, 'track "stops"') * stop_m for s in stops_section.get("values", [])]
    from_m = _stop_m(stops, from_stop, "from_stop")
    to_m = _stop_m(stops, to_stop, "to_stop")
    if to_m <= from_m:
        raise ValueError(
            f"to_stop ({to_m:g} m) is not after from_stop ({from_m:g} m): "
            "give stops in the direction of the track"
        )

    rows, kmh = _changes(track, "speed limits", 2, SPEED_KMH)
    limits = [(s, _number(v[0], 'track "speed limits"') * kmh) for s, v in rows]
    gradients = [(0.0, 0.0)]
    if "gradients" in track:
        rows, permille = _changes(track, "gradients", 2, GRADIENT_PERMILLE)
        gradients = [(s, _number(g[0], 'track "gradients"') * permille) for s, g in rows]
    curves: list[tuple[float, float | None]] = []
    if "curvatures" in track:
        rows, radius_m = _changes(track, "curvatures", 3, LENGTH_M)
        for start, (r_start, r_end) in rows:
            where = f'track "curvatures" at {start:g} m'
            radius = min(_radius_m(r_start, where), _radius_m(r_end, where)) * radius_m
            curves.append((start, None if math.isinf(radius) else radius))

    return Line(
        length_m=to_m - from_m,
        speed_limits=[
            SpeedLimit(start_m=s, limit_kmh=v)
            for s, v in _slice(limits, from_m, to_m, "speed limits")
        ],
        gradients=[
            Gradient(start_m=s, gradient_permille=g)
            for s, g in _slice(gradients, from_m, to_m, "gradients")
        ],
        curves=[
            Curve(start_m=s, radius_m=r)
            for s, r in (_slice(curves, from_m, to_m, "curvatures") if curves else [])
        ],
    )


def request_from_ttobench(
    track: dict[str, Any],
    train: dict[str, Any],
    running_time_s: float,
    *,
    from_stop: int = 0,
    to_stop: int = -1,
    start_speed_kmh: float = 0.0,
    end_speed_kmh: float = 0.0,
    options: PlanOptions | None = None,
) -> PlanRequest:
    """A `PlanRequest` for a run between two stops of a TTOBench track (s, km/h)."""
    return PlanRequest(
        train=train_from_ttobench(train),
        line=line_from_ttobench(track, from_stop, to_stop),
        timetable=Timetable(
            running_time_s=running_time_s,
            start_speed_kmh=start_speed_kmh,
            end_speed_kmh=end_speed_kmh,
        ),
        options=options or PlanOptions(),
    )
