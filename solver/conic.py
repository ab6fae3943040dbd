"""A small sparse builder of second-order cone programs for Clarabel.

Vectorised affine expressions `A x + c` over the program's variables, stored as COO triplets, and
constraints `expr == 0`, `expr <= 0` and `‖(x, y)‖ <= t` (three-dimensional cones, one per row).
It exists because cvxpy's compile of the EETC programs costs about a third of Clarabel's own time
at N = 1 000; the direct backend (`solver.backends.direct`) writes the terms with it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class Affine:
    """m affine functions: value_r = Σ vals[k] x[cols[k]] over rows[k] = r, plus const[r]."""

    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    const: np.ndarray

    # Let `array ± Affine` and `array * Affine` reach the reflected operators below.
    __array_ufunc__ = None

    @property
    def m(self) -> int:
        return len(self.const)

    @staticmethod
    def constant(values: np.ndarray | float, m: int | None = None) -> Affine:
        """A constant vector (no variables)."""
        c = np.broadcast_to(np.asarray(values, float), (m,) if m else np.shape(values)).copy()
        empty = np.zeros(0, int)
        return Affine(empty, empty, np.zeros(0), np.atleast_1d(c))

    def __add__(self, other: Affine | np.ndarray | float) -> Affine:
        if not isinstance(other, Affine):
            c = np.asarray(other, float)
            if c.ndim and c.shape != (self.m,):
                raise ValueError(f"cannot add {c.shape} constants to {self.m} rows")
            return Affine(self.rows, self.cols, self.vals, self.const + c)
        o = other
        if o.m != self.m:
            raise ValueError(f"cannot add expressions of {self.m} and {o.m} rows")
        return Affine(
            np.concatenate((self.rows, o.rows)),
            np.concatenate((self.cols, o.cols)),
            np.concatenate((self.vals, o.vals)),
            self.const + o.const,
        )

    __radd__ = __add__

    def __neg__(self) -> Affine:
        return Affine(self.rows, self.cols, -self.vals, -self.const)

    def __sub__(self, other: Affine | np.ndarray | float) -> Affine:
        return self + (-other)

    def __rsub__(self, other: np.ndarray | float) -> Affine:
        return (-self) + other

    def __mul__(self, coef: np.ndarray | float) -> Affine:
        """Row-wise scaling by a scalar or an array of length m."""
        c = np.broadcast_to(np.asarray(coef, float), (self.m,))
        return Affine(self.rows, self.cols, self.vals * c[self.rows], self.const * c)

    __rmul__ = __mul__

    def __truediv__(self, coef: np.ndarray | float) -> Affine:
        return self * (1.0 / np.asarray(coef, float))

    def __getitem__(self, index: slice | np.ndarray) -> Affine:
        """Select rows (a slice or an index array; an array may repeat rows)."""
        picked = np.arange(self.m)[index]
        if len(picked) < 2 or np.all(np.diff(picked) > 0):
            new_row = np.full(self.m, -1)
            new_row[picked] = np.arange(len(picked))
            keep = new_row[self.rows] >= 0
            return Affine(
                new_row[self.rows[keep]], self.cols[keep], self.vals[keep], self.const[picked]
            )
        order = np.argsort(self.rows, kind="stable")
        counts = np.bincount(self.rows, minlength=self.m)
        start = (np.cumsum(counts) - counts)[picked]
        length = counts[picked]
        rows = np.repeat(np.arange(len(picked)), length)
        within = np.arange(len(rows)) - np.repeat(np.cumsum(length) - length, length)
        terms = order[np.repeat(start, length) + within]
        return Affine(rows, self.cols[terms], self.vals[terms], self.const[picked])

    def sum(self) -> Affine:
        """The sum of all rows, as one row."""
        return Affine(np.zeros_like(self.rows), self.cols, self.vals, np.array([self.const.sum()]))

    def value(self, x: np.ndarray) -> np.ndarray:
        """Evaluate at a point x."""
        out = self.const.copy()
        np.add.at(out, self.rows, self.vals * x[self.cols])
        return out


def hstack(parts: list[Affine]) -> Affine:
    """Concatenate expressions row-wise."""
    offset, rows = 0, []
    for p in parts:
        rows.append(p.rows + offset)
        offset += p.m
    return Affine(
        np.concatenate(rows),
        np.concatenate([p.cols for p in parts]),
        np.concatenate([p.vals for p in parts]),
        np.concatenate([p.const for p in parts]),
    )


@dataclass(frozen=True)
class ConicResult:
    """Clarabel's answer: status name, primal point, objective, iterations, wall time (s)."""

    status: str
    x: np.ndarray
    objective: float
    iterations: int
    solve_s: float
    duals: dict[str, np.ndarray]
    """The multipliers of the named non-negative rows."""


@dataclass(frozen=True)
class _CscLists:
    """A CSC matrix as Clarabel's Python interface reads it, with Python lists for arrays: it
    copies every attribute element by element, and a list's floats and ints convert several
    times faster than a numpy array's scalars (setup 8.4 instead of 11.6 ms at N = 312)."""

    shape: tuple[int, int]
    indptr: list[int]
    indices: list[int]
    data: list[float]
    nnz: int
    has_canonical_format: bool = True

    @staticmethod
    def of(m: sp.csc_matrix) -> _CscLists:
        """The lists of a canonical `m` (sorted row indices, no duplicates)."""
        return _CscLists(
            (int(m.shape[0]), int(m.shape[1])),
            m.indptr.tolist(),
            m.indices.tolist(),
            m.data.tolist(),
            int(m.nnz),
        )


SOC3 = clarabel.SecondOrderConeT(3)
"""The one cone kind of the programs' second-order rows (Clarabel copies each list entry)."""


