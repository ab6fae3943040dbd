"""The sparse SOCP builder: affine arithmetic, Clarabel's matrices, programs with known optima."""

from __future__ import annotations

import math

import clarabel
import numpy as np
import pytest

from solver.conic import Affine, ConicProgram, hstack

Case = tuple[ConicProgram, Affine, Affine, np.ndarray]


def _settings() -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    return s


@pytest.fixture
def xyz() -> Case:
    """A program with a 3-vector and a 2-vector of variables and a point to evaluate them at."""
    prog = ConicProgram()
    a, b = prog.var(3), prog.var(2)
    return prog, a, b, np.random.default_rng(7).normal(size=prog.n)


def test_variables_take_consecutive_columns(xyz: Case) -> None:
    prog, a, b, x = xyz
    assert prog.n == 5
    np.testing.assert_array_equal(a.value(x), x[:3])
    np.testing.assert_array_equal(b.value(x), x[3:])


def test_constant_broadcasts_a_scalar_and_keeps_an_array() -> None:
    np.testing.assert_array_equal(Affine.constant(2.5, 3).value(np.zeros(0)), [2.5, 2.5, 2.5])
    c = Affine.constant(np.array([1.0, -2.0]))
    assert (c.m, len(c.cols)) == (2, 0)
    np.testing.assert_array_equal(c.value(np.zeros(4)), [1.0, -2.0])


def test_arithmetic_evaluates_like_numpy(xyz: Case) -> None:
    _, a, _, x = xyz
    xa = x[:3]
    w = np.array([2.0, -1.0, 0.5])
    cases = {
        "a + a": (a + a, 2 * xa),
        "a - 1": (a - 1.0, xa - 1.0),
        "1 - a": (1.0 - a, 1.0 - xa),
        "w + a": (w + a, w + xa),
        "w - a": (w - a, w - xa),
        "-a": (-a, -xa),
        "w * a": (w * a, w * xa),
        "a * 3": (a * 3.0, 3.0 * xa),
        "a / w": (a / w, xa / w),
        "(a + 1) * w": ((a + 1.0) * w, (xa + 1.0) * w),
    }
    for name, (expr, expected) in cases.items():
        assert isinstance(expr, Affine), name
        np.testing.assert_allclose(expr.value(x), expected, rtol=1e-15, err_msg=name)


def test_repeated_terms_add_up(xyz: Case) -> None:
    _, a, _, x = xyz
    expr = a + a + 2.0 * a
    assert len(expr.vals) == 9
    np.testing.assert_allclose(expr.value(x), 4 * x[:3])


def test_adding_different_lengths_is_refused(xyz: Case) -> None:
    _, a, b, _ = xyz
    with pytest.raises(ValueError, match="3 and 2 rows"):
        _ = a + b


def test_indexing_picks_and_orders_rows(xyz: Case) -> None:
    _, a, _, x = xyz
    expr = 2.0 * a + np.array([10.0, 20.0, 30.0])
    full = expr.value(x)
    np.testing.assert_allclose(expr[1:].value(x), full[1:])
    np.testing.assert_allclose(expr[np.array([2, 0])].value(x), full[[2, 0]])
    picked = expr[np.array([1])]
    assert picked.m == 1
    np.testing.assert_array_equal(picked.cols, [1])  # the other rows' terms are dropped


def test_indexing_repeats_rows_in_any_order(xyz: Case) -> None:
    _, a, _, x = xyz
    expr = 2.0 * a - a[np.array([1, 2, 0])] + np.array([10.0, 20.0, 30.0])  # two terms a row
    full = expr.value(x)
    picked = np.array([2, 0, 2, 1, 0])
    np.testing.assert_allclose(expr[picked].value(x), full[picked])
    assert expr[picked].m == 5


def test_sum_is_one_row(xyz: Case) -> None:
    _, a, _, x = xyz
    total = (a + np.array([1.0, 2.0, 3.0])).sum()
    assert total.m == 1
    np.testing.assert_allclose(total.value(x), [x[:3].sum() + 6.0])


