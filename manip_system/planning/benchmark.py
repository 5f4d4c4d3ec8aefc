"""``manip-system bench planner``: time to filter 10 candidates and plan a full pick-and-place.

Each scene is a table with the station's layout, the iiwa + WSG, a known fixture box (a shelf post),
a box-shaped object to pick and seeded clutter that is seen only as a point cloud. The 10 pick
candidates mix top-down grasps of the object (random yaw) with unreachable poses and poses inside the
clutter, shuffled into a ranked list; likewise 10 place candidates. The stage time is the wall time of
``Planner.filter_candidates`` (rejections, the chosen plan and its toppra timing).

Station scenes (``run_station``): the task scenes of both tasks (seeds 0-2) built by
``sim.station``, the scene cloud rendered by its cameras, 10 ground-truth grasp candidates of the
object (5 grasps and their 180° turns) filtered for the pick, then the place planned to the task's
target (mug: hung on the peg, threading along it; bottle: on the tray).
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia
from pydrake.systems.framework import Diagram, DiagramBuilder

from manip_system.planning.collision import CollisionModel
from manip_system.planning.config import PlannerConfig
from manip_system.planning.planner import Planner
from manip_system.sim import models

#: iiwa start configuration of every scene (the station's default q0), rad.
Q_START = np.array([0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0])


@dataclass
class PlanningWorld:
    """A small world for planning tests and benchmarks: table, robot, optional fixture boxes.

    Attributes:
        diagram, plant, scene_graph: the built Drake objects.
        robot: the iiwa and WSG model instances.
        fixtures: model instance of the fixture boxes.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    robot: models.RobotModels
    fixtures: ModelInstanceIndex

    def collision_model(self, config: PlannerConfig | None = None) -> CollisionModel:
        return CollisionModel(self.diagram, self.plant, self.scene_graph, iiwa=self.robot.iiwa,
                              wsg=self.robot.wsg, config=config)


def build_planning_world(
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = (),
    *,
    table_center_xy: tuple[float, float] = (0.45, 0.0),
    table_size: tuple[float, float, float] = (1.3, 1.4, 0.1),
    free_boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = (),
) -> PlanningWorld:
    """Table (top at z = 0, as in the station), iiwa + WSG from ``sim.models`` and fixture boxes.

    Args:
        boxes: (centre [3] m, size [3] m) of each fixture box, welded to the world.
        free_boxes: boxes left free (a floating joint each: 7 positions, 6 velocities), as a
            loose object in a station's plant.
        table_center_xy: table centre [m].
        table_size: table box size [m].
    """
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    robot = models.add_iiwa_and_wsg(plant)
    world = plant.world_body()
    X_WT = RigidTransform([table_center_xy[0], table_center_xy[1], -0.5 * table_size[2]])
    plant.RegisterCollisionGeometry(world, X_WT, Box(*table_size), "table", CoulombFriction(1.0, 1.0))
    fixtures = plant.AddModelInstance("fixtures")
    for i, (c, s) in enumerate(boxes):
        body = plant.AddRigidBody(f"fixture_{i}", fixtures, SpatialInertia.SolidBoxWithMass(1.0, *s))
        plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(np.asarray(c, dtype=float)))
        plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*s), f"fixture_{i}", CoulombFriction(1.0, 1.0))
    loose = plant.AddModelInstance("loose") if free_boxes else None
    for i, (c, s) in enumerate(free_boxes):
        body = plant.AddRigidBody(f"loose_{i}", loose, SpatialInertia.SolidBoxWithMass(0.1, *s))
        plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*s), f"loose_{i}", CoulombFriction(1.0, 1.0))
        plant.SetDefaultFloatingBaseBodyPose(body, RigidTransform(np.asarray(c, dtype=float)))
    plant.Finalize()
    plant.SetDefaultPositions(robot.iiwa, Q_START)
    return PlanningWorld(builder.Build(), plant, scene_graph, robot, fixtures)


def box_surface_points(center, size, spacing: float = 0.01, rng: np.random.Generator | None = None) -> np.ndarray:
    """Points ``[N, 3]`` on the five visible faces (all but the bottom) of an axis-aligned box [m]."""
    c, h = np.asarray(center, dtype=float), 0.5 * np.asarray(size, dtype=float)
    pts = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0:
                continue
            u, v = [a for a in range(3) if a != axis]
            gu = np.arange(-h[u], h[u] + 1e-9, spacing)
            gv = np.arange(-h[v], h[v] + 1e-9, spacing)
            U, V = np.meshgrid(gu, gv, indexing="ij")
            p = np.zeros((U.size, 3))
            p[:, u], p[:, v], p[:, axis] = U.ravel(), V.ravel(), sign * h[axis]
            pts.append(p + c)
    out = np.vstack(pts)
    if rng is not None:
        out = out + rng.normal(0.0, 0.001, out.shape)
    return out


