"""Online execution: a periodic Drake system that turns plans into smooth, jerk-limited iiwa commands.

Every period, ruckig moves the commanded state (position, velocity, acceleration) one step towards the
plan's state at the next sample time, within the velocity, acceleration and jerk limits. The command is
therefore continuous in position, velocity and acceleration whatever happens to the plan: a new plan
arriving mid-motion (it should start near the current command) is blended into, and ``stop`` brings
the arm to rest with a jerk-limited ramp instead of a jump. Gripper commands come from the plan's
gripper actions at the plan's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State
from ruckig import (
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from manip_system.planning.limits import JointLimits, iiwa14_limits
from manip_system.planning.plans import Plan

_FOLLOW, _STOP = 0.0, 1.0


@dataclass(frozen=True)
class _PlanSlot:
    """The plan being followed and when it started; immutable, so state copies can share it."""

    plan: Plan | None
    t0: float
    mode: float

    def __deepcopy__(self, memo):  # shared on purpose: the plan is read-only
        return self


class PlanExecutor(LeafSystem):
    """Jerk-limited follower of :class:`Plan` objects (ruckig, fixed period).

    Input ports:
        ``plan`` (abstract, optional): a Plan (or None); a new object starts being followed at once.
    Output ports:
        ``iiwa.position`` [7] rad, ``iiwa.velocity`` [7] rad/s, ``iiwa.acceleration`` [7] rad/s²,
        ``wsg.position`` [1] m, ``wsg.force_limit`` [1] N, ``progress`` [2] (plan time [s], 1.0 once the
        plan is finished and the command is at rest, else 0.0).

    Args:
        q_initial: ``[7]`` initial commanded (and measured) arm configuration [rad].
        period: update period [s].
        limits: velocity, acceleration and jerk limits (default: iiwa 14 with the default jerk).
        initial_width: WSG separation [m] commanded before any plan.
        initial_force: WSG force limit [N] before any plan.
    """

    def __init__(
        self,
        q_initial: np.ndarray,
        *,
        period: float = 1e-3,
        limits: JointLimits | None = None,
        initial_width: float = 0.107,
        initial_force: float = 40.0,
    ):
        super().__init__()
        q_initial = np.asarray(q_initial, dtype=np.float64)
        if q_initial.shape != (7,) or not np.all(np.isfinite(q_initial)):
            raise ValueError(f"q_initial must be a finite [7] vector, got {q_initial!r}")
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self.limits = limits or iiwa14_limits()
        self.period = float(period)
        x0 = np.concatenate([q_initial, np.zeros(14), [initial_width, initial_force, 0.0, 0.0]])
        self._x = self.DeclareDiscreteState(BasicVector(x0))
        self._slot = self.DeclareAbstractState(AbstractValue.Make(_PlanSlot(None, 0.0, _FOLLOW)))
        self._plan_port = self.DeclareAbstractInputPort("plan", AbstractValue.Make(_PlanSlot(None, 0.0, 0.0)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        for name, lo, n in (("iiwa.position", 0, 7), ("iiwa.velocity", 7, 7), ("iiwa.acceleration", 14, 7),
                            ("wsg.position", 21, 1), ("wsg.force_limit", 22, 1), ("progress", 23, 2)):
            self.DeclareVectorOutputPort(name, n, self._make_output(lo, n), {self.xd_ticket()})

    def _make_output(self, lo: int, n: int):
        def calc(context: Context, out: BasicVector) -> None:
            out.SetFromVector(context.get_discrete_state(self._x).value()[lo:lo + n])
        return calc

    # -- commands from outside the simulation loop ----------------------------------------------
    def set_plan(self, context: Context, plan: Plan) -> None:
        """Start following ``plan`` at the context's time (replacing any current plan, without a jump)."""
        if not isinstance(plan, Plan):
            raise ValueError(f"set_plan needs a Plan, got {type(plan).__name__}")
        context.SetAbstractState(self._slot, _PlanSlot(plan, context.get_time(), _FOLLOW))

    def stop(self, context: Context) -> None:
        """Bring the arm to rest with jerk-limited deceleration and hold there (the plan is dropped)."""
        context.SetAbstractState(self._slot, _PlanSlot(None, context.get_time(), _STOP))

    def set_commanded_position(self, context: Context, q: np.ndarray) -> None:
        """Reset the command to rest at ``q [7]`` (use before a simulation starts)."""
        x = context.get_discrete_state(self._x).value().copy()
        x[:7], x[7:21] = q, 0.0
        context.SetDiscreteState(self._x, x)

    def current_command(self, context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) ``[7]`` of the current command."""
        x = context.get_discrete_state(self._x).value()
        return x[:7].copy(), x[7:14].copy(), x[14:21].copy()

    # -- the periodic update ---------------------------------------------------------------------
    def _update(self, context: Context, state: State) -> None:
        t = context.get_time()
        slot: _PlanSlot = context.get_abstract_state(self._slot).get_value()
        if self._plan_port.HasValue(context):
            incoming = self._plan_port.Eval(context)
            if isinstance(incoming, Plan) and incoming is not slot.plan:
                slot = _PlanSlot(incoming, t, _FOLLOW)
                state.get_mutable_abstract_state(self._slot).set_value(slot)
        x = context.get_discrete_state(self._x).value().copy()
        q, v, a = x[:7], x[7:14], x[14:21]
        width, force = x[21], x[22]
        inp = InputParameter(7)
        inp.current_position, inp.current_velocity, inp.current_acceleration = q, v, a
        inp.max_velocity = self.limits.velocity
        inp.max_acceleration = self.limits.acceleration
        inp.max_jerk = self.limits.jerk
        done, t_plan = 0.0, 0.0
        if slot.mode == _STOP:
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity, inp.target_acceleration = np.zeros(7), np.zeros(7)
        elif slot.plan is None:
            inp.target_position, inp.target_velocity, inp.target_acceleration = q, np.zeros(7), np.zeros(7)
            if np.all(v == 0) and np.all(a == 0):
                self._write(state, x, q, v, a, width, force, 0.0, 1.0)
                return
        else:
            t_plan = t - slot.t0
            qt, vt, at = slot.plan.sample(t_plan + self.period)
            inp.target_position, inp.target_velocity, inp.target_acceleration = qt, vt, at
            width, force = slot.plan.gripper_command(t_plan)
            done = float(t_plan >= slot.plan.duration)
        traj = self._calculate(inp, zero_acceleration_fallback=slot.plan is not None)
        if traj is not None:
            step = min(self.period, traj.duration)
            qn, vn, an = traj.at_time(step)
            q, v, a = np.array(qn), np.array(vn), np.array(an)
            if step < self.period:  # target reached within this step: rest there
                v, a = np.asarray(inp.target_velocity, float), np.asarray(inp.target_acceleration, float)
        at_rest = np.abs(v).max() < 1e-9 and np.abs(a).max() < 1e-9
        if done and not at_rest:
            done = 0.0
        self._write(state, x, q, v, a, width, force, t_plan, done)

    def _calculate(self, inp: InputParameter, zero_acceleration_fallback: bool) -> Trajectory | None:
        """Ruckig trajectory from the current to the target state; falls back to unsynchronised joints
        and then to a zero target acceleration when a calculation fails (rare ruckig edge cases)."""
        attempts = [(Synchronization.Time, False), (Synchronization.No, False)]
        if zero_acceleration_fallback:
            attempts += [(Synchronization.Time, True), (Synchronization.No, True)]
        for sync, zero_acc in attempts:
            inp.synchronization = sync
            if zero_acc:
                inp.target_acceleration = np.zeros(7)
            traj = Trajectory(7)
            try:
                res = Ruckig(7, self.period).calculate(inp, traj)
            except RuckigError:
                continue
            if res in (Result.Working, Result.Finished):
                return traj
        return None

    def _write(self, state: State, x, q, v, a, width, force, t_plan, done) -> None:
        x[:7], x[7:14], x[14:21] = q, v, a
        x[21], x[22], x[23], x[24] = width, force, t_plan, done
        state.get_mutable_discrete_state(self._x).set_value(x)
