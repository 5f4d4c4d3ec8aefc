"""In the station: the arm follows a planned pick approach and lift with < 1 cm error at the gripper.

The station's inverse-dynamics controller gets no reference acceleration, so its lag grows with the
commanded acceleration: at speed fraction 0.5 the peak gripper error was 10.2 mm (during the short,
acceleration-limited lift); the planner's default, 0.4, gave 7.2 mm.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from manip_system.planning.benchmark import top_down_grasp
from manip_system.planning.collision import CollisionModel
from manip_system.planning.config import PlannerConfig
from manip_system.planning.executor import PlanExecutor
from manip_system.planning.planner import Planner
from manip_system.planning.plans import Plan
from manip_system.sim.scenario import load_scenario
from manip_system.sim.station import build_station


def test_station_tracks_planned_pick_approach_lift():
    station = build_station(load_scenario("empty"), cameras=False)
    model = CollisionModel(station.diagram, station.plant, station.scene_graph, iiwa=station.robot.iiwa,
                           wsg=station.robot.wsg)
    planner = Planner(model)
    assert model.config.speed_fraction == PlannerConfig().speed_fraction  # the defaults
    q0 = np.asarray(station.scenario.q0, dtype=float)
    plan = planner.plan_pick(top_down_grasp(np.array([0.55, -0.12, 0.06]), 0.4), q0)
    assert isinstance(plan, Plan), plan

    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    ex = builder.AddSystem(PlanExecutor(q0, period=station.plant.time_step()))
    for port in ("iiwa.position", "wsg.position", "wsg.force_limit"):
        builder.Connect(ex.GetOutputPort(port), st.GetInputPort(port))
    cmd_log = builder.AddSystem(VectorLogSink(7, 0.01))
    meas_log = builder.AddSystem(VectorLogSink(7, 0.01))
    builder.Connect(ex.GetOutputPort("iiwa.position"), cmd_log.get_input_port())
    builder.Connect(st.GetOutputPort("iiwa.position_measured"), meas_log.get_input_port())
    sim = Simulator(builder.Build())
    ctx = sim.get_mutable_context()
    ex.set_plan(ex.GetMyMutableContextFromRoot(ctx), plan)
    sim.AdvanceTo(plan.duration + 1.0)

    q_cmd = cmd_log.FindLog(ctx).data().T
    q_meas = meas_log.FindLog(ctx).data().T
    n = min(len(q_cmd), len(q_meas))
    err = np.linalg.norm(model.p_WG_batch(q_meas[:n]) - model.p_WG_batch(q_cmd[:n]), axis=1)
    assert err.max() < 0.01, f"gripper tracking error {err.max() * 1000:.1f} mm"
    # It got there: the gripper ends at the lift pose, and the WSG was commanded closed.
    X_end = model.X_WG(q_meas[-1])
    assert np.linalg.norm(X_end[:3, 3] - plan.key_pose("lift").X_WG[:3, 3]) < 0.005
    width, _ = station.diagram.GetOutputPort("wsg.state_measured").Eval(st.GetMyContextFromRoot(ctx))
    assert width < 0.01


def test_station_cloud_mug_rim_grasps_filtered_and_planned():
    """Station cameras -> scene cloud -> filter the mug's rim grasps -> pick, then a place."""
    station = build_station(load_scenario("mug_on_hanger"))
    ctx = station.diagram.CreateDefaultContext()
    pc = station.diagram.GetOutputPort("scene_point_cloud").Eval(ctx)
    xyz = pc.xyzs().T.astype(float)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    model = CollisionModel(station.diagram, station.plant, station.scene_graph, iiwa=station.robot.iiwa,
                           wsg=station.robot.wsg)
    planner = Planner(model)
    q0 = np.asarray(station.scenario.q0, dtype=float)
    mug = station.object_models["mug"]
    X_WO = station.scenario.objects[0].pose.matrix()
    candidates = X_WO @ mug.rim_grasp_poses(10)
    # Fully open, the inner finger would go through the far wall of the mug: every candidate is rejected.
    wide = planner.filter_candidates(candidates, q0, cloud_xyz_W=xyz)
    assert not wide.success
    assert all(r.reason.value == "collision" and r.where == "grasp" for r in wide.rejections)
    res = planner.filter_candidates(candidates, q0, cloud_xyz_W=xyz, opening=mug.rim_grasp_opening)
    assert res.success, [r.describe() for r in res.rejections]
    plan = res.plan
    assert plan.gripper[0].width == mug.rim_grasp_opening
    # The held object model is the mug (about its diameter across, its height deep).
    extent = np.ptp(plan.held_object_xyz_G, axis=0)
    assert 0.05 < extent.max() < 0.2
    X_place = candidates[res.index].copy()
    X_place[:3, 3] = (0.5, 0.05, 0.2)
    place = planner.plan_place(X_place, plan.q_end, held_object_xyz_G=plan.held_object_xyz_G,
                               cloud_xyz_W=xyz, opening=mug.rim_grasp_opening)
    assert isinstance(place, Plan), place
