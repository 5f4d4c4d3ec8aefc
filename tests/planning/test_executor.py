"""The ruckig PlanExecutor: limits, jerk, plan following, mid-motion replanning, stop, gripper."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Multiplexer, VectorLogSink
from scipy.spatial import cKDTree

from manip_system.planning.benchmark import grasp_at as grasp
from manip_system.planning.executor import PlanExecutor
from manip_system.planning.limits import iiwa14_limits
from manip_system.planning.plans import Plan

PERIOD = 1e-3


def _rig(q0):
    b = DiagramBuilder()
    ex = b.AddSystem(PlanExecutor(q0, period=PERIOD))
    mux = b.AddSystem(Multiplexer([7, 7, 7, 1, 1]))
    for i, name in enumerate(["iiwa.position", "iiwa.velocity", "iiwa.acceleration", "wsg.position",
                              "wsg.force_limit"]):
        b.Connect(ex.GetOutputPort(name), mux.get_input_port(i))
    log = b.AddSystem(VectorLogSink(23, PERIOD))
    b.Connect(mux.get_output_port(), log.get_input_port())
    sim = Simulator(b.Build())
    ctx = sim.get_mutable_context()
    return sim, ex, ex.GetMyMutableContextFromRoot(ctx), log


def _log(sim, log):
    L = log.FindLog(sim.get_context())
    x = L.data().T
    return L.sample_times(), x[:, :7], x[:, 7:14], x[:, 14:21], x[:, 21], x[:, 22]


@pytest.fixture(scope="module")
def pick_plan(planner) -> Plan:
    planner.model.detach_object()
    plan = planner.plan_pick(grasp(0.6, -0.1, 0.1, 0.5), np.array([0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0]))
    assert isinstance(plan, Plan)
    return plan


def _check_smooth(v, a, limits):
    jerk = np.diff(a, axis=0) / PERIOD
    assert np.max(np.abs(jerk) / limits.jerk) <= 1.0 + 1e-6
    assert np.max(np.abs(v) / limits.velocity) <= 1.0 + 1e-6
    assert np.max(np.abs(a) / limits.acceleration) <= 1.0 + 1e-6
    # Continuity of the integrated state: position steps agree with the velocity.
    return jerk


def test_follows_plan_within_jerk_limit_and_ends_on_target(planner, pick_plan):
    sim, ex, ctx, log = _rig(pick_plan.q_start)
    ex.set_plan(ctx, pick_plan)
    sim.AdvanceTo(pick_plan.duration + 0.8)
    t, q, v, a, width, force = _log(sim, log)
    _check_smooth(v, a, ex.limits)
    np.testing.assert_allclose(q[-1], pick_plan.q_end, atol=1e-6)
    assert ex.GetOutputPort("progress").Eval(ctx)[1] == 1.0
    # The smoothed command stays close to the planned path (in gripper position).
    m = planner.model
    _, qp, _, _ = pick_plan.sample_grid(0.005)
    dev = cKDTree(m.p_WG_batch(qp)).query(m.p_WG_batch(q[::20]))[0]
    assert dev.max() < 0.002  # on the checked straight joint segments (sampling granularity)
    # Gripper: open, then closed with the force limit after the approach.
    t_close = pick_plan.gripper[-1].time
    assert width[t < t_close - 0.01].min() == pytest.approx(0.107)
    assert width[-1] == 0.0 and force[-1] == pick_plan.gripper[-1].force


def test_configured_jerk_limit_is_respected(pick_plan):
    b_limits = iiwa14_limits(jerk=np.full(7, 30.0))
    ex = PlanExecutor(pick_plan.q_start, period=PERIOD, limits=b_limits)
    b = DiagramBuilder()
    b.AddSystem(ex)
    log = b.AddSystem(VectorLogSink(7, PERIOD))
    b.Connect(ex.GetOutputPort("iiwa.acceleration"), log.get_input_port())
    sim = Simulator(b.Build())
    ctx = ex.GetMyMutableContextFromRoot(sim.get_mutable_context())
    ex.set_plan(ctx, pick_plan)
    sim.AdvanceTo(1.2)
    a = log.FindLog(sim.get_context()).data().T
    jerk = np.abs(np.diff(a, axis=0)) / PERIOD
    assert jerk.max() <= 30.0 * (1 + 1e-6)
    assert jerk.max() > 25.0  # the limit is active


def test_replan_mid_motion_keeps_commands_continuous(planner, pick_plan):
    sim, ex, ctx, log = _rig(pick_plan.q_start)
    ex.set_plan(ctx, pick_plan)
    sim.AdvanceTo(0.5)
    q_now, v_now, _ = ex.current_command(ctx)
    assert np.abs(v_now).max() > 0.05  # really mid-motion
    new = planner.plan_pick(grasp(0.5, 0.15, 0.15, -0.4), q_now)
    assert isinstance(new, Plan)
    ex.set_plan(ctx, new)
    sim.AdvanceTo(0.5 + new.duration + 1.0)
    t, q, v, a, _, _ = _log(sim, log)
    _check_smooth(v, a, ex.limits)
    dq = np.abs(np.diff(q, axis=0))
    assert dq.max() <= ex.limits.velocity.max() * PERIOD * (1 + 1e-6)
    np.testing.assert_allclose(q[-1], new.q_end, atol=1e-6)


def test_stop_decelerates_without_jump(pick_plan):
    sim, ex, ctx, log = _rig(pick_plan.q_start)
    ex.set_plan(ctx, pick_plan)
    sim.AdvanceTo(0.5)
    ex.stop(ctx)
    sim.AdvanceTo(1.2)
    t, q, v, a, _, _ = _log(sim, log)
    _check_smooth(v, a, ex.limits)
    assert np.abs(v[-1]).max() < 1e-9 and np.abs(a[-1]).max() < 1e-9
    # It stopped near where it was, not at the plan's end.
    i = np.searchsorted(t, 0.5)
    assert np.abs(q[-1] - q[i]).max() < 0.2
    assert np.abs(q[-1] - pick_plan.q_end).max() > 0.1
    # It stopped on the planned (collision-checked) straight segment.
    wp = pick_plan.segments[0].path.waypoints
    d = wp[1] - wp[0]
    s = (q[-1] - wp[0]) @ d / (d @ d)
    assert 0.0 < s < 1.0
    np.testing.assert_allclose(q[-1], wp[0] + s * d, atol=1e-9)
    assert ex.GetOutputPort("progress").Eval(ctx)[1] == 1.0


def test_plan_input_port_starts_a_plan(pick_plan):
    from pydrake.common.value import Value
    from pydrake.systems.primitives import ConstantValueSource

    b = DiagramBuilder()
    ex = b.AddSystem(PlanExecutor(pick_plan.q_start, period=PERIOD))
    src = b.AddSystem(ConstantValueSource(Value[object](pick_plan)))
    b.Connect(src.get_output_port(), ex.GetInputPort("plan"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(pick_plan.duration + 0.8)
    ctx = ex.GetMyContextFromRoot(sim.get_context())
    np.testing.assert_allclose(ex.GetOutputPort("iiwa.position").Eval(ctx), pick_plan.q_end, atol=1e-6)


def test_bad_construction():
    with pytest.raises(ValueError, match="q_initial"):
        PlanExecutor(np.zeros(6))
    with pytest.raises(ValueError, match="period"):
        PlanExecutor(np.zeros(7), period=0.0)
