"""``manip-system bench propose``: offline accuracy of the shipped (or given) pose models, no physics.

On held-out scenes (demonstrator episodes on seeds and splits never trained on, whose ground truth
is stored with them), every proposal is compared with the nearest valid target of that scene
(:mod:`manip_system.eval.targets`): top-1 is the fraction of scenes whose best proposal is within
1 cm and 5 degrees of a valid target; top-10 coverage is the mean fraction of the scene's modes
(mug rim sectors, bottle cap yaw sectors, tray quadrants, the four ways a mug's handle threads
on the peg) reached by a
valid proposal among the top 10. A mug release counts as valid slid along the peg and swung about
it within the limits at which released mugs were seen to hang (``report["mug_releases"]``;
:func:`~manip_system.eval.targets.mug_place_error`); ``top1_exact_release`` is its top-1 against the
four exact threaded releases alone.

The models are scored as ``propose(scene, grasp, ...)`` runs by default: told nothing of the
table, which the scene cloud is cropped above, each finds the plane the scene stands on in the
scene cloud itself (:mod:`manip_system.learning.support`) and rules out candidates through it
(each stage's ``support_found`` is the fraction of scenes where it found one). With ``support``
False (``--no-support``) they propose without it, equivariant and blind to the table. With
``floor`` (``--floor``) they are told the table top's height instead (``propose(...,
floor_z=...)``): candidates through the table are turned over while sampled (place models) and
ranked last (:mod:`manip_system.core.floor`); ``report["floor"]`` says which of the three ran.

With ``as_stack``, each stage is also scored as the full stack would use it
(:mod:`manip_system.systems.candidate_pool` with :func:`~manip_system.systems.full_stack.default_supervisor_config`):
the stack asks for ``proposal_pool`` candidates, seats bottle releases on the support the clouds
show, skips candidates whose grasp cloud reaches below the table, tries mug releases from above
first and threads each on the peg its handle meets; pick candidates (refined as the task's full
stack refines them by default, :data:`~manip_system.systems.full_stack.DEFAULT_REFINE_PICKS`: the
mug's alternate refined and sampled ones, the bottle's as sampled) are centred on the pads and
backed off as the planner does,
those still off the pads' middle last. ``stack_top1`` scores the
candidate it would try first. The planner's reachability and collision checks (which skip
candidates) and the held object's points from the pick (the threading here finds the peg with
the grasp cloud's points beyond the finger pads) are not modelled: they need the robot's state.
"""

from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from manip_system.core.paths import REPO_ROOT
from manip_system.eval import targets
from manip_system.learning.dataset import STAGES, Demo, load_demos
from manip_system.learning.pose_model import load_task_models
from manip_system.sim.objects import FAMILIES
from manip_system.sim.scenario import TableSpec
from manip_system.sim.tasks import GRASP_OPENING, SPLITS, TASK_OBJECTS

#: Held-out scene seeds start here (training demonstrations use seeds from 0).
HELDOUT_SEED = 10_000


def _instance(demo: Demo, name: str):
    params = dict(demo.meta["instances"][name])
    family = params.pop("family")
    cls = FAMILIES[family]
    return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()})


def stage_errors(task: str, stage: str, demo: Demo, X_WG: np.ndarray, *,
                 exact_releases: bool = False) -> list[targets.TargetError]:
    """The target error of every candidate ``X_WG [K, 4, 4]`` of one held-out scene; with
    ``exact_releases``, a mug release is judged against the four exact threaded releases alone
    (not slid along the peg or swung about it: :func:`~manip_system.eval.targets.mug_place_error`)."""
    family = targets.EXACT_RELEASES if exact_releases else {}
    truth = demo.meta["truth"]
    obj_name, target_name = TASK_OBJECTS[task]
    obj, target = _instance(demo, obj_name), _instance(demo, target_name)
    X_WO = np.asarray(truth["X_WO_pick"])
    X_GO = np.asarray(truth["X_GO_place"])
    X_WT = np.asarray(truth["X_W_target"])
    out = []
    for X in X_WG:
        if stage == "pick":
            e = (targets.mug_pick_error(obj, X_WO, X) if task == "mug_on_hanger"
                 else targets.bottle_pick_error(obj, X_WO, X))
        else:
            e = (targets.mug_place_error(obj, target, X_WT, X_GO, X, **family) if task == "mug_on_hanger"
                 else targets.bottle_place_error(obj, target, X_WT, X_GO, X))
        out.append(e)
    return out