def top_down_grasp(p_W: np.ndarray, yaw: float) -> np.ndarray:
    """X_WG with z_G pointing down (-z_W), origin ``p_W`` [3] m, closing axis x_G at ``yaw`` rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, 0] = (c, s, 0.0)
    X[:3, 2] = (0.0, 0.0, -1.0)
    X[:3, 1] = np.cross(X[:3, 2], X[:3, 0])
    X[:3, 3] = p_W
    return X


def grasp_at(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """:func:`top_down_grasp` at the point (x, y, z) [m]."""
    return top_down_grasp(np.array([x, y, z], dtype=np.float64), yaw)


def make_scene(seed: int) -> dict:
    """One seeded benchmark scene: object, clutter cloud, ranked pick and place candidates."""
    rng = np.random.default_rng(seed)
    obj_c = np.array([rng.uniform(0.45, 0.6), rng.uniform(-0.25, -0.05), 0.04])
    obj_size = np.array([0.05, 0.05, 0.08])
    clutter_c = obj_c + np.array([rng.uniform(-0.05, 0.05), rng.uniform(0.16, 0.2), 0.05])
    clutter_size = np.array([0.08, 0.08, 0.10])
    place_c = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.2, 0.35), 0.04])
    cloud = np.vstack([box_surface_points(obj_c, obj_size, rng=rng),
                       box_surface_points(clutter_c, clutter_size, rng=rng),
                       box_surface_points((obj_c[0], obj_c[1], 0.0), (0.4, 0.8, 0.0), 0.02, rng)])

    def candidates(good_p: np.ndarray, blocked_p: np.ndarray) -> np.ndarray:
        good = [top_down_grasp(good_p, rng.uniform(-np.pi / 2, np.pi / 2)) for _ in range(4)]
        far = [top_down_grasp(np.array([rng.uniform(1.3, 1.6), rng.uniform(-0.5, 0.5), 0.2]), 0.0)
               for _ in range(3)]
        blocked = [top_down_grasp(blocked_p + rng.normal(0, 0.01, 3), rng.uniform(-1, 1)) for _ in range(3)]
        bad = far + blocked
        rng.shuffle(bad)
        order = bad[:6] + good[:1] + bad[6:] + good[1:]  # first feasible candidate at rank 6
        return np.stack(order)

    pick = candidates(obj_c + np.array([0, 0, 0.02]), clutter_c)
    place = candidates(place_c + np.array([0, 0, 0.03]), clutter_c)
    return {"cloud": cloud, "pick": pick, "place": place, "object_center": obj_c}


def run_synthetic(num_scenes: int = 5, seed: int = 0) -> dict:
    """The synthetic-scene part of the benchmark (see the module docstring)."""
    t_build = time.perf_counter()
    world = build_planning_world([((0.75, 0.45, 0.25), (0.06, 0.06, 0.5))])
    config = PlannerConfig()
    planner = Planner(world.collision_model(config))
    build_seconds = time.perf_counter() - t_build
    stage_seconds, successes, rejections, durations, ik_first = [], 0, {}, [], []
    for k in range(num_scenes):
        scene = make_scene(seed + k)
        pick = planner.filter_candidates(scene["pick"], Q_START, stage="pick", cloud_xyz_W=scene["cloud"])
        stage_seconds.append(pick.seconds)
        ok = pick.success
        for r in pick.rejections:
            rejections[r.reason.value] = rejections.get(r.reason.value, 0) + 1
        if ok:
            durations.append(pick.plan.duration)
            place = planner.filter_candidates(
                scene["place"], pick.plan.q_end, stage="place", cloud_xyz_W=scene["cloud"],
                held_object_xyz_G=pick.plan.held_object_xyz_G)
            stage_seconds.append(place.seconds)
            ok = place.success
            for r in place.rejections:
                rejections[r.reason.value] = rejections.get(r.reason.value, 0) + 1
            if ok:
                durations.append(place.plan.duration)
        successes += int(ok)
        t = time.perf_counter()
        planner.ik.solve(scene["pick"][6], Q_START)
        ik_first.append(time.perf_counter() - t)
    return {
        "plan_seconds_per_stage": float(np.median(stage_seconds)),
        "plan_seconds_per_stage_max": float(np.max(stage_seconds)),
        "success_rate": successes / num_scenes,
        "num_scenes": num_scenes,
        "candidates_per_stage": 10,
        "stage_seconds": [round(s, 4) for s in stage_seconds],
        "rejections": rejections,
        "ik_seconds_median": float(np.median(ik_first)),
        "plan_duration_seconds_median": float(np.median(durations)) if durations else None,
        "world_build_seconds": build_seconds,
        "config": {"speed_fraction": config.speed_fraction, "check_resolution": config.check_resolution,
                   "num_seeds": config.num_seeds, "seed": seed},
    }


def _station_scene_stages(task: str, seed: int) -> tuple[list[float], bool, dict]:
    """Filter 10 grasp candidates and plan the place in a station scene seen by its cameras."""
    from manip_system.sim.station import build_station  # noqa: PLC0415  (heavy; only here)
    from manip_system.sim.tasks import GRASP_OPENING, TASK_OBJECTS, sample_task_scenario  # noqa: PLC0415

    station = build_station(sample_task_scenario(task, seed, "default"))
    ctx = station.diagram.CreateDefaultContext()
    xyz = station.diagram.GetOutputPort("scene_point_cloud").Eval(ctx).xyzs().T.astype(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    plant, plant_ctx = station.plant, station.plant.GetMyContextFromRoot(ctx)

    def X_WO(name: str) -> np.ndarray:
        body = plant.get_body(plant.GetBodyIndices(station.objects[name])[0])
        return plant.EvalBodyPoseInWorld(plant_ctx, body).GetAsMatrix4()

    obj_name, target_name = TASK_OBJECTS[task]
    obj, target = station.object_models[obj_name], station.object_models[target_name]
    X_OG = obj.rim_grasp_poses(5) if task == "mug_on_hanger" else obj.cap_grasp_poses(5)
    X_OG = np.concatenate([X_OG, X_OG @ np.diag([-1.0, -1.0, 1.0, 1.0])])  # the same grasps turned 180°
    candidates = X_WO(obj_name) @ X_OG
    config = PlannerConfig(lift_height=0.15, grasp_width_open=GRASP_OPENING[task])
    planner = Planner(CollisionModel(station.diagram, plant, station.scene_graph, iiwa=station.robot.iiwa,
                                     wsg=station.robot.wsg, config=config))
    q0 = np.asarray(station.scenario.q0, dtype=np.float64)
    pick = planner.filter_candidates(candidates, q0, cloud_xyz_W=xyz)
    reasons = {}
    for r in pick.rejections:
        reasons[r.reason.value] = reasons.get(r.reason.value, 0) + 1
    if not pick.success:
        return [pick.seconds], False, reasons
    X_GO = np.linalg.inv(candidates[pick.index]) @ X_WO(obj_name)
    approach = None
    if task == "mug_on_hanger":
        X_WT = X_WO(target_name)
        X_WO_target = X_WT @ target.X_O_mug_hang(obj)
        approach = -(X_WT[:3, :3] @ target.X_OP[:3, 2])
    else:
        X_WO_target = X_WO(target_name) @ target.X_OS
        X_WO_target[2, 3] += 0.004
        X_WO_target[:3, :3] = X_WO(obj_name)[:3, :3]
    t = time.perf_counter()
    place = planner.plan_place(X_WO_target @ np.linalg.inv(X_GO), pick.plan.q_end,
                               held_object_xyz_G=pick.plan.held_object_xyz_G, cloud_xyz_W=xyz, approach_W=approach)
    seconds = time.perf_counter() - t
    if not hasattr(place, "segments"):
        reasons[place.reason.value] = reasons.get(place.reason.value, 0) + 1
    return [pick.seconds, seconds], hasattr(place, "segments"), reasons


def run_station(seeds: tuple[int, ...] = (0, 1, 2)) -> dict:
    """The station part: both tasks, each seed; the scene cloud comes from the station's cameras."""
    stage_seconds, ok, reasons, scenes = [], [], {}, []
    for task in ("mug_on_hanger", "bottle_on_tray"):
        for seed in seeds:
            secs, success, why = _station_scene_stages(task, seed)
            stage_seconds += secs
            ok.append(success)
            scenes.append({"task": task, "seed": seed, "success": success, "stage_seconds": [round(x, 4) for x in secs]})
            for k, v in why.items():
                reasons[k] = reasons.get(k, 0) + v
    return {
        "plan_seconds_per_stage": float(np.median(stage_seconds)),
        "plan_seconds_per_stage_max": float(np.max(stage_seconds)),
        "success_rate": float(np.mean(ok)),
        "num_scenes": len(ok),
        "scenes": scenes,
        "rejections": reasons,
    }