class SolverReuse:
    """The last Clarabel solver of a plan and its structure, for the plan's next solves: a
    re-solve of the same mesh with other data (settling, refinement) skips Clarabel's setup.

    Needs Clarabel's presolve off (its reductions depend on the data). A reused solver keeps
    the time limit it was set up with.
    """

    def __init__(self) -> None:
        self._solver: clarabel.DefaultSolver | None = None
        self._indptr = np.zeros(0, np.int64)
        self._indices = np.zeros(0, np.int64)
        self._cones: tuple[int, int, int] = (0, 0, 0)
        """Rows of the zero and non-negative cones, and the number of second-order cones."""
        self.reused = 0

    def keep(
        self, solver: clarabel.DefaultSolver, a: sp.csc_matrix, cones: tuple[int, int, int]
    ) -> None:
        self._solver, self._cones = solver, cones
        self._indptr, self._indices = a.indptr.copy(), a.indices.copy()

    def updated(
        self, a: sp.csc_matrix, b: np.ndarray, q: np.ndarray, cones: tuple[int, int, int]
    ) -> clarabel.DefaultSolver | None:
        """The kept solver with this program's data, or None when the structure differs."""
        same = (
            self._solver is not None
            and np.array_equal(a.indptr, self._indptr)
            and np.array_equal(a.indices, self._indices)
            and cones == self._cones
        )
        if not same or self._solver is None:
            return None
        self._solver.update(q=q.tolist(), b=b.tolist(), A=a.data.tolist())
        self.reused += 1
        return self._solver


class ConicProgram:
    """min qᵀx subject to zero, non-negative and 3-dimensional second-order cone constraints."""

    def __init__(self) -> None:
        self.n = 0
        self._zero: list[Affine] = []
        self._nonneg: list[Affine] = []
        self._named: dict[str, slice] = {}
        """Named rows of the non-negative block."""
        self._soc: list[tuple[Affine, Affine, Affine]] = []
        self._objective: Affine | None = None

    def var(self, m: int) -> Affine:
        """m new variables."""
        idx = np.arange(self.n, self.n + m)
        self.n += m
        return Affine(np.arange(m), idx, np.ones(m), np.zeros(m))

    def eq(self, expr: Affine) -> None:
        """expr == 0 (every row)."""
        self._zero.append(expr)

    def le(self, expr: Affine, name: str | None = None) -> None:
        """expr <= 0 (every row); `name` keeps the rows' multipliers."""
        if name is not None:
            at = sum(e.m for e in self._nonneg)
            self._named[name] = slice(at, at + expr.m)
        self._nonneg.append(-expr)

    def soc(self, t: Affine, x: Affine, y: Affine) -> None:
        """‖(x_r, y_r)‖ <= t_r for every row r."""
        self._soc.append((t, x, y))

    def minimize(self, expr: Affine) -> None:
        """The linear objective (one row)."""
        self._objective = expr

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, list[object]]:
        """Clarabel's A, b, q and cones for `A x + s = b, s ∈ K` (an expression f ∈ K ⇔ s = f)."""
        blocks: list[Affine] = []
        cones: list[object] = []
        if self._zero:
            z = hstack(self._zero)
            blocks.append(z)
            cones.append(clarabel.ZeroConeT(z.m))
        if self._nonneg:
            nn = hstack(self._nonneg)
            blocks.append(nn)
            cones.append(clarabel.NonnegativeConeT(nn.m))
        for t, x, y in self._soc:
            m = t.m
            # Interleave (t_r, x_r, y_r) so each row forms one cone.
            stacked = hstack([t, x, y])
            order = np.arange(3 * m).reshape(3, m).T.ravel()
            inverse = np.empty_like(order)
            inverse[order] = np.arange(3 * m)
            blocks.append(
                Affine(inverse[stacked.rows], stacked.cols, stacked.vals, stacked.const[order])
            )
            cones.extend([SOC3] * m)
        f = hstack(blocks)
        a = sp.csc_matrix((-f.vals, (f.rows, f.cols)), shape=(f.m, self.n))
        a.sum_duplicates()  # canonical, as Clarabel takes it
        q = np.zeros(self.n)
        if self._objective is not None:
            np.add.at(q, self._objective.cols, self._objective.vals)
        return a, f.const, q, cones

    def solve(
        self, settings: clarabel.DefaultSettings, reuse: SolverReuse | None = None
    ) -> ConicResult:
        """Assemble and solve; the wall time covers Clarabel's setup and solve. With `reuse`, a
        program of the same structure as the last one updates that solver's data instead of
        setting up a new one (its KKT pattern, ordering and symbolic factorisation stay)."""
        a, b, q, cones = self.matrices()
        rows = (sum(e.m for e in self._zero), sum(e.m for e in self._nonneg))
        shape = (*rows, sum(t.m for t, _, _ in self._soc))
        started = time.perf_counter()
        solver = reuse.updated(a, b, q, shape) if reuse is not None else None
        if solver is None:
            no_quadratic = _CscLists((self.n, self.n), [0] * (self.n + 1), [], [], 0)
            solver = clarabel.DefaultSolver(
                no_quadratic, q.tolist(), _CscLists.of(a), b.tolist(), cones, settings
            )
            if reuse is not None:
                reuse.keep(solver, a, shape)
        sol = solver.solve()
        elapsed = time.perf_counter() - started
        const = self._objective.const[0] if self._objective is not None else 0.0
        z = np.asarray(sol.z, float)
        offset = rows[0]
        return ConicResult(
            status=str(sol.status),
            x=np.asarray(sol.x, float),
            objective=float(sol.obj_val) + const,
            iterations=int(sol.iterations),
            solve_s=elapsed,
            duals={k: z[offset + r.start : offset + r.stop].copy() for k, r in self._named.items()},
        )