def moved_scene(demo: Demo, X_NW: np.ndarray) -> Demo:
    """The held-out scene ``demo`` moved rigidly by ``X_NW [4, 4]`` (old world W to new world N).

    The scene clouds, the demonstrated poses and the ground truth (``X_WO_pick``, ``X_W_target``)
    move; grasp clouds and ``X_GO_place`` are in G and do not. A bi-equivariant model's proposals
    for the moved scene should be the moved proposals (checked with :func:`stage_errors`).
    """
    from dataclasses import replace

    X_NW = np.asarray(X_NW, dtype=float)
    if X_NW.shape != (4, 4) or not np.allclose(X_NW[:3, :3] @ X_NW[:3, :3].T, np.eye(3), atol=1e-9):
        raise ValueError("X_NW must be a [4, 4] rigid transform")

    def move(s):  # the moved world keeps the name W
        return replace(s, scene=s.scene.transformed(X_NW, "W"), X_WG=X_NW @ s.X_WG)

    truth = dict(demo.meta["truth"])
    for key in ("X_WO_pick", "X_W_target"):
        truth[key] = (X_NW @ np.asarray(truth[key])).tolist()
    return replace(demo, pick=move(demo.pick), place=move(demo.place), meta={**demo.meta, "truth": truth})


def num_modes(task: str, stage: str) -> int:
    return {("mug_on_hanger", "pick"): 8, ("bottle_on_tray", "pick"): 4,
            ("mug_on_hanger", "place"): 4, ("bottle_on_tray", "place"): 4}[(task, stage)]


def heldout_scenes(task: str, split: str, n: int, cache: Path, *, progress: bool = True) -> list[Demo]:
    """``n`` held-out scenes of ``split`` (collected once with the demonstrator, then cached)."""
    folder = cache / task / split
    have = load_demos(folder) if any(folder.glob("*.npz")) else []
    if len(have) < n:
        from manip_system.demos.demonstrator import collect

        seed = HELDOUT_SEED + 1000 * SPLITS.index(split)
        collect(task, n, folder, seed=seed, split=split, max_attempts=3 * n, progress=progress)
        have = load_demos(folder)
    return have[:n]


