"""Figures of a plan (the plan page's panels) or of its closed-loop run, along the line."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from schemas.line import RailConditionSpan
from schemas.plan import PlanResponse
from schemas.simulate import SimulateResponse
from schemas.view import RouteView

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


REGIME_COLOURS = {
    "traction": "#ffb45c",
    "cruise": "#6fdc8c",
    "coast": "#8fc1ff",
    "brake": "#ff6b5e",
}
"""The regime bands, as the plan page draws them."""
NEUTRAL_COLOUR = "#9e9e9e"
MOTOR_HEADROOM = 1.15
"""The force axis reaches this multiple of the largest motor force (the dry adhesion limit, about
2.5 times the motor's, would squeeze it)."""


def _time_ticks(nodes: Any) -> tuple[list[float], list[str]]:
    """Positions (km) where the plan's clock passes round minutes, and their labels."""
    t, x = nodes.time_s, nodes.position_m
    total = t[-1] - t[0]
    every = next((s for s in (60, 120, 300, 600, 900, 1800, 3600) if total / s <= 12), 7200)
    ticks, labels = [], []
    k = 0
    s = every * -(-t[0] // every)
    while s <= t[-1]:
        while t[k] < s:
            k += 1
        ticks.append(x[k] / 1e3)
        labels.append(f"{int(s // 60)}:{int(s % 60):02d}")
        s += every
    return ticks, labels


def plot_plan(
    response: PlanResponse,
    path: str | Path,
    route: RouteView | None = None,
    *,
    creep: bool = False,
) -> None:
    """Write a figure of the plan to `path` (format from the suffix, e.g. .png or .svg).

    The panels of the plan page, sharing the position (km): speed, the limit under the train and
    the line's limit at the head (km/h) over the advice's regime bands, with the plan's clock on
    the top axis, stops and timing points; gradient (‰) and altitude (m) when `route` is given;
    motor, rail and pneumatic brake force with ±the adhesion limit (kN), the axis scaled to the
    motor; with `creep`, the creep speed from the true law and in the model (m/s). Non-dry rail
    and neutral sections are shaded on every panel.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Patch
    except ImportError as exc:
        raise RuntimeError(PLOT_EXTRA_HINT) from exc

    nodes = response.profile.nodes
    seg = response.profile.segments
    x_nodes = [p / 1e3 for p in nodes.position_m]
    stretches = _stretches(response)
    neutral = [(s.start_m, s.end_m) for s in route.neutral_sections] if route else []

    def steps(
        values: Sequence[float | None], scale: float = 1.0
    ) -> tuple[list[float], list[float]]:
        return _steps(seg.start_m, seg.end_m, values, scale)

    rows = ["speed", *(["gradient"] if route else []), "force", *(["creep"] if creep else [])]
    heights = {"speed": 4, "gradient": 1.6, "force": 2.6, "creep": 1.8}
    fig = Figure(figsize=(13, 2.2 + 1.55 * sum(heights[r] for r in rows)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), 1, sharex=True, height_ratios=[heights[r] for r in rows])
    ax = dict(zip(rows, axes if len(rows) > 1 else [axes], strict=True))

    ax_v = ax["speed"]
    for line in response.advice:
        ax_v.axvspan(
            line.start_m / 1e3,
            line.end_m / 1e3,
            ymin=0,
            ymax=0.07,
            color=REGIME_COLOURS[line.regime.value],
            lw=0,
            zorder=1,
        )
        ax_v.axvspan(
            line.start_m / 1e3,
            line.end_m / 1e3,
            color=REGIME_COLOURS[line.regime.value],
            alpha=0.16,
            lw=0,
            zorder=0,
        )
    limit_kmh = [3.6 * v for v in nodes.speed_limit_mps]
    ax_v.step(x_nodes, limit_kmh, where="post", color="#c0392b", lw=1.4, label="limit (train)")
    if route is not None:
        ax_v.plot(
            *steps(route.line_limit_kmh),
            color="#e67e73",
            lw=1.0,
            ls=":",
            label="line limit (head)",
        )
    speed_kmh = [3.6 * v for v in nodes.speed_mps]
    ax_v.plot(x_nodes, speed_kmh, color="#0b3d91", lw=2.0, label="speed", zorder=3)
    top = 1.12 * max(max(limit_kmh), max(speed_kmh))
    for stop in response.stops:
        ax_v.plot([stop.position_m / 1e3], [0.08 * top], "s", color="#2c3e50", ms=6, zorder=4)
        ax_v.annotate(
            f"{stop.name}\n{stop.arrival_s / 60:.1f}–{stop.departure_s / 60:.1f} min",
            (stop.position_m / 1e3, 0.86 * top),
            xytext=(4, 0),
            textcoords="offset points",
            fontsize=8,
            va="top",
        )
        ax_v.axvline(stop.position_m / 1e3, color="#2c3e50", lw=0.8, ls=":", zorder=2)
    for point in response.timing_points:
        ax_v.axvline(point.position_m / 1e3, color="#f39c12", lw=1.2, ls="--", zorder=2)
        window = "–".join(
            f"{t / 60:.1f}" for t in (point.earliest_s, point.latest_s) if t is not None
        )
        ax_v.annotate(
            f"{point.name}\n{point.time_s / 60:.1f} min"
            + (f" (window {window})" if window else ""),
            (point.position_m / 1e3, 0.95 * top),
            xytext=(4, -4),
            textcoords="offset points",
            fontsize=8,
            va="top",
        )
    ax_v.set_ylabel("speed (km/h)")
    ax_v.set_ylim(0, top)
    clock = ax_v.twiny()
    clock.set_xlim(x_nodes[0], x_nodes[-1])
    ticks, labels = _time_ticks(nodes)
    clock.set_xticks(ticks, labels, fontsize=8)
    clock.set_xlabel("planned time (min:s)", fontsize=9)

    if route is not None:
        ax_g = ax["gradient"]
        ax_g.plot(*steps(route.gradient_permille), color="#6d4c41", lw=1.3, label="gradient")
        ax_g.axhline(0, color="0.5", lw=0.6)
        ax_g.set_ylabel("gradient (‰)")
        ax_h = ax_g.twinx()
        ax_h.plot(x_nodes, route.altitude_m, color="#a1887f", lw=1.0, ls="--", label="altitude")
        ax_h.set_ylabel("altitude (m)")
        ax_g.legend(
            handles=[*ax_g.get_lines()[:1], *ax_h.get_lines()],
            loc="upper right",
            fontsize=8,
            ncols=2,
            framealpha=0.85,
        )

    ax_f = ax["force"]
    ax_f.plot(*steps(seg.motor_force_n, 1e-3), color="#d35400", lw=1.4, label="motor force")
    ax_f.plot(
        *steps(seg.adhesion_force_n, 1e-3), color="#8e44ad", lw=1.0, ls="--", label="rail force"
    )
    ax_f.plot(
        *steps(seg.mechanical_brake_force_n, 1e-3),
        color="#7f8c8d",
        lw=1.0,
        ls="-.",
        label="pneumatic brake",
    )
    ax_f.plot(
        *steps(seg.adhesion_limit_n, 1e-3), color="#2c7fb8", lw=1.0, ls=":", label="±adhesion limit"
    )
    ax_f.plot(*steps(seg.adhesion_limit_n, -1e-3), color="#2c7fb8", lw=1.0, ls=":")
    ax_f.axhline(0, color="0.5", lw=0.6)
    motor_kn = max(1.0, *(abs(f) / 1e3 for f in seg.motor_force_n))
    ax_f.set_ylim(-MOTOR_HEADROOM * motor_kn, MOTOR_HEADROOM * motor_kn)
    ax_f.set_ylabel("force at the rail (kN)")

    if creep:
        ax_c = ax["creep"]
        ax_c.plot(
            *steps(seg.creep_speed_mps), color="#8e44ad", lw=1.2, label="creep speed, true law"
        )
        ax_c.plot(
            *steps(seg.creep_speed_model_mps),
            color="#16a085",
            lw=1.0,
            ls="--",
            label="creep speed, model",
        )
        ax_c.axhline(0, color="0.5", lw=0.6)
        ax_c.set_ylabel("creep speed (m/s)")

    axes_list = list(ax.values())
    axes_list[-1].set_xlabel("position (km)")
    axes_list[-1].set_xlim(x_nodes[0], x_nodes[-1])
    for name, a in ax.items():
        _shade(a, stretches)
        for start, end in neutral:
            a.axvspan(start / 1e3, end / 1e3, color=NEUTRAL_COLOUR, alpha=0.35, lw=0, zorder=0)
        a.grid(True, lw=0.4, alpha=0.6)
        if name == "speed":
            bands = [Patch(color=c, label=r) for r, c in REGIME_COLOURS.items()]
            shaded = list(a.get_legend_handles_labels()[0])
            a.legend(
                handles=[*shaded, *bands]
                + (
                    [Patch(color=NEUTRAL_COLOUR, alpha=0.35, label="neutral section")]
                    if neutral
                    else []
                ),
                loc="lower center",
                bbox_to_anchor=(0.5, 0.1),
                fontsize=8,
                ncols=5,
                framealpha=0.85,
            )
        elif name != "gradient":
            a.legend(loc="upper right", fontsize=8, ncols=4, framealpha=0.85)

    fig.suptitle(
        f"{response.energy_kwh:.1f} kWh net ({response.traction_energy_kwh:.1f} traction, "
        f"{response.regenerated_energy_kwh:.1f} regenerated) · running time "
        f"{response.running_time_s:.0f} s · {len(response.advice)} advice lines · model "
        f"{response.model.value} ({response.accuracy.value}) · {response.segments} segments"
    )
    fig.savefig(Path(path), dpi=110)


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
