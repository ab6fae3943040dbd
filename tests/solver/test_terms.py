"""Each term names its docs section and its check catches what its rows forbid."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from schemas.plan import PlanRequest
from solver.mesh import build_mesh
from solver.planner import plan
from solver.problem import Boundary, ProgramData
from solver.program import TERMS, check_plan
from solver.solve import build, solve
from solver.surrogates import creep_loss_j
from solver.terms.base import CheckContext
from solver.terms.forces import (
    MOTOR_ENVELOPE_TOL,
    NODE_ENVELOPE_TOL,
    mean_envelope_excess,
    node_envelope_excess,
)
from solver.train import TrainModel
from tests.conftest import CRH380AL, make_request

MODEL_DOC = Path(__file__).resolve().parents[2] / "docs" / "model.md"


def test_each_term_names_a_section_of_the_model_doc() -> None:
    doc = MODEL_DOC.read_text(encoding="utf-8")
    names = [t.name for t in TERMS]
    assert len(names) == len(set(names))
    for term in TERMS:
        assert re.search(rf"\*\*{re.escape(term.section)} ", doc), (term.name, term.section)
        assert term.__doc__, term.name


def _comfort_plan() -> tuple[PlanRequest, object]:
    spec = CRH380AL.model_copy(update={"max_acceleration_mps2": 0.45, "max_deceleration_mps2": 0.5})
    request = make_request(train=spec, running_time_s=380.0, model="conventional")
    return request, plan(request)


def test_comfort_limits_hold_and_their_check_catches_a_harder_run() -> None:
    request, outcome = _comfort_plan()
    response = outcome.response  # type: ignore[attr-defined]
    checks = {c.name: c for c in response.checks}
    assert checks["comfort_limits"].passed and checks["comfort_limits"].enforced
    a = np.diff(np.square(response.profile.nodes.speed_mps)) / (
        2 * np.diff(response.profile.nodes.position_m)
    )
    assert a.max() <= 0.45 * (1 + 1e-3) and -a.min() <= 0.5 * (1 + 1e-3)
    assert a.max() > 0.44, "the limit binds somewhere on this run"
    # The same plan held to a tighter limit fails the check: it reads the returned speeds.
    tighter = TrainModel.from_spec(
        request.train_spec.model_copy(update={"max_acceleration_mps2": 0.3})
    )
    mesh, sol = outcome.mesh, outcome.solution  # type: ignore[attr-defined]
    data = ProgramData(mesh, tighter, Boundary(0.0, 0.0, response.running_time_s))
    ctx = CheckContext(data, mesh, sol, creep_loss_j(mesh, None, sol), 0.9)
    comfort = next(c for c in check_plan(ctx) if c.name == "comfort_limits")
    assert not comfort.passed
    assert comfort.value == pytest.approx(a.max() / 0.3 - 1, rel=1e-6)


@pytest.mark.parametrize("model", ["conventional", "adhesion"])
def test_the_node_envelope_holds_where_the_mean_speed_envelope_alone_does_not(model: str) -> None:
    """Full power at speed: without the node rows F_m exceeds the power hyperbola at the faster
    node; with them it stays within 0.5 %."""
    base = make_request(model=model, running_time_s=290.0, segment_length_m=400.0)
    off = base.model_copy(
        update={"options": base.options.model_copy(update={"node_envelope": False})}
    )
    without, with_nodes = plan(off).response, plan(base).response
    loose, held = (
        next(c for c in r.checks if c.name == "motor_envelope_at_nodes")
        for r in (without, with_nodes)
    )
    assert not loose.enforced and loose.value > NODE_ENVELOPE_TOL
    assert held.enforced and held.passed
    assert with_nodes.checks_passed
    # Recomputed here from the returned profile: F_m against the envelope at both node speeds.
    train = TrainModel.from_spec(base.train_spec)
    v = np.asarray(with_nodes.profile.nodes.speed_mps)
    f = np.asarray(with_nodes.profile.segments.motor_force_n)
    for node_v in (v[:-1], v[1:]):
        assert np.all(f <= train.traction.limit(node_v) * (1 + NODE_ENVELOPE_TOL) + 1.0)
        assert np.all(-f <= train.regen.limit(node_v) * (1 + NODE_ENVELOPE_TOL) + 1.0)
    # The restriction costs energy, never saves it: near its minimum time on 400 m segments this
    # run pays about 1.7 % for the power it may no longer draw at the faster node.
    assert with_nodes.energy_kwh >= without.energy_kwh * (1 - 1e-6)
    assert with_nodes.energy_kwh <= without.energy_kwh * 1.03


def test_a_train_over_a_soft_limit_keeps_the_envelope_of_the_speed_it_runs() -> None:
    """270 km/h at km 3 and 60 km/h from km 4 (soft limits: the hardest braking): the train is
    far above the restriction when it enters, where braking is power-limited. The envelope rows
    are those of the speeds the train can run, not of the limit it cannot keep: with the node
    cuts at its own speeds (as settling places them) the plan brakes within the envelope."""
    train = TrainModel.from_spec(CRH380AL)
    request = make_request(
        limits=[(0.0, 300.0), (4_000.0, 60.0), (6_000.0, 300.0)],
        gradients=[(0.0, 0.0)],
        model="conventional",
    )
    mesh = build_mesh(
        request.line, (), train.max_speed_mps, segment_length_m=100.0, start_m=3_000.0
    )
    data = ProgramData(
        mesh,
        train,
        Boundary(75.0, 0.0, None, soft_speed_limits=True),
        node_tangent_mps=np.minimum(mesh.node_limit_mps, 75.0),
    )
    sol = solve(build(data))
    sol = solve(build(replace(data, node_tangent_mps=sol.speed_mps)))
    assert np.max(sol.speed_mps - mesh.node_limit_mps) * 3.6 > 100.0
    assert mean_envelope_excess(train, mesh, sol) <= MOTOR_ENVELOPE_TOL
    assert node_envelope_excess(train, sol) <= NODE_ENVELOPE_TOL