def run(
    task: str = "mug_on_hanger",
    scenes: int = 50,
    splits: tuple[str, ...] = SPLITS,
    *,
    stages: tuple[str, ...] = STAGES,
    checkpoints: str | Path | None = None,
    cache: str | Path = REPO_ROOT / "runs" / "heldout",
    num_candidates: int = 10,
    seed: int = 0,
    threads: int | None = None,
    as_stack: bool = False,
    floor: bool = False,
    support: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate the pick and place models of ``task`` on held-out scenes of each split.

    Args:
        task: the task name.
        scenes: held-out scenes per split (collected with the demonstrator on first use, cached).
        splits: the splits to evaluate.
        stages: the stages to evaluate (only their checkpoints are loaded).
        checkpoints: folder holding ``{task}_{stage}.pt`` for those stages (default: the shipped
            ones).
        cache: where held-out scenes are kept.
        num_candidates: candidates per ``propose`` call (top-10 coverage counts among them).
        seed: the first call's sampling seed (scene ``i`` uses ``seed + i``).
        threads: torch threads for proposing (default: torch's own, one per core). Give 1 when
            several benchmarks or episodes share the cores: two processes of two threads each on
            two cores took a median 12.5 s a call against about 1.5 s.
        as_stack: also score each stage's candidates as the full stack would plan them
            (``stack_top1``, ``stack_top10_coverage``, ...; see the module's docstring).
        floor: tell the models the table top's height (``propose(..., floor_z=...)``: candidates
            through the table turned over and ranked last, :mod:`manip_system.core.floor`); False
            (the default): not told. ``report["floor_z"]`` records which.
        support: when not told the floor, let the models find it in the scene cloud (the
            default, as ``propose`` does); False: the models alone, blind to the table.
        progress: show progress bars while scenes are collected.

    Returns:
        ``{"task", "splits": {SPLIT: {"pick": {"top1", "top10_coverage", ...}, "place": {...}}},
        "propose_seconds", ...}``; each stage's ``sampling_rounds_per_scene`` (more than 1 where a
        refined pick fitted badly and was sampled again, :data:`~manip_system.learning.pose_model.RETRY_FIT`)
        and ``propose_seconds_max``, the slowest call.
    """
    if not stages or set(stages) - set(STAGES):
        raise ValueError(f"stages must be a non-empty subset of {STAGES}, got {stages!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:  # the thread count is process-wide: give the caller's back
        return _evaluate(task, scenes, splits, stages, checkpoints, Path(cache), num_candidates, seed, as_stack,
                         TableSpec().top_z if floor else None, support, progress)
    finally:
        torch.set_num_threads(previous)


def _evaluate(
    task: str,
    scenes: int,
    splits: tuple[str, ...],
    stages: tuple[str, ...],
    checkpoints: str | Path | None,
    cache: Path,
    num_candidates: int,
    seed: int,
    as_stack: bool,
    floor_z: float | None,
    support: bool,
    progress: bool,
) -> dict[str, Any]:
    """The body of :func:`run`, its arguments checked."""
    models = {stage: m.with_support(support)
              for stage, m in load_task_models(task, checkpoints, stages=tuple(stages)).items()}
    stack = _StackView(task, num_candidates) if as_stack else None
    floor = "told" if floor_z is not None else "found in the scene cloud" if support else "none"
    report: dict[str, Any] = {"task": task, "scenes_per_split": scenes, "floor": floor, "floor_z": floor_z,
                              "splits": {}}
    if task == "mug_on_hanger" and "place" in stages:
        report["mug_releases"] = {"slide_m": [-targets.MUG_HANG_BACK, targets.MUG_HANG_SLIDE],
                                  "swing_deg": float(np.degrees(targets.MUG_HANG_SWING))}
    times = []
    for split in splits:
        demos = heldout_scenes(task, split, scenes, cache, progress=progress)
        res = {}
        for stage, model in models.items():
            raw, stacked = _Scores(task, stage), _Scores(task, stage)
            rounds, found = [], 0
            for i, demo in enumerate(demos):
                s = demo.stage(stage)
                t0 = time.perf_counter()
                props = model.propose(s.scene, s.grasp, num_candidates, seed + i, floor_z=floor_z)
                times.append(time.perf_counter() - t0)
                rounds.append(int(props.info.get("sampling_rounds", 1)))
                found += props.info.get("floor") == "found"
                raw.add(demo, props.X_WG)
                if stack is not None:  # as the task's full stack proposes by default
                    pool = stack.pool(model, s.scene, s.grasp, seed + i)
                    stacked.add(demo, stack.tried(stage, pool, s.scene.xyz, s.grasp.xyz))
            res[stage] = {**raw.summary(), "scenes": len(demos), "sampling_rounds_per_scene": rounds,
                          "support_found": found / len(demos) if demos else float("nan")}
            if stack is not None:
                res[stage].update({f"stack_{k}": v for k, v in stacked.summary().items()})
        report["splits"][split] = res
    report["propose_seconds"] = float(np.median(times)) if times else float("nan")
    report["propose_seconds_max"] = float(np.max(times)) if times else float("nan")
    report["num_candidates"] = num_candidates
    if stack is not None:
        report["stack"] = {"proposal_pool": stack.pool_size, "floor_z": stack.floor_z, "pick_refinement": stack.pick_refinement,
                           "place_refinement": stack.place_refinement,
                           "config": {k: v for k, v in dataclasses.asdict(stack.config).items()
                                      if k in _STACK_FIELDS}}
    report["checkpoints"] = {s: m.info for s, m in models.items()}
    report["sampler"] = str(next(iter(models.values())).sampler)
    report["machine"] = {"python": platform.python_version(), "cpu": platform.machine(),
                         "torch_threads": torch.get_num_threads()}
    return report


def summary_table(report: dict[str, Any]) -> str:
    """A report of :func:`run` as a Markdown table, one row per split and stage (what
    ``manip-system bench propose`` prints without ``--json``)."""

    def err(r: dict, prefix: str = "") -> str:
        dp, da = r.get(f"{prefix}top1_position_error_median_m"), r.get(f"{prefix}top1_angle_error_median_deg")
        return "-" if dp is None or da is None else f"{100 * dp:.2f} cm, {da:.1f} deg"

    rows = list(report.get("splits", {}).items())
    stack = any("stack_top1" in r for _, stages in rows for r in stages.values())
    exact = any("top1_exact_release" in r for _, stages in rows for r in stages.values())
    head = ["split", "stage", "scenes", "top-1", "top-10 coverage", "median top-1 error"]
    if stack:
        head += ["as the stack tries it: top-1", "top-10 coverage", "median error"]
    if exact:
        head += ["top-1 against the exact releases" + (" (model / stack)" if stack else "")]
    lines = [f"{report.get('task')}: {report.get('scenes_per_split')} held-out scenes a split, "
             f"{report.get('num_candidates')} candidates a call, median propose call "
             f"{report.get('propose_seconds', float('nan')):.2f} s"
             + (f" (slowest {report['propose_seconds_max']:.2f} s)" if "propose_seconds_max" in report else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for split, stages in rows:
        for stage, r in stages.items():
            again = sum(n > 1 for n in r.get("sampling_rounds_per_scene", []))
            cells = [split, stage, str(r.get("scenes", "")) + (f" ({again} sampled again)" if again else ""),
                     f"{r['top1']:.2f}", f"{r['top10_coverage']:.2f}", err(r)]
            if stack:
                cells += [f"{r['stack_top1']:.2f}", f"{r['stack_top10_coverage']:.2f}", err(r, "stack_")] \
                    if "stack_top1" in r else ["-"] * 3
            if exact:
                cells.append("-" if "top1_exact_release" not in r else f"{r['top1_exact_release']:.2f}" + (
                    f" / {r['stack_top1_exact_release']:.2f}" if "stack_top1_exact_release" in r else ""))
            lines.append("| " + " | ".join(cells) + " |")
    if "mug_releases" in report:
        m = report["mug_releases"]
        lines += ["", f"A mug release counts slid {100 * m['slide_m'][0]:+.1f} to {100 * m['slide_m'][1]:+.1f} cm "
                  f"along the peg and swung up to {m['swing_deg']:.0f} deg about it (eval/targets.py)."]
    return "\n".join(lines)


class _Scores:
    """Per-scene errors of one stage's ranked candidates, summed up as the report's entries; for the
    mug's releases also ``top1_exact_release``, the top-1 judged against the four exact threaded
    releases alone (the figure this bench gave before releases slid along the peg counted)."""

    def __init__(self, task: str, stage: str) -> None:
        self.task, self.stage = task, stage
        self.exact = [] if (task, stage) == ("mug_on_hanger", "place") else None
        self.top1, self.cover, self.pos, self.ang = [], [], [], []

    def add(self, demo: Demo, X_WG: np.ndarray) -> None:
        task, stage = self.task, self.stage
        errs = stage_errors(task, stage, demo, X_WG)
        if self.exact is not None:
            self.exact.append(bool(errs) and stage_errors(task, stage, demo, X_WG[:1], exact_releases=True)[0].ok)
        if not errs:  # nothing the stack would try: a miss, with no error to add to the medians
            self.top1.append(False)
            self.cover.append(0.0)
            return
        self.top1.append(errs[0].ok)
        self.pos.append(errs[0].position)
        self.ang.append(np.degrees(errs[0].angle))
        self.cover.append(len({e.mode for e in errs if e.ok}) / num_modes(task, stage))

    def summary(self) -> dict[str, Any]:
        out = {
            "top1": float(np.mean(self.top1)),
            "top10_coverage": float(np.mean(self.cover)),
            "top1_position_error_median_m": float(np.median(self.pos)) if self.pos else None,
            "top1_angle_error_median_deg": float(np.median(self.ang)) if self.ang else None,
            "top1_per_scene": [bool(b) for b in self.top1],
        }
        if self.exact is not None:
            out["top1_exact_release"] = float(np.mean(self.exact))
        return out


#: The supervisor settings :class:`_StackView` uses (recorded in the report).
_STACK_FIELDS = ("num_candidates", "proposal_pool", "floor_margin", "pick_off_center", "place_seat",
                 "place_seated_first", "place_seat_clearance", "place_down_cone_deg", "place_thread_hole",
                 "place_propose_floor")


class _StackView:
    """The candidates the full stack of ``task`` would plan, in the order it tries them, from a
    proposer's pool (:mod:`manip_system.systems.candidate_pool`; the table top is the floor; pick
    centring uses the planner of a station of ``task``, built on first use)."""

    def __init__(self, task: str, num_candidates: int) -> None:
        from manip_system.systems.full_stack import (
            default_supervisor_config,
            pick_refinement,
            place_refinement,
        )

        self.task = task
        self.pick_refinement = pick_refinement(task, None)
        self.place_refinement = place_refinement(task)
        self.config = dataclasses.replace(default_supervisor_config(task), num_candidates=num_candidates)
        self.pool_size = max(num_candidates, self.config.proposal_pool)
        self.floor_z = TableSpec().top_z
        self._planner = None

    def pool(self, model, scene, grasp, seed: int):
        """The pool of candidates the task's full stack asks ``model`` for by default (its
        refinement; the floor where the supervisor passes it, ``place_propose_floor``; not looking
        for the table in the scene cloud, as the stack's proposers do not)."""
        refine = self.pick_refinement if model.stage == "pick" else self.place_refinement
        floor = self.floor_z if model.stage == "place" and self.config.place_propose_floor else None
        return model.with_refinement(refine).with_support(False).propose(scene, grasp, self.pool_size, seed,
                                                                         floor_z=floor)

    def planner(self):
        if self._planner is None:
            from manip_system.sim.station import build_station
            from manip_system.sim.tasks import sample_task_scenario
            from manip_system.systems.full_stack import default_planner_config, station_planner

            station = build_station(sample_task_scenario(self.task, 0, "default"))
            self._planner = station_planner(station, default_planner_config(self.task))
        return self._planner

    def tried(self, stage: str, pool, scene_xyz_W: np.ndarray, grasp_xyz_G: np.ndarray) -> np.ndarray:
        """``[<=K, 4, 4]`` the poses the stack would plan, first tried first."""
        from manip_system.systems import candidate_pool

        if stage == "pick":
            kept, _ = candidate_pool.above_floor(pool, grasp_xyz_G, self.config, self.floor_z)
            if len(kept) == 0:
                return np.zeros((0, 4, 4))
            picks = candidate_pool.pick_candidates(kept, scene_xyz_W, self.planner(), GRASP_OPENING[self.task],
                                                   self.config)
            return picks.in_order()
        kept, _ = candidate_pool.place_candidates(pool, grasp_xyz_G, scene_xyz_W, self.config, self.floor_z)
        if self.config.place_thread_hole:
            kept = candidate_pool.threaded_releases(kept, grasp_xyz_G, scene_xyz_W)
        return np.asarray(kept.X_WG)[candidate_pool.search_order(kept)]
