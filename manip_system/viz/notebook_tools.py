"""What the notebooks in ``notebooks/`` call: their settings (full or short mode), observing a task
scene, drawing demonstrations, fields and denoising paths in Meshcat, and running evaluations.

Short mode. With the environment variable ``MANIP_SYSTEM_NOTEBOOK_SHORT=1`` (the tests set it)
:func:`notebook_config` shrinks every notebook's work (one demonstration instead of ten, 20
training steps of a tiny model, one evaluation episode ...) so all four run in a few minutes on
a 2-core CPU. Files the notebooks write go under :func:`work_dir` (``runs/notebooks/`` or
``$MANIP_SYSTEM_NOTEBOOK_DIR``).

>>> notebook_config(short=True).num_demos, notebook_config(short=False).num_demos
(1, 10)
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from manip_system.core.paths import REPO_ROOT
from manip_system.core.types import PointCloud
from manip_system.learning.dataset import Demo
from manip_system.learning.introspect import Denoising, EquivarianceCheck
from manip_system.learning.score_model import ScoreModelConfig
from manip_system.sim.tasks import SPLITS, TASK_OBJECTS, TASKS

#: Environment variable that switches the notebooks to short mode ("1", "true" or "yes").
SHORT_ENV = "MANIP_SYSTEM_NOTEBOOK_SHORT"
#: Environment variable naming the folder the notebooks write into.
DIR_ENV = "MANIP_SYSTEM_NOTEBOOK_DIR"
#: A score model small enough to train 20 steps in seconds (short mode).
TINY_MODEL = ScoreModelConfig(channels=4, descriptor_channels=4, grasp_channels=4, head_channels=4,
                              scale_points=(48, 16, 8), grasp_points=8)


def short_mode() -> bool:
    """True when ``$MANIP_SYSTEM_NOTEBOOK_SHORT`` is set to 1, true or yes."""
    return os.environ.get(SHORT_ENV, "").strip().lower() in ("1", "true", "yes")


@dataclass(frozen=True)
class NotebookConfig:
    """Sizes of the notebooks' work.

    Attributes:
        short: whether this is the short (test) mode.
        task: the task every notebook shows.
        seed: scene seed of the episodes and scenes shown.
        num_demos: demonstrations collected in notebook 2.
        train_steps: training steps in notebook 2.
        model: score-model sizes trained in notebook 2.
        device: "cpu" or "cuda" for training.
        num_candidates: candidates per proposal.
        grid_points: points per side of the score-field grid in notebook 3.
        eval_splits: splits evaluated in notebook 4.
        eval_episodes: episodes per split in notebook 4.
        eval_scripted: evaluate the scripted policy instead of the learned one (short mode: one
            scripted episode is the cheapest real episode).
        eval_workers: parallel evaluation processes.
        eval_seed: first scene seed of the evaluation (demonstrations use seeds from 0).
    """

    short: bool
    task: str = "bottle_on_tray"
    seed: int = 0
    num_demos: int = 10
    train_steps: int = 1200
    model: ScoreModelConfig = field(default_factory=ScoreModelConfig)
    device: str = "cpu"
    num_candidates: int = 10
    grid_points: int = 15
    eval_splits: tuple[str, ...] = SPLITS
    eval_episodes: int = 10
    eval_scripted: bool = False
    eval_workers: int = 2
    eval_seed: int = 500

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"NotebookConfig.task must be one of {TASKS}, got {self.task!r}")
        for name in ("num_demos", "train_steps", "num_candidates", "eval_episodes", "eval_workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"NotebookConfig.{name} must be an integer >= 1, got {v!r}")
        for name in ("seed", "eval_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"NotebookConfig.{name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.grid_points, int) or self.grid_points < 3:
            raise ValueError(f"NotebookConfig.grid_points must be an integer >= 3, got {self.grid_points!r}")
        bad = [s for s in self.eval_splits if s not in SPLITS]
        if not self.eval_splits or bad:
            raise ValueError(f"NotebookConfig.eval_splits must be splits of {SPLITS}, got {self.eval_splits!r}")
        if self.device != "cpu" and not self.device.startswith("cuda"):
            raise ValueError(f"NotebookConfig.device must be 'cpu' or 'cuda[:N]', got {self.device!r}")


def notebook_config(short: bool | None = None, **overrides: Any) -> NotebookConfig:
    """The notebooks' settings: full, or short when ``short`` (default :func:`short_mode`).

    Full mode trains on CUDA when torch sees a GPU. ``overrides`` replace single fields.
    """
    short = short_mode() if short is None else bool(short)
    if short:
        cfg = NotebookConfig(short=True, num_demos=1, train_steps=20, model=TINY_MODEL, grid_points=9,
                             eval_splits=("default",), eval_episodes=1, eval_scripted=True, eval_workers=1)
    else:
        import torch

        cfg = NotebookConfig(short=False, device="cuda" if torch.cuda.is_available() else "cpu")
    return dataclasses.replace(cfg, **overrides)


def set_threads(n: int = 1) -> int:
    """Use ``n`` torch CPU threads (one is fastest on a busy 2-core machine); returns ``n``."""
    import torch

    torch.set_num_threads(int(n))
    return torch.get_num_threads()


def work_dir(name: str, short: bool | None = None) -> Path:
    """A folder for one notebook's files, created if needed: ``ROOT/name``, or ``ROOT/short/name``
    in short mode (so short runs never mix with full ones); ROOT is ``$MANIP_SYSTEM_NOTEBOOK_DIR``
    or ``runs/notebooks``."""
    root = Path(os.environ[DIR_ENV]) if os.environ.get(DIR_ENV) else REPO_ROOT / "runs" / "notebooks"
    short = short_mode() if short is None else short
    path = (root / "short" if short else root) / name
    path.mkdir(parents=True, exist_ok=True)
    return path


def show_diagram(task: str, station_only: bool = False):
    """The rendered system diagram ``diagrams/TASK[.station].svg`` as an IPython SVG object."""
    from IPython.display import SVG

    path = REPO_ROOT / "diagrams" / (f"{task}.station.svg" if station_only else f"{task}.svg")
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; run `manip-system diagram` (needs Graphviz)")
    return SVG(filename=str(path))


@dataclass
class PickScene:
    """A task scene as the robot sees it before the pick, with the truth to judge proposals by.

    Attributes:
        task: task name; seed, split: how the scene was drawn.
        scene: the fused scene cloud O_s (W).
        grasp: the pick-stage grasp cloud O_e: the gripper's own points at the task's opening (G).
        X_WO: ``[4, 4]`` true pose of the object to pick.
        object_model: the procedural object (its parameters define the valid grasps).
        station: the station it was observed in.
    """

    task: str
    seed: int
    split: str
    scene: PointCloud
    grasp: PointCloud
    X_WO: np.ndarray
    object_model: Any
    station: Any

    def valid_grasps(self, n: int = 16) -> np.ndarray:
        """``[2n, 4, 4]`` ground-truth grasps X_WG of the object (mug: rim grasps away from the
        handle; bottle: cap grasps over [0, π) of yaw), each also turned 180° about z_G."""
        from manip_system.demos.scripted import symmetric_flip

        X_OG = (self.object_model.rim_grasp_poses(n) if self.task == "mug_on_hanger"
                else self.object_model.cap_grasp_poses(n))
        X = np.einsum("ij,kjl->kil", self.X_WO, X_OG)
        return np.concatenate([X, np.stack([symmetric_flip(x) for x in X])])

    def nearest_valid_grasp(self, X_WG: np.ndarray, n: int = 16) -> np.ndarray:
        """The grasp of :meth:`valid_grasps` nearest to ``X_WG [4, 4]`` (translation + 0.1 m/rad · angle)."""
        from manip_system.learning.introspect import pose_errors

        V = self.valid_grasps(n)
        dp, da = pose_errors(V, np.repeat(np.asarray(X_WG, dtype=np.float64)[None], len(V), 0))
        return V[int(np.argmin(dp + 0.1 * da))]


def observe_pick_scene(task: str, seed: int = 0, split: str = "default", *, meshcat: Any = None) -> PickScene:
    """Build the task's station, let the objects settle (0.3 s) and observe the scene with the cameras."""
    from manip_system.demos.scripted import observe
    from manip_system.sim.gripper_cloud import gripper_cloud
    from manip_system.sim.runner import StationRunner
    from manip_system.sim.station import build_station
    from manip_system.sim.tasks import GRASP_OPENING, sample_task_scenario

    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    station = build_station(sample_task_scenario(task, seed, split), meshcat=meshcat)
    runner = StationRunner(station)
    runner.advance(0.3)
    scene = observe(station, runner)
    grasp = gripper_cloud(station.plant, station.scene_graph, station.robot.wsg, GRASP_OPENING[task])
    obj = TASK_OBJECTS[task][0]
    return PickScene(task, seed, split, scene, grasp, runner.X_WO(obj), station.object_models[obj], station)


