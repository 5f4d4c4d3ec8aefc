"""Online execution: a periodic Drake system that turns plans into smooth, jerk-limited iiwa commands.

Every period, ruckig moves the commanded state (position, velocity, acceleration) one step towards the
plan's (toppra) state at the next sample time, within the velocity, acceleration and jerk limits, so
the command is continuous in position, velocity and acceleration whatever happens to the plan.

- On a plan's straight joint segment the step is a 1-D ruckig problem in the segment's path
  coordinate, so the command stays exactly on the collision-checked line (it lags the toppra timing
  by the jerk ramps, a few tens of ms).
- The next segment is entered only once the command has arrived, at rest, at the end of the current
  one (the plan clock waits meanwhile), so corners are not cut and gripper actions, timed on the plan
  clock, happen only when the arm is there.
- A new plan arriving mid-motion (it should start near the current command) is blended into with a
  7-D time-synchronised ruckig chase until its next segment boundary; ``stop`` decelerates with a
  jerk-limited ramp (along the current segment when on one) instead of a jump.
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
    uid_seen: int = 0  # uid of the last plan taken from the input port

    def __deepcopy__(self, memo):  # shared on purpose: the plan is read-only
        return self


class PlanExecutor(LeafSystem):
    """Jerk-limited follower of :class:`Plan` objects (ruckig, fixed period).

    Input ports:
        ``plan`` (abstract, optional): a Plan (or None); a plan with a new ``uid`` is followed at once
        (``stop`` holds until a plan with another uid arrives).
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
        # [q 7, v 7, a 7, width, force, plan clock, done, segment index, on-the-line flag]
        x0 = np.concatenate([q_initial, np.zeros(14), [initial_width, initial_force, 0.0, 0.0, 0.0, 0.0]])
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
        seen = context.get_abstract_state(self._slot).get_value().uid_seen
        context.SetAbstractState(self._slot, _PlanSlot(plan, context.get_time(), _FOLLOW, seen))
        x = context.get_discrete_state(self._x).value().copy()
        x[23:26] = 0.0
        x[26] = float(self._starts_at(plan, 0, x[:7], x[7:14], x[14:21]))
        context.SetDiscreteState(self._x, x)

    def stop(self, context: Context) -> None:
        """Bring the arm to rest with jerk-limited deceleration (along the current straight segment when
        it is on one) and hold there; the plan is not resumed."""
        current = context.get_abstract_state(self._slot).get_value()
        context.SetAbstractState(self._slot, _PlanSlot(current.plan, context.get_time(), _STOP, current.uid_seen))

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
        x = context.get_discrete_state(self._x).value().copy()
        slot: _PlanSlot = context.get_abstract_state(self._slot).get_value()
        if self._plan_port.HasValue(context):
            incoming = self._plan_port.Eval(context)
            if isinstance(incoming, Plan) and incoming.uid != slot.uid_seen:
                slot = _PlanSlot(incoming, t, _FOLLOW, incoming.uid)
                state.get_mutable_abstract_state(self._slot).set_value(slot)
                x[23:26] = 0.0
                x[26] = float(self._starts_at(incoming, 0, x[:7], x[7:14], x[14:21]))
        q, v, a = x[:7], x[7:14], x[14:21]
        width, force, t_plan, seg, on_line = x[21], x[22], x[23], int(x[25]), bool(x[26])
        inp = InputParameter(7)
        inp.current_position, inp.current_velocity, inp.current_acceleration = q, v, a
        inp.max_velocity = self.limits.velocity
        inp.max_acceleration = self.limits.acceleration
        inp.max_jerk = self.limits.jerk
        done = 0.0
        if slot.mode == _STOP:
            wp = None if slot.plan is None else slot.plan.segments[seg].path.waypoints
            if on_line and wp is not None and len(wp) == 2:  # decelerate along the checked line
                out = self._line_step(wp, q, v, a, None, np.zeros(7), np.zeros(7))
                if out is not None:
                    rest = float(np.abs(out[1]).max() < 1e-9 and np.abs(out[2]).max() < 1e-9)
                    self._write(state, x, *out, width, force, t_plan, rest, seg, True)
                    return
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity, inp.target_acceleration = np.zeros(7), np.zeros(7)
        elif slot.plan is None:
            inp.target_position, inp.target_velocity, inp.target_acceleration = q, np.zeros(7), np.zeros(7)
            if np.all(v == 0) and np.all(a == 0):
                self._write(state, x, q, v, a, width, force, 0.0, 1.0, 0, False)
                return
        else:
            plan = slot.plan
            t_next = t_plan + self.period
            k = plan.segment_index(t_next)
            if k > seg:
                # Enter the next segment only once the command has arrived, at rest, at the end of this one:
                # no corner is cut and the gripper acts only when the arm is there.
                if self._starts_at(plan, k, q, v, a):
                    seg, on_line = k, True
                else:
                    t_next = t_plan  # hold the plan clock
            if seg == k:
                qt, vt, at = plan.sample(t_next)
            else:
                qt, vt, at = plan.segments[seg].path.waypoints[-1], np.zeros(7), np.zeros(7)
            if on_line and len(plan.segments[seg].path.waypoints) == 2:
                out = self._line_step(plan.segments[seg].path.waypoints, q, v, a, qt, vt, at)
                if out is not None:
                    t_plan = t_next
                    width, force = plan.gripper_command(t_plan)
                    done = float(t_plan >= plan.duration and np.abs(out[1]).max() < 1e-9)
                    self._write(state, x, *out, width, force, t_plan, done, seg, True)
                    return
                on_line = False
            inp.target_position, inp.target_velocity, inp.target_acceleration = qt, vt, at
            t_plan = t_next
            width, force = plan.gripper_command(t_plan)
            done = float(t_plan >= plan.duration)
        traj = self._calculate(inp, zero_acceleration_fallback=slot.plan is not None)
        if traj is not None:
            step = min(self.period, traj.duration)
            qn, vn, an = traj.at_time(step)
            q, v, a = np.array(qn), np.array(vn), np.array(an)
            if step < self.period:  # target reached within this step: rest there
                q = np.asarray(inp.target_position, float) if slot.mode != _STOP else q
                v, a = np.asarray(inp.target_velocity, float), np.asarray(inp.target_acceleration, float)
        at_rest = np.abs(v).max() < 1e-9 and np.abs(a).max() < 1e-9
        if done and not at_rest:
            done = 0.0
        self._write(state, x, q, v, a, width, force, t_plan, done, seg, on_line)

    @staticmethod
    def _starts_at(plan: Plan, k: int, q: np.ndarray, v: np.ndarray, a: np.ndarray | None = None) -> bool:
        start = plan.segments[k].path.waypoints[0]
        still = a is None or np.abs(a).max() < 1e-3
        return bool(np.abs(q - start).max() < 1e-5 and np.abs(v).max() < 1e-4 and still)

    def _line_step(self, wp, q, v, a, qt, vt, at):
        """One jerk-limited step along the straight segment ``wp [2, 7]``: a 1-D ruckig problem in the
        path coordinate s (q = A + s (B - A)), so the command never leaves the checked line."""
        A, d = wp[0], wp[1] - wp[0]
        dd = float(d @ d)
        if dd < 1e-18:
            return None
        ad = np.abs(d)
        nz = ad > 1e-12
        inp = InputParameter(1)
        inp.current_position = [float((q - A) @ d / dd)]
        inp.current_velocity = [float(v @ d / dd)]
        inp.current_acceleration = [float(a @ d / dd)]
        if qt is None:  # stop: velocity interface, come to rest on the line
            inp.control_interface = ControlInterface.Velocity
        else:
            inp.target_position = [float((qt - A) @ d / dd)]
        inp.target_velocity = [float(vt @ d / dd)]
        inp.target_acceleration = [float(at @ d / dd)]
        inp.max_velocity = [float(np.min(self.limits.velocity[nz] / ad[nz]))]
        inp.max_acceleration = [float(np.min(self.limits.acceleration[nz] / ad[nz]))]
        inp.max_jerk = [float(np.min(self.limits.jerk[nz] / ad[nz]))]
        for zero_acc in (False, True):
            if zero_acc:
                inp.target_acceleration = [0.0]
            traj = Trajectory(1)
            try:
                res = Ruckig(1, self.period).calculate(inp, traj)
            except RuckigError:
                continue
            if res in (Result.Working, Result.Finished):
                step = min(self.period, traj.duration)
                (s,), (sd,), (sdd,) = traj.at_time(step)
                if step < self.period and qt is not None:
                    s, sd, sdd = inp.target_position[0], inp.target_velocity[0], inp.target_acceleration[0]
                return A + s * d, sd * d, sdd * d
        return None

    def _calculate(self, inp: InputParameter, zero_acceleration_fallback: bool) -> Trajectory | None:
        """Ruckig trajectory from the current to the target state.

        Used off the plan's lines (after a mid-motion switch, or for stops). After a failed calculation
        (rare ruckig edge cases) it retries unsynchronised, then with zero target acceleration.
        """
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

    def _write(self, state: State, x, q, v, a, width, force, t_plan, done, seg, on_line) -> None:
        x[:7], x[7:14], x[14:21] = q, v, a
        x[21], x[22], x[23], x[24], x[25], x[26] = width, force, t_plan, done, seg, float(on_line)
        state.get_mutable_discrete_state(self._x).set_value(x)
