"""Drive a station from Python, stage by stage: joint-space motions, gripper commands, waits.

A :class:`StationRunner` puts the station diagram beside two trajectory sources (iiwa joint positions
and WSG finger separation) and a constant force limit, and appends motions at the current simulated
time, continuing from the last command so the command never jumps. It is what scripted episodes
and the demonstrator use; the learned full stack uses the Supervisor system instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial, Trajectory

from manip_system.core.frames import X_BG
from manip_system.sim.conversions import to_matrix
from manip_system.sim.station import Station

#: Fraction of the iiwa's joint velocity limits used by :meth:`StationRunner.move_to` timing.
IIWA_VELOCITY_LIMITS = np.array([1.48353, 1.48353, 1.74533, 1.30900, 2.26893, 2.35619, 2.35619])


#: Time over which a gripper width step is ramped [s].
WSG_RAMP = 0.3


class StationRunner:
    """Simulates ``station`` with commands appended at the current time.

    Args:
        station: a built station.
        grip_force: WSG force limit [N].
        realtime_rate: Simulator target real-time rate (0: as fast as possible).
    """

    def __init__(self, station: Station, *, grip_force: float = 40.0, realtime_rate: float = 0.0) -> None:
        self.station = station
        builder = DiagramBuilder()
        st = builder.AddNamedSystem("station", station.diagram)
        q0 = np.asarray(station.scenario.q0, dtype=float)
        self._iiwa_src = builder.AddNamedSystem(
            "iiwa.command", TrajectorySource(PiecewisePolynomial(q0.reshape(-1, 1)))
        )
        self._wsg_src = builder.AddNamedSystem(
            "wsg.command", TrajectorySource(PiecewisePolynomial(np.array([[station.scenario.wsg_opening]])))
        )
        force = builder.AddNamedSystem("wsg.force", ConstantVectorSource([grip_force]))
        builder.Connect(self._iiwa_src.get_output_port(), st.GetInputPort("iiwa.position"))
        builder.Connect(self._wsg_src.get_output_port(), st.GetInputPort("wsg.position"))
        builder.Connect(force.get_output_port(), st.GetInputPort("wsg.force_limit"))
        self.diagram = builder.Build()
        self.diagram.set_name("station_runner")
        self._station_system = st
        self.simulator = Simulator(self.diagram)
        self.simulator.set_target_realtime_rate(realtime_rate)
        self.context = self.simulator.get_mutable_context()
        self.station_context = st.GetMyMutableContextFromRoot(self.context)
        self.plant_context = station.plant.GetMyMutableContextFromRoot(self.context)
        self._iiwa_traj: Trajectory = PiecewisePolynomial(q0.reshape(-1, 1))
        self._wsg_traj: Trajectory = PiecewisePolynomial(np.array([[station.scenario.wsg_opening]]))
        self.simulator.Initialize()

    # ----------------------------------------------------------------- state
    @property
    def time(self) -> float:
        return float(self.context.get_time())

    def output(self, name: str):
        """Evaluate a station output port by name."""
        return self._station_system.GetOutputPort(name).Eval(self.station_context)

    def q(self) -> np.ndarray:
        """Measured iiwa joint positions [7]."""
        return np.asarray(self.output("iiwa.position_measured"), dtype=float).copy()

    def q_commanded(self) -> np.ndarray:
        """The iiwa command at the current time (motions continue from it)."""
        return np.asarray(self._iiwa_traj.value(self.time), dtype=float).ravel()

    def wsg_width(self) -> float:
        return float(self.output("wsg.state_measured")[0])

    def X_WG(self) -> np.ndarray:
        """Pose of the gripper frame G in the world (from the simulated plant)."""
        plant = self.station.plant
        body = plant.GetBodyByName("body", self.station.robot.wsg)
        return to_matrix(plant.EvalBodyPoseInWorld(self.plant_context, body)) @ X_BG

    def X_WO(self, name: str) -> np.ndarray:
        """Pose of object ``name``'s body frame in the world."""
        plant = self.station.plant
        instance = self.station.objects[name]
        body = plant.get_body(plant.GetBodyIndices(instance)[0])
        return to_matrix(plant.EvalBodyPoseInWorld(self.plant_context, body))

    # -------------------------------------------------------------- commands
    def move_through(self, waypoints: Sequence[np.ndarray], *, speed: float = 0.3, min_duration: float = 0.5) -> float:
        """Move through joint waypoints with a C2 cubic, each segment timed to use at most ``speed``
        of the velocity limits (with a 1.5x margin for the cubic's peak); returns the end time."""
        q_now = self.q_commanded()
        qs = [q_now] + [np.asarray(q, dtype=float) for q in waypoints]
        times = [self.time]
        for a, b in zip(qs[:-1], qs[1:]):
            dt = max(min_duration, 1.5 * float(np.max(np.abs(b - a) / (speed * IIWA_VELOCITY_LIMITS))))
            times.append(times[-1] + dt)
        traj = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            times, np.stack(qs, axis=1), np.zeros((7, 1)), np.zeros((7, 1))
        )
        self._iiwa_traj = traj
        self._iiwa_src.UpdateTrajectory(traj)
        return times[-1]

    def follow_samples(
        self, times: np.ndarray, q: np.ndarray, qd: np.ndarray, gripper: Sequence[tuple[float, float]] = ()
    ) -> float:
        """Follow a sampled arm trajectory starting now, with optional gripper width steps.

        Args:
            times: ``[T]`` increasing times from 0 [s].
            q, qd: ``[T, 7]`` positions [rad] and velocities [rad/s] (cubic Hermite between samples).
            gripper: ``(time, width)`` pairs, times from 0 [s], widths [m], applied as steps.

        Returns:
            The simulated time at which the motion ends.
        """
        t0 = self.time
        ts = t0 + np.asarray(times, dtype=float)
        traj = PiecewisePolynomial.CubicHermite(ts, np.asarray(q).T, np.asarray(qd).T)
        self._iiwa_traj = traj
        self._iiwa_src.UpdateTrajectory(traj)
        if len(gripper):
            w_now = float(np.asarray(self._wsg_traj.value(t0)).ravel()[0])
            gt = [t0] + [t0 + float(t) + 1e-6 for t, _ in gripper]
            gw = [w_now] + [float(w) for _, w in gripper]
            # Each width is reached over WSG_RAMP seconds, so the fingers close or open smoothly.
            knots_t, knots_w = [gt[0]], [gw[0]]
            for t, w in zip(gt[1:], gw[1:]):
                knots_t += [t, t + WSG_RAMP]
                knots_w += [knots_w[-1], w]
            order = np.argsort(knots_t, kind="stable")
            kt = np.maximum.accumulate(np.asarray(knots_t)[order])
            kt = kt + 1e-9 * np.arange(len(kt))
            wtraj = PiecewisePolynomial.FirstOrderHold(kt, np.asarray(knots_w)[order].reshape(1, -1))
            self._wsg_traj = wtraj
            self._wsg_src.UpdateTrajectory(wtraj)
        return float(ts[-1])

    def advance_to(self, t: float) -> None:
        self.simulator.AdvanceTo(t)

    def advance(self, seconds: float) -> None:
        self.simulator.AdvanceTo(self.time + seconds)

