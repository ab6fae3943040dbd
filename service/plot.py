"""Figures of a plan or of its closed-loop run: speed, creep and forces along the line."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from schemas.line import RailConditionSpan
from schemas.plan import PlanResponse
from schemas.simulate import SimulateResponse

PLOT_EXTRA_HINT = "install the plot extra: pip install -e '.[plot]'"

_CONDITION_COLOURS = {
    "dry_medium": "#fde9b5",
    "dry_low": "#fbd38d",
    "low_adhesion": "#b9d7f0",
    "very_low_adhesion": "#8fbce6",
    "extremely_low_adhesion": "#6a9fd6",
}


def _stretches(response: PlanResponse) -> list[tuple[float, float, str]]:
    """Non-dry stretches (start m, end m, condition), neighbouring segments merged."""
    seg = response.profile.segments
    out: list[tuple[float, float, str]] = []
    for start, end, condition in zip(seg.start_m, seg.end_m, seg.rail_condition, strict=True):
        cond = condition.value
        if cond == "dry":
            continue
        if out and out[-1][2] == cond and abs(out[-1][1] - start) < 1e-6:
            out[-1] = (out[-1][0], end, cond)
        else:
            out.append((start, end, cond))
    return out


def _shade(ax: Any, stretches: list[tuple[float, float, str]]) -> None:
    labelled: set[str] = set()
    for start, end, cond in stretches:
        label = None
        if cond not in labelled:
            labelled.add(cond)
            label = "wet (low_adhesion)" if cond == "low_adhesion" else cond
        ax.axvspan(
            start / 1e3,
            end / 1e3,
            color=_CONDITION_COLOURS.get(cond, "#cccccc"),
            alpha=0.45,
            lw=0,
            label=label,
            zorder=0,
        )


def _steps(
    starts_m: Sequence[float],
    ends_m: Sequence[float],
    values: Sequence[float | None],
    scale: float = 1.0,
) -> tuple[list[float], list[float]]:
    """A per-segment value as a staircase over each segment (km, value × scale; null as a gap)."""
    xs: list[float] = []
    ys: list[float] = []
    for a, b, v in zip(starts_m, ends_m, values, strict=True):
        y = float("nan") if v is None else scale * v
        xs += [a / 1e3, b / 1e3]
        ys += [y, y]
    return xs, ys


def plot_plan(response: PlanResponse, path: str | Path) -> None:
    """Write a figure of the plan to `path` (format from the suffix, e.g. .png or .svg).

    Axes share the position (km): speed, limit and wheel speed (km/h); creep speed from the true
    law and in the model (m/s); motor force, adhesion force and ±adhesion limit (kN). Non-dry rail
    stretches are shaded on every axis.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RuntimeError(PLOT_EXTRA_HINT) from exc

    nodes = response.profile.nodes
    seg = response.profile.segments
    x_nodes = [p / 1e3 for p in nodes.position_m]

    stretches = _stretches(response)

    def steps(
        values: Sequence[float | None], scale: float = 1.0
    ) -> tuple[list[float], list[float]]:
        return _steps(seg.start_m, seg.end_m, values, scale)

    fig = Figure(figsize=(12, 9), layout="constrained")
    FigureCanvasAgg(fig)
    ax_v, ax_c, ax_f = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 3])

    limit_kmh = [3.6 * v for v in nodes.speed_limit_mps]
    ax_v.plot(x_nodes, limit_kmh, color="#c0392b", lw=1.2, label="speed limit")
    speed_kmh = [3.6 * v for v in nodes.speed_mps]
    ax_v.plot(x_nodes, speed_kmh, color="#1f4e79", lw=1.6, label="speed")
    # Rim speed varies with the train's speed inside a segment: drawn through the mid-points.
    x_mid = [(a + b) / 2e3 for a, b in zip(seg.start_m, seg.end_m, strict=True)]
    rim_kmh = [float("nan") if v is None else 3.6 * v for v in seg.wheel_speed_mps]
    ax_v.plot(x_mid, rim_kmh, color="#e67e22", lw=0.9, ls="--", label="wheel rim speed")
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_ylim(bottom=0)

    ax_c.plot(*steps(seg.creep_speed_mps), color="#8e44ad", lw=1.2, label="creep speed, true law")
    ax_c.plot(
        *steps(seg.creep_speed_model_mps),
        color="#16a085",
        lw=1.0,
        ls="--",
        label="creep speed, model",
    )
    ax_c.axhline(0, color="0.5", lw=0.6)
    ax_c.set_ylabel("creep speed (m/s)")

    ax_f.plot(*steps(seg.motor_force_n, 1e-3), color="#1f4e79", lw=1.2, label="motor force")
    ax_f.plot(
        *steps(seg.adhesion_force_n, 1e-3), color="#27ae60", lw=1.0, ls="--", label="adhesion force"
    )
    ax_f.plot(
        *steps(seg.adhesion_limit_n, 1e-3), color="#c0392b", lw=0.9, ls=":", label="±adhesion limit"
    )
    ax_f.plot(*steps(seg.adhesion_limit_n, -1e-3), color="#c0392b", lw=0.9, ls=":")
    ax_f.axhline(0, color="0.5", lw=0.6)
    ax_f.set_ylabel("force at the rail (kN)")
    ax_f.set_xlabel("position (km)")
    ax_f.set_xlim(x_nodes[0], x_nodes[-1])

    # The speed panel is empty near 0 km/h away from the stops; the others place their own.
    for ax, loc in ((ax_v, "lower center"), (ax_c, "best"), (ax_f, "best")):
        _shade(ax, stretches)
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.legend(loc=loc, fontsize=8, ncols=2, framealpha=0.85)

    fig.suptitle(
        f"{response.energy_kwh:.1f} kWh net ({response.traction_energy_kwh:.1f} traction, "
        f"{response.regenerated_energy_kwh:.1f} regenerated) · running time "
        f"{response.running_time_s:.0f} s · model {response.model.value} "
        f"({response.accuracy.value}) · {response.segments} segments"
    )
    fig.savefig(Path(path), dpi=120)


