"""What a backend answers after a solve, whichever solver ran."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from solver.screening import CROSS_TOL


class Outcome(Enum):
    """A solver status, mapped: only `plan` and `plan_inaccurate` yield a plan."""

    plan = "optimal"
    plan_inaccurate = "optimal_inaccurate"
    infeasible = "infeasible"
    time_limit = "time_limit"
    iteration_limit = "iteration_limit"
    failed = "failed"


@dataclass(frozen=True)
class RawResult:
    """The mapped outcome, the solver's own status, the scaled values of the program's handles
    and the multipliers of its named rows, the objective, iterations, and the solver's and the
    compile's wall time (s)."""

    outcome: Outcome
    status: str
    values: dict[str, np.ndarray]
    objective: float
    iterations: int
    solve_s: float
    compile_s: float = 0.0
    duals: dict[str, np.ndarray] = field(default_factory=dict)
    refined: bool = False
    """Clarabel's answer came with iterative refinement of its KKT solves."""
    crossed: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """Segments whose rows set aside the plan crosses (sorted, unique)."""


def crossed_segments(values: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The segments of the rows set aside that a plan exceeds by more than `CROSS_TOL`, from
    (row values, row segments) pairs."""
    hit = [segment[value > CROSS_TOL] for value, segment in values]
    return np.unique(np.concatenate(hit)) if hit else np.zeros(0, int)


class TermLedger:
    """Which terms a backend was handed and how many scalar rows each added (0 for a term that
    only defines expressions or adds to the objective)."""

    def __init__(self) -> None:
        self.rows: Counter[str] = Counter()
        self.aside: Counter[str] = Counter()
        """Rows each term set aside (`solver.screening`)."""
        self._term = ""

    @property
    def term(self) -> str:
        return self._term

    @term.setter
    def term(self, name: str) -> None:
        self._term = name
        self.rows[name] += 0

    def count(self, m: int) -> None:
        self.rows[self._term] += m

    def count_aside(self, m: int) -> None:
        self.aside[self._term] += m