def run(num_scenes: int = 5, seed: int = 0, station: bool = True) -> dict:
    """Run the planner benchmark; returns the JSON-ready report.

    Args:
        num_scenes: number of seeded synthetic scenes.
        seed: first synthetic scene seed.
        station: also run the station scenes (both tasks, seeds 0-2, clouds from the cameras).

    Returns:
        ``plan_seconds_per_stage`` (median over every stage of every scene), ``success_rate`` (scenes
        where both the pick and the place found a plan), and the two parts' details.
    """
    synthetic = run_synthetic(num_scenes, seed)
    parts = {"synthetic": synthetic}
    if station:
        parts["station"] = run_station()
    all_stages = [x for p in parts.values() for x in (p["stage_seconds"] if "stage_seconds" in p else
                                                       [y for sc in p["scenes"] for y in sc["stage_seconds"]])]
    n = sum(p["num_scenes"] for p in parts.values())
    successes = sum(p["success_rate"] * p["num_scenes"] for p in parts.values())
    return {
        "benchmark": "planner",
        "plan_seconds_per_stage": float(np.median(all_stages)),
        "plan_seconds_per_stage_max": float(np.max(all_stages)),
        "success_rate": successes / n,
        "num_scenes": n,
        "candidates_per_stage": 10,
        "target_seconds_per_stage": 0.5,
        **parts,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
    }
