"""The scripted demonstrator: varied, successful demonstrations recorded as the robot would see them.

For a scene drawn from a task's demonstration distribution, it chooses target gripper poses the way
a person would vary them (mug: anywhere on the rim, with a varied approach tilt; bottle: at the cap,
at any yaw; place: the mug hung by its handle on the peg, the bottle upright anywhere on the tray at
any yaw), executes them in the station and keeps the demonstration only when both stages succeed.
What it stores (:class:`manip_system.learning.dataset.Demo`):

- pick: the scene cloud O_s before the pick (W), the gripper's own cloud O_e (G) at the task's
  opening, and the demonstrated grasp X_WG;
- place: the scene cloud before the place, without the points around the gripper (W), the gripper
  and held object as the cameras see them after the lift (G), and the demonstrated place X_WG.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from manip_system import __version__
from manip_system.demos.scripted import (
    SETTLE_AFTER_RELEASE,
    follow,
    make_planner,
    observe,
    place_reachable_first,
    place_target,
    symmetric_flip,
)
from manip_system.eval import success
from manip_system.learning.dataset import Demo, StageDemo, save_demo
from manip_system.planning.plans import Plan
from manip_system.sim.gripper_cloud import gripper_cloud
from manip_system.sim.perception import GraspCrop
from manip_system.sim.runner import StationRunner
from manip_system.sim.station import Station, build_station
from manip_system.sim.tasks import (
    GRASP_OPENING,
    TASK_OBJECTS,
    inspection_pose,
    sample_task_scenario,
)

#: Largest tilt of a demonstrated mug approach away from vertical, about the rim's tangent [rad].
MAX_APPROACH_TILT = 0.3
#: Minimum lift for a pick to count (as in the evaluation) [m].
MIN_LIFT = 0.08


@dataclass(frozen=True)
class Attempt:
    """One demonstration attempt: the demo when it succeeded, else the reason it was dropped."""

    seed: int
    demo: Demo | None
    reason: str
    seconds: float


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    X = np.eye(4)
    X[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return X


def move_to_inspection(planner, runner: StationRunner) -> bool:
    """Move the held object to the inspection pose (IK, then a joint-space motion); False if unreachable."""
    res = planner.ik.solve(inspection_pose(runner.X_WG()), runner.q(), check_held=False)
    if not res.success:
        return False
    runner.advance_to(runner.move_through([res.q], speed=0.3) + 0.5)
    return True


def demonstrated_grasps(station: Station, runner: StationRunner, task: str, rng: np.random.Generator,
                        n: int = 24) -> np.ndarray:
    """``n`` random grasps X_WG of the task object, in a random order (a person's varied choices)."""
    obj_name, _ = TASK_OBJECTS[task]
    obj = station.object_models[obj_name]
    X_WO = runner.X_WO(obj_name)
    out = []
    for _ in range(n):
        if task == "mug_on_hanger":
            a = obj.handle_clearance_angle()
            X_OG = obj.rim_grasp(rng.uniform(a, 2 * np.pi - a)) @ _rot_y(rng.uniform(-MAX_APPROACH_TILT, MAX_APPROACH_TILT))
        else:
            X_OG = obj.cap_grasp(rng.uniform(0.0, 2 * np.pi))
        X = X_WO @ X_OG
        out.append(symmetric_flip(X) if rng.uniform() < 0.5 else X)
    return np.stack(out)


def demonstrated_place(station: Station, runner: StationRunner, task: str, rng: np.random.Generator) -> np.ndarray:
    """A target pose X_WO of the held object: the hanging pose, or a random upright pose on the tray."""
    obj_name, target_name = TASK_OBJECTS[task]
    if task == "mug_on_hanger":
        return place_target(station, runner, task)[0]
    tray, bottle = station.object_models[target_name], station.object_models[obj_name]
    X_WS = runner.X_WO(target_name) @ tray.X_OS
    free = np.maximum(tray.inner_half_extents - bottle.body_radius - 0.012, 0.0)
    c, s = np.cos(yaw := rng.uniform(-np.pi, np.pi)), np.sin(yaw)
    X_SO = np.eye(4)
    X_SO[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    X_SO[:3, 3] = (rng.uniform(-free[0], free[0]), rng.uniform(-free[1], free[1]), 0.004)
    return X_WS @ X_SO


def collect_one(task: str, seed: int, *, split: str = "default", meshcat: Any = None) -> Attempt:
    """Attempt one demonstration of ``task`` on the scene of ``seed`` drawn from ``split``."""
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 7])
    station = build_station(sample_task_scenario(task, seed, split), meshcat=meshcat)
    runner = StationRunner(station)
    planner = make_planner(station, runner, task)
    obj_name, target_name = TASK_OBJECTS[task]
    runner.advance(0.3)

    def fail(reason: str) -> Attempt:
        return Attempt(seed, None, reason, time.perf_counter() - t0)

    scene_pick = observe(station, runner)
    X_WO_start = runner.X_WO(obj_name)
    X_WO_place = demonstrated_place(station, runner, task, rng)
    grasps = place_reachable_first(planner, demonstrated_grasps(station, runner, task, rng), X_WO_place,
                                   X_WO_start, runner.q())
    picked = planner.filter_candidates(grasps, runner.q(), stage="pick", cloud_xyz_W=scene_pick.xyz)
    if not picked.success:
        return fail("no feasible grasp")
    pick = picked.plan
    follow(runner, pick)
    X_GO = np.linalg.inv(runner.X_WG()) @ runner.X_WO(obj_name)
    lift = runner.X_WO(obj_name)[2, 3] - X_WO_start[2, 3]
    if lift < MIN_LIFT:
        return fail(f"pick failed: lifted {lift * 100:.1f} cm")

    # Show the held object to the cameras away from everything else, observe it with the gripper,
    # then the scene without them.
    if not move_to_inspection(planner, runner):
        return fail("inspection pose unreachable")
    X_GO = np.linalg.inv(runner.X_WG()) @ runner.X_WO(obj_name)
    perception_context = station.perception.GetMyContextFromRoot(runner.context)
    crop = GraspCrop(runner.X_WG())
    grasp_place = station.perception.grasp_cloud(perception_context, crop)
    scene_place = station.perception.scene_cloud(perception_context, exclude=crop)

    X_WG_place = X_WO_place @ np.linalg.inv(X_GO)
    runner_target_pose = runner.X_WO(target_name)
    _, approach_W = place_target(station, runner, task)
    place = planner.plan_place(X_WG_place, runner.q(), held_object_xyz_G=pick.held_object_xyz_G,
                               cloud_xyz_W=scene_place.xyz, approach_W=approach_W)
    if not isinstance(place, Plan):
        return fail(f"no feasible place: {place.describe()}")
    follow(runner, place)
    runner.advance(SETTLE_AFTER_RELEASE)
    if task == "mug_on_hanger":
        query = runner.output("query_object")
        check = success.mug_hangs(station.plant, runner.plant_context, query, station.objects[obj_name], target_name)
    else:
        tray = station.object_models[target_name]
        check = success.bottle_upright_on_tray(runner.X_WO(obj_name), runner.X_WO(target_name) @ tray.X_OS,
                                               tuple(tray.inner_half_extents))
    if not check.ok:
        return fail(f"place failed: {check.reason}")

    grasp_pick = gripper_cloud(station.plant, station.scene_graph, station.robot.wsg, GRASP_OPENING[task])
    meta = {
        "seed": seed,
        "scenario": station.scenario.name,
        "instances": {n: m.params() for n, m in station.object_models.items()},
        "opening": GRASP_OPENING[task],
        "split": split,
        "place_flipped": bool(place.info.get("flipped", False)),
        # The demonstrated final motions, which the learner's templates carry over (see
        # manip_system.learning.templates).
        "approach_W": {"pick": final_motion_W(pick, "pregrasp", "grasp"),
                       "place": final_motion_W(place, "preplace", "place")},
        # Ground truth for offline evaluation (never an input of the learner).
        "truth": {
            "X_WO_pick": X_WO_start.tolist(),
            "X_GO_place": X_GO.tolist(),
            "X_W_target": runner_target_pose.tolist(),
        },
        "versions": {"manip_system": __version__, "drake": _drake_version()},
    }
    demo = Demo(
        task,
        pick=StageDemo(scene_pick, grasp_pick, pick.key_pose("grasp").X_WG),
        place=StageDemo(scene_place, grasp_place, place.key_pose("place").X_WG),
        meta=meta,
    )
    return Attempt(seed, demo, "success", time.perf_counter() - t0)


