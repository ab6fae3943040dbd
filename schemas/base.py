"""Shared pydantic configuration and helpers for the wire models."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

MAX_LIST_LENGTH = 10_000
"""Cap on every list in a request (speed limits, gradients, curve points, …)."""

MAX_SEGMENTS = 20_000
"""Cap on the number of mesh segments a request may ask for."""

PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFinite = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class WireModel(BaseModel):
    """Base of every wire model: unknown fields and NaN/inf are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class RequestModel(WireModel):
    """Base of the request models: strict types, so that what the schema says is what passes.

    No `true` for a number, no `"2"` for an integer; enum fields take their values as strings
    (they are declared `strict=False`).
    """

    model_config = ConfigDict(strict=True)


def check_change_points(starts: Sequence[float], what: str) -> None:
    """Check a "start + changes" list: first start at 0 m, strictly increasing.

    Raises ValueError naming the offending entry and the fix.
    """
    if not starts:
        raise ValueError(f"{what} must hold at least one entry starting at 0 m")
    if starts[0] != 0:
        raise ValueError(
            f"{what}[0].start_m is {starts[0]:g} m: the first entry must start at 0 m "
            "(each value holds until the next start)"
        )
    for k in range(1, len(starts)):
        if starts[k] <= starts[k - 1]:
            raise ValueError(
                f"{what}[{k}].start_m = {starts[k]:g} m is not after {what}[{k - 1}].start_m = "
                f"{starts[k - 1]:g} m: sort the entries by start_m and drop duplicates"
            )