def plot_simulation(
    response: SimulateResponse,
    path: str | Path,
    rail_conditions: Sequence[RailConditionSpan] = (),
    peak_creep_mps: float | None = None,
) -> None:
    """Write a figure of a closed-loop run to `path` (format from the suffix).

    Axes share the position (km): plan, train and wheel rim speed (km/h); creep speed (m/s) with
    ±`peak_creep_mps`; motor and adhesion force and the pneumatic brake (kN). The non-dry
    `rail_conditions` the run met are shaded.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RuntimeError(PLOT_EXTRA_HINT) from exc

    ser = response.series
    x = [p / 1e3 for p in ser.position_m]
    stretches = [
        (s.start_m, s.end_m, s.condition.value)
        for s in rail_conditions
        if s.condition.value != "dry"
    ]

    fig = Figure(figsize=(12, 8), layout="constrained")
    FigureCanvasAgg(fig)
    ax_v, ax_c, ax_f = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 2])
    kmh = [("reference_speed_mps", "plan", "k", ":"), ("speed_mps", "train", "#1f4e79", "-")]
    kmh.append(("wheel_speed_mps", "wheel rim", "#e67e22", "--"))
    for name, label, colour, style in kmh:
        values = [3.6 * v for v in getattr(ser, name)]
        ax_v.plot(x, values, color=colour, ls=style, lw=1.1, label=label)
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_ylim(bottom=0)

    ax_c.plot(x, ser.creep_speed_mps, color="#8e44ad", lw=0.9, label="creep speed")
    if peak_creep_mps is not None:
        for sign, peak_label in ((1, "±peak creep"), (-1, None)):
            ax_c.axhline(sign * peak_creep_mps, color="#c0392b", lw=0.8, ls="--", label=peak_label)
        if max((abs(c) for c in ser.creep_speed_mps), default=0.0) > 5 * peak_creep_mps:
            ax_c.set_yscale("symlog", linthresh=peak_creep_mps)
    ax_c.set_ylabel("creep speed (m/s)")

    forces = [
        ("motor_force_n", "motor force", "#1f4e79", "-"),
        ("adhesion_force_n", "adhesion force", "#27ae60", "--"),
        ("mechanical_brake_force_n", "pneumatic brake", "#7f8c8d", ":"),
    ]
    for name, label, colour, style in forces:
        values = [1e-3 * f for f in getattr(ser, name)]
        ax_f.plot(x, values, color=colour, ls=style, lw=1.0, label=label)
    ax_f.axhline(0, color="0.5", lw=0.6)
    ax_f.set_ylabel("force at the rail (kN)")
    ax_f.set_xlabel("position (km)")
    if x:
        ax_f.set_xlim(x[0], x[-1])

    for ax in (ax_v, ax_c, ax_f):
        _shade(ax, stretches)
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.legend(loc="best", fontsize=8, ncols=2, framealpha=0.85)

    r = response
    fig.suptitle(
        f"{r.energy_kwh:.1f} kWh net · arrival {r.arrival_time_s:.1f} s ({r.delay_s:+.1f} s) · "
        f"slip {r.slip_time_s:.1f} s in {r.slip_events} events · anti-slip "
        f"{'on' if r.anti_slip else 'off'}"
    )
    fig.savefig(Path(path), dpi=100)