def final_motion_W(plan: Plan, start: str, end: str) -> list[float]:
    """Unit world direction of ``plan``'s straight motion from key pose ``start`` to ``end``."""
    d = plan.key_pose(end).X_WG[:3, 3] - plan.key_pose(start).X_WG[:3, 3]
    return [float(v) for v in d / np.linalg.norm(d)]


def _drake_version() -> str:
    from importlib.metadata import version

    return version("drake")


def collect(
    task: str,
    num_demos: int,
    out_dir: str | Path,
    *,
    seed: int = 0,
    split: str = "default",
    max_attempts: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Collect ``num_demos`` successful demonstrations into ``out_dir`` (one ``demo_XXXX.npz`` each).

    Scene seeds run ``seed, seed + 1, ...`` in ``split``; failed attempts are skipped and reported.
    Demonstrations of the default split train models; those of other splits (and other seeds)
    serve as held-out scenes, whose ``meta["truth"]`` the offline evaluation reads.

    Returns:
        A JSON-ready report: the files written, every attempt's seed and reason, and timings.
    """
    from tqdm import tqdm

    if num_demos < 1:
        raise ValueError(f"num_demos must be >= 1, got {num_demos}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    max_attempts = max_attempts or 3 * num_demos
    written, attempts = [], []
    bar = tqdm(total=num_demos, desc=f"collect {task}", unit="demo", disable=not progress)
    s = seed
    while len(written) < num_demos and len(attempts) < max_attempts:
        a = collect_one(task, s, split=split)
        attempts.append({"seed": a.seed, "reason": a.reason, "seconds": round(a.seconds, 2)})
        if a.demo is not None:
            path = out_dir / f"demo_{len(written):04d}.npz"
            save_demo(path, a.demo)
            written.append(str(path))
            bar.update(1)
        bar.set_postfix(attempts=len(attempts))
        s += 1
    bar.close()
    return {
        "task": task,
        "num_demos": len(written),
        "requested": num_demos,
        "files": written,
        "attempts": attempts,
        "seconds": round(sum(a["seconds"] for a in attempts), 2),
    }