def pick_errors(scene: PickScene, X_WG: np.ndarray, X_delta: np.ndarray | None = None) -> np.ndarray:
    """``[K, 2]`` (position [m], angle [rad]) of grasps ``X_WG [K, 4, 4]`` to the nearest valid grasp
    of the scene's object, the object at ``X_delta · X_WO`` when the scene was moved by ``X_delta``."""
    from manip_system.eval import targets

    X_WO = scene.X_WO if X_delta is None else np.asarray(X_delta) @ scene.X_WO
    err = targets.mug_pick_error if scene.task == "mug_on_hanger" else targets.bottle_pick_error
    out = [err(scene.object_model, X_WO, X) for X in np.asarray(X_WG)]
    return np.array([[e.position, e.angle] for e in out])


def error_rows(position_m: np.ndarray, angle_rad: np.ndarray) -> list[dict]:
    """Pose errors as readable rows ``{"rank", "position_cm", "angle_deg"}`` (best first)."""
    p, a = np.atleast_1d(np.asarray(position_m, float)), np.atleast_1d(np.asarray(angle_rad, float))
    if p.shape != a.shape or p.ndim != 1:
        raise ValueError(f"position_m and angle_rad must be [K] alike, got {p.shape}, {a.shape}")
    return [{"rank": i, "position_cm": round(100 * float(x), 2), "angle_deg": round(float(np.degrees(y)), 2)}
            for i, (x, y) in enumerate(zip(p, a))]


