"""Example request bodies for the OpenAPI spec: examples/short_line.json where it exists."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "examples"
SHORT_LINE = EXAMPLES_DIR / "short_line.json"

INLINE_PLAN_REQUEST: dict[str, Any] = {
    "train": {"preset": "CRH380AL"},
    "line": {
        "length_m": 10_000,
        "speed_limits": [
            {"start_m": 0, "limit_kmh": 160},
            {"start_m": 1_500, "limit_kmh": 250},
            {"start_m": 8_000, "limit_kmh": 160},
        ],
        "gradients": [
            {"start_m": 0, "gradient_permille": 0},
            {"start_m": 3_000, "gradient_permille": 8},
            {"start_m": 6_000, "gradient_permille": -5},
        ],
    },
    "timetable": {"running_time_s": 320, "start_speed_kmh": 0, "end_speed_kmh": 0},
    "rail_conditions": [{"start_m": 4_000, "end_m": 7_000, "condition": "wet"}],
    "options": {"segment_length_m": 200},
}
"""A 10 km run with a wet stretch, for when examples/short_line.json is not shipped."""


def plan_request_example() -> dict[str, Any]:
    """examples/short_line.json, else the inline 10 km request."""
    if SHORT_LINE.is_file():
        example: dict[str, Any] = json.loads(SHORT_LINE.read_text(encoding="utf-8"))
        return example
    return INLINE_PLAN_REQUEST


def replan_request_example() -> dict[str, Any]:
    """Mid-line on the example line at 80 % of the limit, the wet stretch now 2 km longer."""
    request = plan_request_example()
    length_m = request["line"]["length_m"]
    position_m = length_m / 2
    limit_kmh = [
        s["limit_kmh"] for s in request["line"]["speed_limits"] if s["start_m"] <= position_m
    ]
    spans = [dict(s) for s in request.get("rail_conditions", [])]
    if spans:
        spans[-1]["end_m"] = min(spans[-1]["end_m"] + 2_000, length_m)
    return {
        "plan_id": "5f0c2d8e9b4a4e1f8a7b6c5d4e3f2a1b",
        "state": {
            "position_m": position_m,
            "speed_mps": round(0.8 * limit_kmh[-1] / 3.6, 1),
            "elapsed_s": request["timetable"]["running_time_s"] / 2,
        },
        "rail_conditions": spans,
    }


def simulate_request_examples() -> dict[str, dict[str, Any]]:
    """A stored plan on rail wetter than planned for, and the example line planned inline."""
    request = plan_request_example()
    length_m = request["line"]["length_m"]
    return {
        "stored_plan_wetter_rail": {
            "summary": "A stored plan on very low adhesion over the middle of the line",
            "value": {
                "plan_id": "5f0c2d8e9b4a4e1f8a7b6c5d4e3f2a1b",
                "rail_conditions": [
                    {
                        "start_m": round(0.3 * length_m),
                        "end_m": round(0.7 * length_m),
                        "condition": "very_low_adhesion",
                    }
                ],
                "anti_slip": True,
                "sample_s": 1.0,
            },
        },
        "inline_plan": {
            "summary": "Plan the example line, then track it on the plan's own conditions",
            "value": {"plan_request": request, "step_s": 0.01, "sample_s": 1.0},
        },
    }
