"""Scripted pick-and-place from ground truth: proves the station's physics before anything is learned.

Grasp and place frames come from the objects' own parameters (mug: a rim grasp, hung by the handle on
the peg; bottle: a cap grasp, stood upright on the tray), motions from the planner (IK, collision-
checked joint paths, toppra timing), and the station's controllers execute them. The demonstrator
builds on the same steps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from manip_system.eval import success
from manip_system.planning.collision import CollisionModel
from manip_system.planning.config import PlannerConfig
from manip_system.planning.planner import Planner
from manip_system.planning.plans import Plan
from manip_system.sim.conversions import drake_to_cloud
from manip_system.sim.runner import StationRunner
from manip_system.sim.station import Station, build_station
from manip_system.sim.tasks import GRASP_OPENING, LIFT_HEIGHT, TASK_OBJECTS, sample_task_scenario

#: Time after release before the place is judged [s].
SETTLE_AFTER_RELEASE = 3.0


@dataclass
class EpisodeOutcome:
    """What an episode did. ``to_json()`` has the fields every ``run`` command prints."""

    task: str
    seed: int
    split: str
    success: bool = False
    pick_success: bool = False
    place_success: bool = False
    reason: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "seed": self.seed,
            "split": self.split,
            "success": self.success,
            "pick_success": self.pick_success,
            "place_success": self.place_success,
            "reason": self.reason,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
            **self.info,
        }


def _nominal_top_down(p_WG: np.ndarray) -> np.ndarray:
    """A comfortable top-down gripper orientation at ``p_WG``: z down, x across the reach direction."""
    radial = np.array([p_WG[0], p_WG[1], 0.0])
    radial /= max(np.linalg.norm(radial), 1e-9)
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(z, radial)
    return np.stack([x, np.cross(z, x), z], axis=1)


def rank_grasps(X_WG: np.ndarray) -> np.ndarray:
    """Order candidate grasps by how close they are to a comfortable top-down wrist orientation."""
    cost = []
    for X in X_WG:
        R0 = _nominal_top_down(X[:3, 3])
        # The WSG is symmetric about z_G: a grasp and its 180° turn are the same grasp.
        c = [np.arccos(np.clip((np.trace(R0.T @ X[:3, :3] @ np.diag(s)) - 1) / 2, -1, 1)) for s in ((1, 1, 1), (-1, -1, 1))]
        cost.append(min(c))
    return X_WG[np.argsort(cost)]


def symmetric_flip(X_WG: np.ndarray) -> np.ndarray:
    """The same grasp turned 180° about z_G (the WSG's fingers are interchangeable)."""
    return X_WG @ np.diag([-1.0, -1.0, 1.0, 1.0])


def grasp_candidates(station: Station, runner: StationRunner, task: str) -> np.ndarray:
    """Ground-truth grasp poses X_WG of the task object, best ranked first."""
    obj_name, _ = TASK_OBJECTS[task]
    obj = station.object_models[obj_name]
    X_WO = runner.X_WO(obj_name)
    X_OG = obj.rim_grasp_poses(16) if task == "mug_on_hanger" else obj.cap_grasp_poses(8)
    X_WG = np.einsum("ij,kjl->kil", X_WO, X_OG)
    X_WG = np.concatenate([X_WG, np.stack([symmetric_flip(X) for X in X_WG])])
    return rank_grasps(X_WG)


def place_target(station: Station, runner: StationRunner, task: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(X_WO target of the held object, world approach direction or None for "from above")."""
    obj_name, target_name = TASK_OBJECTS[task]
    obj, target = station.object_models[obj_name], station.object_models[target_name]
    X_WT = runner.X_WO(target_name)
    if task == "mug_on_hanger":
        X_WO = X_WT @ target.X_O_mug_hang(obj)
        peg_axis_W = X_WT[:3, :3] @ target.X_OP[:3, 2]
        return X_WO, -peg_axis_W  # thread the handle onto the peg, towards its root
    X_WS = X_WT @ target.X_OS
    X_WO = X_WS.copy()
    X_WO[2, 3] += 0.004  # release just above the plate
    # Keep the bottle's current yaw about the vertical.
    yaw_now = runner.X_WO(obj_name)[:3, :3]
    X_WO[:3, :3] = X_WS[:3, :3] @ _yaw_only(X_WS[:3, :3].T @ yaw_now)
    return X_WO, None


def place_reachable_first(
    planner: Planner, X_WG: np.ndarray, X_WO_target: np.ndarray, X_WO: np.ndarray, q: np.ndarray,
    *, margin: float = 0.15,
) -> np.ndarray:
    """Reorder grasps by how well their implied place pose (the same grasp with the object at
    ``X_WO_target``) can be reached: first those whose IK solution keeps ``margin`` rad from every
    joint limit (the grasp taken in simulation differs from the planned one by a few mm), then the
    merely reachable ones, then the rest; the rank order is kept within each group."""
    X_OW = np.linalg.inv(X_WO)
    lo, hi = planner.model.q_lower, planner.model.q_upper
    group = []
    for X in X_WG:
        res = planner.ik.solve(X_WO_target @ X_OW @ X, q)
        if not res.success:
            group.append(2)
        else:
            group.append(0 if np.min(np.minimum(res.q - lo, hi - res.q)) > margin else 1)
    return X_WG[np.argsort(group, kind="stable")]


def _yaw_only(R: np.ndarray) -> np.ndarray:
    yaw = np.arctan2(R[1, 0], R[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def follow(runner: StationRunner, plan: Plan, *, dt: float = 0.01, settle: float = 0.2) -> float:
    """Execute a planned motion in simulation; returns the wall time it took."""
    ts, q, qd, _ = plan.sample_grid(dt)
    start = time.perf_counter()
    t_end = runner.follow_samples(ts, q, qd, [(a.time, a.width) for a in plan.gripper])
    runner.advance_to(t_end + settle)
    return time.perf_counter() - start


def observe(station: Station, runner: StationRunner):
    """The fused scene cloud at the current state (core PointCloud, world frame), drawn in Meshcat."""
    cloud = drake_to_cloud(runner.output("scene_point_cloud"))
    if station.meshcat is not None:
        from manip_system.viz.meshcat_draw import draw_cloud

        draw_cloud(station.meshcat, "scene_cloud", cloud)
    return cloud


def task_planner_config(task: str) -> PlannerConfig:
    """Planner settings of every episode of ``task`` (scripted, demonstrated and learned)."""
    return PlannerConfig(lift_height=LIFT_HEIGHT, grasp_width_open=GRASP_OPENING[task], num_seeds=8)


def make_planner(station: Station, runner: StationRunner, task: str) -> Planner:
    """The planner for scripted and demonstrated episodes of ``task`` in ``runner``'s diagram."""
    config = task_planner_config(task)
    return Planner(
        CollisionModel(runner.diagram, station.plant, station.scene_graph,
                       iiwa=station.robot.iiwa, wsg=station.robot.wsg, config=config)
    )


def run_scripted_episode(
    task: str = "mug_on_hanger",
    seed: int = 0,
    *,
    split: str = "default",
    meshcat: Any = None,
    record: str | None = None,
    hold_seconds: float = 2.0,
) -> dict[str, Any]:
    """Run one scripted pick-and-place and return its outcome as a JSON-ready dict.

    Args:
        task: "mug_on_hanger" or "bottle_on_tray".
        seed: scene seed (object instances, poses, distractors).
        split: scene distribution (see ``manip_system.sim.tasks.SPLITS``).
        meshcat: a Meshcat instance, True to start one, or None.
        record: write a standalone HTML recording of the episode to this path.
        hold_seconds: how long the lifted object is held before it is judged.

    Returns:
        ``EpisodeOutcome.to_json()``: ``success``, ``pick_success``, ``place_success``, ``reason``,
        ``timings`` and the instances' parameters.
    """
    t_start = time.perf_counter()
    out = EpisodeOutcome(task, seed, split)
    if meshcat is True or (record and meshcat is None):
        from manip_system.viz.meshcat_draw import start_meshcat

        meshcat = start_meshcat()
    scenario = sample_task_scenario(task, seed, split)
    station = build_station(scenario, meshcat=meshcat or None)
    out.info["instances"] = {n: m.params() for n, m in station.object_models.items()}
    runner = StationRunner(station)
    if record and meshcat:
        meshcat.StartRecording()
    planner = make_planner(station, runner, task)
    out.timings["setup"] = time.perf_counter() - t_start
    runner.advance(0.3)  # let objects settle on the table
    try:
        _pick_and_place(out, station, runner, planner, hold_seconds)
    finally:
        out.timings["total"] = time.perf_counter() - t_start
        out.info["sim_seconds"] = round(runner.time, 3)
        if record and meshcat:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            from manip_system.viz.meshcat_draw import save_recording

            save_recording(meshcat, record)
            out.info["recording"] = str(record)
    return out.to_json()


def _pick_and_place(
    out: EpisodeOutcome, station: Station, runner: StationRunner, planner: Planner, hold_seconds: float
) -> None:
    """The episode's steps; fills ``out`` and returns at the first failure."""
    task = out.task
    obj_name, target_name = TASK_OBJECTS[task]
    plant = station.plant
    t = time.perf_counter()
    cloud = observe(station, runner)
    out.timings["perception"] = time.perf_counter() - t
    X_WO_start = runner.X_WO(obj_name)

    t = time.perf_counter()
    candidates = place_reachable_first(planner, grasp_candidates(station, runner, task),
                                       *place_target(station, runner, task)[:1], X_WO_start, runner.q())
    result = planner.filter_candidates(candidates, runner.q(), stage="pick", cloud_xyz_W=cloud.xyz)
    out.timings["planning"] = time.perf_counter() - t
    if not result.success:
        out.reason = "no feasible grasp: " + "; ".join(r.describe() for r in result.rejections[:3])
        return
    pick = result.plan
    out.timings["execution"] = follow(runner, pick)
    X_GO_grasp = np.linalg.inv(runner.X_WG()) @ runner.X_WO(obj_name)
    runner.advance(hold_seconds)
    X_GO_now = np.linalg.inv(runner.X_WG()) @ runner.X_WO(obj_name)
    check = success.lifted_and_held(
        X_WO_start, runner.X_WO(obj_name), X_GO_grasp, X_GO_now, min_lift=LIFT_HEIGHT - 0.02
    )
    out.pick_success = check.ok
    out.info["pick_check"] = {"reason": check.reason, **check.values}
    if not check.ok:
        out.reason = f"pick failed: {check.reason}"
        return

    # Place: the held object's target pose, reached with the grasp as it is now.
    X_WO_target, approach_W = place_target(station, runner, task)
    X_WG_place = X_WO_target @ np.linalg.inv(X_GO_now)
    t = time.perf_counter()
    cloud = observe(station, runner)
    out.timings["perception"] += time.perf_counter() - t
    t = time.perf_counter()
    place = planner.plan_place(
        X_WG_place, runner.q(), held_object_xyz_G=pick.held_object_xyz_G, cloud_xyz_W=cloud.xyz,
        **({"approach_W": approach_W} if approach_W is not None else {}),
    )
    out.timings["planning"] += time.perf_counter() - t
    if not isinstance(place, Plan):
        out.reason = f"no feasible place: {place.describe()}"
        return
    out.timings["execution"] += follow(runner, place)
    t = time.perf_counter()
    runner.advance(SETTLE_AFTER_RELEASE)
    out.timings["execution"] += time.perf_counter() - t

    plant_context = runner.plant_context
    query = runner.output("query_object")
    obj_instance = station.objects[obj_name]
    if task == "mug_on_hanger":
        check = success.mug_hangs(plant, plant_context, query, obj_instance, target_name)
    else:
        tray = station.object_models[target_name]
        X_WS = runner.X_WO(target_name) @ tray.X_OS
        check = success.bottle_upright_on_tray(runner.X_WO(obj_name), X_WS, tuple(tray.inner_half_extents))
    out.place_success = check.ok
    out.info["place_check"] = {"reason": check.reason, **check.values}
    out.success = out.pick_success and out.place_success
    out.reason = "success" if out.success else f"place failed: {check.reason}"