def equivariance_target_errors(scene: PickScene, check: EquivarianceCheck, top: int = 3) -> list[dict]:
    """Errors (cm, degrees) of the ``top`` best proposals of an :class:`~manip_system.learning.
    introspect.EquivarianceCheck` to the nearest valid grasp of their scene (the original scene, or
    the moved one with the object at ``X_delta · X_WO``)."""
    rows = []
    for name, props, D in (("original scene", check.reference, None), ("moved, matched start", check.matched,
                           check.X_delta), ("moved, plain propose", check.plain, check.X_delta)):
        e = pick_errors(scene, props.X_WG[:top], D)
        rows.append({"proposals": name, "position_cm": np.round(100 * e[:, 0], 2).tolist(),
                     "angle_deg": np.round(np.degrees(e[:, 1]), 1).tolist()})
    return rows


def format_outcome(result: dict) -> str:
    """A few lines describing an episode result of ``run_learned_episode`` / ``run_scripted_episode``."""
    lines = [f"{result.get('task')} seed {result.get('seed')} ({result.get('split', 'default')}): "
             f"{'SUCCESS' if result.get('success') else 'FAILURE'}",
             f"  outcome: {result.get('outcome', '-')}; reason: {result.get('reason')}",
             f"  pick {'ok' if result.get('pick_success') else 'failed'}, "
             f"place {'ok' if result.get('place_success') else 'failed'}"]
    timings = result.get("timings", {})
    if timings:
        lines.append("  wall time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    if "sim_seconds" in result:
        lines.append(f"  simulated time: {result['sim_seconds']:.1f} s")
    return "\n".join(lines)


def value_colors(values: np.ndarray, cmap: str = "viridis", vmin: float | None = None,
                 vmax: float | None = None) -> np.ndarray:
    """``[N, 3]`` colours in [0, 1] of scalar ``values [N]`` through a matplotlib colour map."""
    import matplotlib

    v = np.asarray(values, dtype=np.float64)
    lo = float(v.min()) if vmin is None else vmin
    hi = float(v.max()) if vmax is None else vmax
    u = np.clip((v - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return np.asarray(matplotlib.colormaps[cmap](u))[:, :3]


def draw_points(meshcat: Any, path: str, xyz: np.ndarray, rgb: np.ndarray, *, X_WF: np.ndarray | None = None,
                point_size: float = 0.004) -> None:
    """Draw points ``xyz [N, 3]`` of frame F (at ``X_WF``, default W) with colours ``rgb [N, 3]``."""
    from manip_system.viz.meshcat_draw import draw_cloud

    cloud = PointCloud(xyz, rgb, "F")
    if X_WF is not None:
        cloud = cloud.transformed(X_WF, "W")
    draw_cloud(meshcat, path, cloud, point_size)


def draw_demo(meshcat: Any, demo: Demo, path: str = "demo") -> None:
    """Draw one demonstration: per stage the scene cloud, the target pose of G and the grasp cloud
    placed there (orange), under ``path/pick`` and ``path/place``."""
    from manip_system.viz.meshcat_draw import draw_cloud, draw_triad

    meshcat.Delete(path)
    for name in ("pick", "place"):
        s = demo.stage(name)
        draw_cloud(meshcat, f"{path}/{name}/scene", s.scene)
        draw_triad(meshcat, f"{path}/{name}/X_WG", s.X_WG, length=0.08, radius=0.003)
        draw_points(meshcat, f"{path}/{name}/grasp", s.grasp.xyz, np.tile([1.0, 0.5, 0.0], (len(s.grasp), 1)),
                    X_WF=s.X_WG, point_size=0.003)


def describe_demos(demos: list[Demo]) -> list[dict]:
    """One JSON-ready row per demonstration: seed, cloud sizes and target positions [m]."""
    rows = []
    for i, d in enumerate(demos):
        rows.append({
            "demo": i, "task": d.task, "seed": d.meta.get("seed"),
            "pick_scene_points": len(d.pick.scene), "place_grasp_points": len(d.place.grasp),
            "pick_p_WG": np.round(d.pick.X_WG[:3, 3], 3).tolist(),
            "place_p_WG": np.round(d.place.X_WG[:3, 3], 3).tolist(),
        })
    return rows


def draw_denoising(meshcat: Any, path: str, denoising: Denoising, *, every: int = 1, animate: bool = True,
                   frames_per_second: float = 10.0) -> None:
    """Draw the sampler's paths: the positions of G of every particle as a polyline (returned ones
    coloured by rank, red = best, the rest grey), their start points, and the returned poses as
    ranked triads. ``every`` thins the steps drawn. With ``animate``, a small triad per particle
    (``path/particles/NNN``) moves along its path in a Meshcat animation (one frame per step drawn;
    play it with Meshcat's animation controls); it replaces any animation already set."""
    from pydrake.geometry import MeshcatAnimation, Rgba, Sphere
    from pydrake.math import RigidTransform

    from manip_system.sim.conversions import to_rigid_transform
    from manip_system.viz.meshcat_draw import draw_ranked_poses, draw_triad

    meshcat.Delete(path)
    P = denoising.path.shape[1]
    rank = {int(p): r for r, p in enumerate(denoising.index)}
    steps = list(range(0, denoising.path.shape[0], max(1, every)))
    if steps[-1] != denoising.path.shape[0] - 1:
        steps.append(denoising.path.shape[0] - 1)
    colors = value_colors(np.arange(len(rank)), "autumn") if rank else np.zeros((0, 3))
    for p in range(P):
        xyz = denoising.path[steps, p, :3, 3].T
        r = rank.get(p)
        c = Rgba(*colors[r], 1.0) if r is not None else Rgba(0.6, 0.6, 0.6, 0.5)
        meshcat.SetLine(f"{path}/paths/{p:03d}", xyz, 2.0 if r is not None else 1.0, c)
        meshcat.SetObject(f"{path}/start/{p:03d}", Sphere(0.003), c)
        meshcat.SetTransform(f"{path}/start/{p:03d}", RigidTransform(denoising.path[0, p, :3, 3]))
    draw_ranked_poses(meshcat, f"{path}/proposals", denoising.proposals.X_WG)
    if animate:
        anim = MeshcatAnimation(frames_per_second)
        for p in range(P):
            draw_triad(meshcat, f"{path}/particles/{p:03d}", denoising.path[0, p], length=0.02, radius=0.001)
            for frame, s in enumerate(steps):
                anim.SetTransform(frame, f"{path}/particles/{p:03d}", to_rigid_transform(denoising.path[s, p]))
        meshcat.SetAnimation(anim)


def evaluate_splits(task: str, splits: tuple[str, ...], episodes: int, out_dir: str | Path, *,
                    scripted: bool = False, seed: int = 0, workers: int = 1, progress: bool = True) -> list[dict]:
    """Run :func:`manip_system.eval.runner.evaluate` on each split into ``out_dir/SPLIT``
    (resumable); returns the ``results.json`` contents in split order."""
    from manip_system.eval.runner import evaluate

    return [evaluate(task, s, episodes, Path(out_dir) / s, workers=workers, seed=seed, scripted=scripted,
                     progress=progress) for s in splits]


def load_results(out_dir: str | Path) -> list[dict]:
    """Every ``out_dir/*/results.json``, in :data:`~manip_system.sim.tasks.SPLITS` order."""
    reports = [json.loads(p.read_text()) for p in sorted(Path(out_dir).glob("*/results.json"))]
    if not reports:
        raise FileNotFoundError(f"no */results.json under {out_dir}; run the evaluation first")
    return sorted(reports, key=lambda r: SPLITS.index(r["split"]) if r["split"] in SPLITS else len(SPLITS))