def test_hstack_concatenates_rows(xyz: Case) -> None:
    _, a, b, x = xyz
    stacked = hstack([a - 1.0, 3.0 * b, Affine.constant(7.0, 1)])
    assert stacked.m == 6
    np.testing.assert_allclose(stacked.value(x), [*(x[:3] - 1.0), *(3.0 * x[3:]), 7.0])


def test_matrices_hold_each_constraint_as_a_cone_in_order() -> None:
    prog = ConicProgram()
    u, v = prog.var(2), prog.var(2)
    t = prog.var(2)
    prog.eq(u - np.array([1.0, 2.0]))
    prog.le(v + u - 5.0)
    prog.soc(t, u, v)
    prog.minimize(t.sum() + 2.0 * u[np.array([0])])
    a, b, q, cones = prog.matrices()
    x = np.random.default_rng(11).normal(size=prog.n)
    xu, xv, xt = x[:2], x[2:4], x[4:]
    # Clarabel's A x + s = b, s ∈ K: s is each constraint's expression, the nonneg rows negated
    # (expr <= 0 is -expr >= 0) and every cone's rows interleaved as (t_r, u_r, v_r).
    s = b - a @ x
    np.testing.assert_allclose(s[:2], xu - [1.0, 2.0])
    np.testing.assert_allclose(s[2:4], -(xv + xu - 5.0))
    np.testing.assert_allclose(s[4:], [xt[0], xu[0], xv[0], xt[1], xu[1], xv[1]])
    assert a.shape == (10, 6)
    assert [(type(c).__name__, c.dim) for c in cones] == [
        ("ZeroConeT", 2),
        ("NonnegativeConeT", 2),
        ("SecondOrderConeT", 3),
        ("SecondOrderConeT", 3),
    ]
    np.testing.assert_array_equal(q, [2.0, 0.0, 0.0, 0.0, 1.0, 1.0])


def test_lp_reaches_its_vertex() -> None:
    """min −x₁ − 2x₂ + 7 s.t. x₁ + x₂ ≤ 4, x₁ + 3x₂ ≤ 6, x ≥ 0: x = (3, 1), objective 2."""
    prog = ConicProgram()
    x = prog.var(2)
    x1, x2 = x[np.array([0])], x[np.array([1])]
    prog.le(x1 + x2 - 4.0)
    prog.le(x1 + 3.0 * x2 - 6.0)
    prog.le(-x)
    prog.minimize(-x1 - 2.0 * x2 + 7.0)
    result = prog.solve(_settings())
    assert result.status == "Solved"
    np.testing.assert_allclose(result.x, [3.0, 1.0], atol=1e-7)
    assert result.objective == pytest.approx(2.0, abs=1e-7)
    assert result.iterations > 0
    assert result.solve_s > 0


def test_socp_rows_are_separate_cones() -> None:
    """min Σ (x_r + y_r) s.t. ‖(x_r, y_r)‖ ≤ t_r, t = (1, 2): x_r = y_r = −t_r/√2, −3√2 in all."""
    prog = ConicProgram()
    x, y = prog.var(2), prog.var(2)
    radius = np.array([1.0, 2.0])
    prog.soc(Affine.constant(radius), x, y)
    prog.minimize((x + y).sum())
    result = prog.solve(_settings())
    assert result.status == "Solved"
    np.testing.assert_allclose(result.x, np.r_[-radius, -radius] / math.sqrt(2.0), atol=1e-7)
    assert result.objective == pytest.approx(-3.0 * math.sqrt(2.0), abs=1e-7)


def test_socp_finds_the_norm() -> None:
    """min t s.t. ‖(x₁, x₂)‖ ≤ t, x = (3, 4): t = 5."""
    prog = ConicProgram()
    x, t = prog.var(2), prog.var(1)
    prog.eq(x - np.array([3.0, 4.0]))
    prog.soc(t, x[np.array([0])], x[np.array([1])])
    prog.minimize(t)
    result = prog.solve(_settings())
    assert result.status == "Solved"
    assert result.x[2] == pytest.approx(5.0, abs=1e-7)


def test_infeasible_program_says_so() -> None:
    prog = ConicProgram()
    x = prog.var(1)
    prog.le(x + 1.0)  # x <= -1
    prog.le(1.0 - x)  # x >= 1
    prog.minimize(x)
    assert prog.solve(_settings()).status == "PrimalInfeasible"
