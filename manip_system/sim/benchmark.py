"""``manip-system bench sim``: station real-time factor with and without cameras, cloud timing."""

from __future__ import annotations

import platform
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from manip_system.sim.scenario import load_scenario
from manip_system.sim.station import build_station


def _fix_robot_inputs(station, context) -> None:
    d = station.diagram
    d.GetInputPort("iiwa.position").FixValue(context, np.asarray(station.scenario.q0))
    d.GetInputPort("wsg.position").FixValue(context, [station.scenario.wsg_opening])
    d.GetInputPort("wsg.force_limit").FixValue(context, [40.0])


def run(task: str = "mug_on_hanger", sim_seconds: float = 2.0, camera_rate_hz: float = 10.0) -> dict:
    """Measure the station on this machine.

    Returns:
        A JSON-ready dict with ``rtf_physics`` (cameras not evaluated), ``rtf_with_cameras`` (scene cloud
        evaluated at ``camera_rate_hz``), ``scene_cloud_seconds`` (median time to render all cameras
        and fuse one cloud) and ``scene_cloud_points``.
    """
    scenario = load_scenario(task)
    t0 = time.perf_counter()
    station = build_station(scenario)
    build_s = time.perf_counter() - t0
    d = station.diagram

    def simulate(with_cameras: bool) -> float:
        sim = Simulator(d)
        ctx = sim.get_mutable_context()
        _fix_robot_inputs(station, ctx)
        sim.Initialize()
        port = d.GetOutputPort("scene_point_cloud")
        start = time.perf_counter()
        if with_cameras:
            dt = 1.0 / camera_rate_hz
            t = 0.0
            while t < sim_seconds - 1e-9:
                t += dt
                sim.AdvanceTo(t)
                port.Eval(ctx)
        else:
            sim.AdvanceTo(sim_seconds)
        return sim_seconds / (time.perf_counter() - start)

    rtf_physics = simulate(False)
    rtf_cameras = simulate(True)

    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    _fix_robot_inputs(station, ctx)
    times, n_points = [], 0
    for k in range(5):
        sim.AdvanceTo(0.01 * (k + 1))  # new state, so the cameras must render again
        start = time.perf_counter()
        cloud = d.GetOutputPort("scene_point_cloud").Eval(ctx)
        times.append(time.perf_counter() - start)
        n_points = cloud.size()
    return {
        "benchmark": "sim",
        "task": task,
        "time_step": scenario.time_step,
        "cameras": [f"{c.name} {c.width}x{c.height}" for c in scenario.cameras],
        "build_seconds": round(build_s, 3),
        "sim_seconds": sim_seconds,
        "rtf_physics": round(rtf_physics, 3),
        "rtf_with_cameras": round(rtf_cameras, 3),
        "camera_rate_hz": camera_rate_hz,
        "scene_cloud_seconds": round(float(np.median(times)), 4),
        "scene_cloud_points": int(n_points),
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
    }
