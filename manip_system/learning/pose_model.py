"""The pose-proposal model of one task stage: a trained score model plus a sampler and a ranking.

API (fixed, issue 6)::

    model = PoseModel.load("models/checkpoints/mug_on_hanger_pick.pt")
    proposals = model.propose(scene, grasp, num_samples=10, seed=0)   # core PointClouds, metres
    proposals.X_WG      # [10, 4, 4] float64, best first
    proposals.scores    # [10], non-increasing (see manip_system.learning.sampler, "Ranking")

``scene`` is the observed scene cloud O_s in the world frame W, ``grasp`` the grasp cloud O_e in the
gripper frame G (:mod:`manip_system.core.frames`). The sampler is :data:`~manip_system.learning.
sampler.FAST` unless another :class:`~manip_system.learning.sampler.SamplerConfig` is given (for
example :data:`~manip_system.learning.sampler.FULL`). A model whose checkpoint holds the
demonstrations' geometry (pick models their scene patches, :mod:`manip_system.learning.refine`;
place models their arrangements of held object and fixture, :mod:`manip_system.learning.arrangements`)
then refines the sampled candidates on it and ranks them by the fit (``scores`` = minus the fit's
residual). A refined pick model whose best grasp still fits badly samples again from fresh
particles (:data:`RETRY_FIT`, :data:`PICK_RETRIES`). Told nothing of the table, which the scene
cloud is cropped above, a model finds the plane the scene stands on in the scene cloud itself
(:func:`~manip_system.learning.support.support_plane`) and rules out candidates through it, as it
does a table it is told (``propose(..., floor_z=...)``; :mod:`manip_system.core.floor`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from manip_system.core import types as core_types
from manip_system.core.floor import Floor, check_floor, floor_clear
from manip_system.core.paths import SHIPPED_CHECKPOINTS
from manip_system.learning.arrangements import DemoArrangements, refine_releases
from manip_system.learning.checkpoint import load_checkpoint
from manip_system.learning.dataset import STAGES
from manip_system.learning.diffusion import KernelConfig
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.refine import DemoPatches, Refined, refine_poses
from manip_system.learning.sampler import (
    FAST,
    SamplerConfig,
    ScoreFunction,
    encode_clouds,
    sample_poses,
)
from manip_system.learning.support import support_plane
from manip_system.learning.templates import DemoTemplates
from manip_system.learning.train import config_from_dict, load_patches, score_model_from_checkpoint

#: How a model with patches uses them (see :class:`PoseModel`).
REFINE_MODES = ("ranked", "alternate", "off")
#: A refined pick whose best grasp fits its patch worse than this [m²] (the refinement's residual:
#: mean squared distance, each point capped at the fine patches' 1 cm) is sampled again from fresh
#: particles, up to :data:`PICK_RETRIES` more rounds, until one fits (:meth:`PoseModel.propose`).
#: On the 40 all-combined held-out bottle scenes the valid top-1 grasps fitted at 4-12e-6 m² and
#: the missed ones at 26-50e-6: 32 particles had not reached the cap in a large, cluttered scene.
RETRY_FIT = 2.0e-5
#: The most extra sampling rounds of a refined pick (see :data:`RETRY_FIT`).
PICK_RETRIES = 3


def refine_mode(refine: bool | str) -> str:
    """The :data:`REFINE_MODES` entry ``refine`` names (True: ``"ranked"``, False: ``"off"``).

    Raises:
        ValueError: anything else.
    """
    mode = ("ranked" if refine else "off") if isinstance(refine, bool) else refine
    if mode not in REFINE_MODES:
        raise ValueError(f"refine must be True, False or one of {REFINE_MODES}, got {refine!r}")
    return mode


def _check_cloud(cloud: object, name: str, frame: str) -> core_types.PointCloud:
    if not isinstance(cloud, core_types.PointCloud):
        raise ValueError(
            f"{name} must be a manip_system.core.types.PointCloud, got {type(cloud).__name__}"
        )
    if len(cloud) == 0:
        raise ValueError(f"{name} cloud is empty (need at least 1 point)")
    if cloud.frame != frame:
        raise ValueError(f"{name} cloud must be in frame {frame!r}, got {cloud.frame!r}")
    xyz, rgb = np.asarray(cloud.xyz), np.asarray(cloud.rgb)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise ValueError(
            f"{name} must have xyz and rgb of shape [N, 3], got {xyz.shape}, {rgb.shape}"
        )
    if not np.all(np.isfinite(xyz)):
        raise ValueError(f"{name}.xyz contains NaN or infinite coordinates")
    if not np.all(np.isfinite(rgb)) or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(f"{name}.rgb must be finite and in [0, 1]")
    return cloud


class PoseModel:
    """Proposes ranked gripper poses X_WG for one stage of one task.

    Args:
        model: the score model (a :class:`~manip_system.learning.score_model.ScoreModel`, or any
            object with its ``encode_scene``/``encode_grasp``/``score`` methods, ``dtype`` and
            ``device``).
        stage: "pick" or "place".
        task: task name.
        kernel: the diffusion kernel the model was trained with.
        sampler: the sampler settings (default :data:`~manip_system.learning.sampler.FAST`).
        info: JSON-ready facts about the model (checkpoint path, step, fingerprint, ...).
        templates: demonstration templates (:mod:`~manip_system.learning.templates`) for the
            ranking's template-energy bonus, or None (ranking without it).
        patches: the demonstrations' geometry: for a pick model their local scene patches
            (:mod:`~manip_system.learning.refine`), for a place model their arrangements of held
            object and fixture (:mod:`~manip_system.learning.arrangements`): the sampled
            candidates are then refined on them and ranked by how well they fit; None
            (the default), or ``refine=False``: the sampler's candidates and ranking as they are.
        refine: how ``patches`` are used when there are any: ``"ranked"`` (or True, the default)
            the refined candidates ranked by fit; ``"alternate"`` refined ones (by fit) and the
            sampler's own (in its order) alternately, for a planner that needs their spread;
            ``"off"`` (or False) not at all.
        retries: extra sampling rounds, from fresh particles, while the best refined candidate
            fits worse than :data:`RETRY_FIT` (refined models only); None (the default):
            :data:`PICK_RETRIES` for a pick model with patches, 0 for a place model.
        find_support: when a call is not told the floor (``floor_z``), find the plane the scene
            stands on in the scene cloud itself (:func:`~manip_system.learning.support.support_plane`)
            and use it as the floor (the default); False: without a told floor, none.
    """

    def __init__(
        self,
        model: ScoreFunction,
        *,
        stage: str,
        task: str,
        kernel: KernelConfig | None = None,
        sampler: SamplerConfig = FAST,
        info: dict | None = None,
        templates: DemoTemplates | None = None,
        patches: DemoPatches | DemoArrangements | None = None,
        refine: bool | str = True,
        retries: int | None = None,
        find_support: bool = True,
    ) -> None:
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
        if not isinstance(sampler, SamplerConfig):
            raise ValueError(f"sampler must be a SamplerConfig, got {type(sampler).__name__}")
        self.model = model
        self.stage = stage
        self.task = task
        self.kernel = kernel or KernelConfig()
        self.sampler = sampler
        if templates is not None and not isinstance(templates, DemoTemplates):
            raise ValueError(f"templates must be DemoTemplates or None, got {type(templates).__name__}")
        self.templates = templates
        if patches is not None and not isinstance(patches, (DemoPatches, DemoArrangements)):
            raise ValueError(f"patches must be DemoPatches, DemoArrangements or None, got {type(patches).__name__}")
        self.patches = patches
        self.refine = refine_mode(refine)
        if retries is None:
            retries = PICK_RETRIES if isinstance(patches, DemoPatches) else 0
        if isinstance(retries, bool) or not isinstance(retries, (int, np.integer)) or retries < 0:
            raise ValueError(f"retries must be an integer >= 0 or None, got {retries!r}")
        self.retries = int(retries)
        if not isinstance(find_support, bool):
            raise ValueError(f"find_support must be True or False, got {find_support!r}")
        self.find_support = find_support
        self.info = dict(info or {})

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        device: str | torch.device = "cpu",
        sampler: SamplerConfig = FAST,
    ) -> PoseModel:
        """Load a checkpoint written by :func:`manip_system.learning.train.train`.

        Args:
            path: the checkpoint file (read with ``weights_only=True``: no code runs).
            device: "cpu" (default) or "cuda".
            sampler: sampler settings.

        Raises:
            ValueError: naming the file, for a missing, corrupt or incompatible checkpoint.
        """
        ckpt = load_checkpoint(path)
        model, cfg = score_model_from_checkpoint(ckpt, path)
        model.to(device).eval()
        templates = None
        if ckpt.templates is not None:
            try:
                templates = DemoTemplates.from_state(ckpt.templates)
            except ValueError as e:
                raise ValueError(f"{path}: templates do not load: {e}") from e
        patches = load_patches(ckpt, path)
        info = {
            "checkpoint": str(path),
            "step": ckpt.step,
            "fingerprint": ckpt.fingerprint,
            "final_loss": (ckpt.train_state.get("ema_losses") or [None])[-1],
            "templates": len(templates) if templates is not None else 0,
            "patches": len(patches) if patches is not None else 0,
        }
        return cls(
            model,
            stage=ckpt.stage,
            task=ckpt.task,
            kernel=cfg.diffusion.kernel,
            sampler=sampler,
            info=info,
            templates=templates,
            patches=patches,
        )

    @property
    def device(self) -> torch.device:
        return torch.device(self.model.device)

    @property
    def turns_over(self) -> bool:
        """Whether particles through the floor are turned over about their contact while sampled:
        for a place model whose demonstrated objects stand on their fixture
        (:attr:`~manip_system.learning.arrangements.DemoArrangements.stands`, or without
        arrangements), where a release mirrored under the fixture has the gripper through the
        table. Otherwise the floor only judges the candidates (:meth:`propose`). On the 50
        all-combined held-out scenes, with the floor found in the scene cloud, the bottle's releases
        were right first in 0.94 turned over and 0.86 only ranked last while sampled; the mug's (hung
        on a peg) in 0.88 turned, 0.90 ranked last while sampled, 0.92 judged once refined."""
        if self.stage != "place":
            return False
        return not isinstance(self.patches, DemoArrangements) or self.patches.stands

    def with_sampler(self, sampler: SamplerConfig) -> PoseModel:
        """The same model with other sampler settings (e.g. :data:`~manip_system.learning.sampler.FULL`)."""
        return self._replace(sampler=sampler)

    def with_refinement(self, refine: bool | str) -> PoseModel:
        """The same model refining on its patches (True, ``"ranked"`` or ``"alternate"``, see the
        class) or proposing as sampled (False, ``"off"``)."""
        return self._replace(refine=refine)

    def with_retries(self, retries: int) -> PoseModel:
        """The same model with at most ``retries`` extra sampling rounds (see :data:`RETRY_FIT`)."""
        return self._replace(retries=retries)

    def with_support(self, find_support: bool) -> PoseModel:
        """The same model finding the floor in the scene cloud when not told it (True) or not
        (False); see the class."""
        return self._replace(find_support=find_support)

    def _replace(self, **kw) -> PoseModel:
        args = dict(stage=self.stage, task=self.task, kernel=self.kernel, sampler=self.sampler, info=self.info,
                    templates=self.templates, patches=self.patches, refine=self.refine, retries=self.retries,
                    find_support=self.find_support)
        return PoseModel(self.model, **{**args, **kw})

    def propose(
        self,
        scene: core_types.PointCloud,
        grasp: core_types.PointCloud,
        num_samples: int = 10,
        seed: int = 0,
        *,
        floor_z: Floor | float | None = None,
    ) -> core_types.PoseProposals:
        """Sample, rank and return ``num_samples`` candidate poses of G in W, best first.

        Args:
            scene: scene cloud O_s in W (``frame == "W"``), metres, N >= 1.
            grasp: grasp cloud O_e in G (``frame == "G"``), metres, M >= 1.
            num_samples: K, the number of candidates returned (>= 1).
            seed: the same seed gives the same proposals.
            floor_z: the height in W of the table the scene stands on (or any plane, a
                :class:`~manip_system.core.floor.Floor`), if the caller knows it: candidates
                whose grasp cloud goes through it are ranked after all others (the refined ones by
                their fit where every candidate is refined, else the sampled ones too), and the
                particles of a place model whose objects stand on their fixture are turned over
                about their contact while sampled (:attr:`turns_over`: a release mirrored under a
                raised tray's plate stands on it instead; a grasp through the table, or a hanging
                release, has no such mirror). None (the default): the
                plane the scene cloud shows it stands on (:attr:`find_support`), found in the
                cloud alone, so the proposals still move with the scene; where the cloud shows
                none, or with ``find_support`` False, the model alone.

        Returns:
            :class:`~manip_system.core.types.PoseProposals` with ``X_WG [K, 4, 4]`` (float64,
            metres), ``scores [K]`` non-increasing, ``stage`` and ``info`` (sampler, timings,
            number of distinct modes found, ``floor``: ``"told"``, ``"found"`` (with
            ``support_normal`` and ``support_offset``) or ``"none"``; for a refined model also ``sampling_rounds``: 1, or
            more where the best refined candidate fitted worse than :data:`RETRY_FIT` and
            :attr:`retries` allowed more rounds, each sampled from fresh particles and refined;
            the best ``K`` fits of all rounds are returned).

        Raises:
            ValueError: empty clouds, NaN or infinite coordinates, colours outside [0, 1], wrong
                frames, or a bad ``num_samples``/``seed``.
        """
        _check_cloud(scene, "scene", "W")
        _check_cloud(grasp, "grasp", "G")
        floor = check_floor(floor_z)
        if (
            isinstance(num_samples, bool)
            or not isinstance(num_samples, (int, np.integer))
            or num_samples < 1
        ):
            raise ValueError(f"num_samples must be an integer >= 1, got {num_samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        floor_info: dict = {"floor": "told" if floor is not None else "none"}
        if floor is None and self.find_support:
            floor = support_plane(scene.xyz)
            if floor is not None:
                floor_info = {"floor": "found", "support_normal": floor.normal.tolist(),
                              "support_offset": floor.offset}
        dtype, device = self.model.dtype, self.model.device
        scene_t = PointCloud.from_numpy(scene, dtype=dtype, device=device)
        grasp_t = PointCloud.from_numpy(grasp, dtype=dtype, device=device)
        t0 = time.perf_counter()
        encoded = encode_clouds(self.model, scene_t, grasp_t)  # one encoding for every round
        encode_seconds = time.perf_counter() - t0
        # Where every candidate returned is refined and judged by its fit (through the floor: 1 m²
        # worse), the sampler keeps its particles through the floor: the refinement may carry one
        # onto the demonstrated geometry. It is told the floor where it turns them over, or where
        # its own candidates are returned.
        refined_all = self.patches is not None and self.refine == "ranked"
        sampler_floor = floor if self.turns_over or not refined_all else None

        def sampled(round_seed: int) -> core_types.PoseProposals:
            X, scores, info = sample_poses(
                self.model,
                scene_t,
                grasp_t,
                int(num_samples),
                self.sampler,
                self.kernel,
                round_seed,
                templates=self.templates,
                floor_z=sampler_floor,
                turn_over=self.turns_over,
                encoded=encoded,
            )
            info.update(task=self.task, seed=int(seed), sampler_steps=self.sampler.num_evaluations, **floor_info)
            if isinstance(floor, float):
                info["floor_z"] = floor
            return core_types.PoseProposals(X_WG=X, scores=scores, stage=self.stage, info=info)

        out = sampled(int(seed))
        out.info.update(encode_seconds=encode_seconds, seconds=out.info.get("seconds", 0.0) + encode_seconds)
        if self.patches is None or self.refine == "off":
            return out
        rounds = [(out, refine_candidates(out, scene.xyz, self.patches, grasp.xyz, floor))]
        while len(rounds) <= self.retries and min(float(np.min(r.fit)) for _, r in rounds) > RETRY_FIT:
            more = sampled(_round_seed(int(seed), len(rounds)))
            rounds.append((more, refine_candidates(more, scene.xyz, self.patches, grasp.xyz, floor)))
        out, refined = _merged(rounds) if len(rounds) > 1 else rounds[0]
        ranked = ranked_proposals(out, refined, alternate=self.refine == "alternate", num=int(num_samples))
        ranked.info["sampling_rounds"] = len(rounds)
        return ranked


def _round_seed(seed: int, round_index: int) -> int:
    """The sampling seed of extra round ``round_index`` (1, 2, ...) of a call with ``seed``."""
    return (seed + 1) * 1_000_003 + round_index


@dataclass(frozen=True)
class RefinedCandidates:
    """Sampled candidates refined (:func:`refine_candidates`): the refinement, the fit that ranks
    them ``[K]`` (its residual [m²], plus 1 through the floor) and the seconds it took."""

    refined: Refined
    fit: np.ndarray
    seconds: float


def _merged(rounds: list[tuple[core_types.PoseProposals, RefinedCandidates]]
            ) -> tuple[core_types.PoseProposals, RefinedCandidates]:
    """Several sampling rounds' proposals as one list, each round's after the one before (its
    sampler scores lowered by 10 a round, so that they stay sorted), and their refinements alike.
    Per-candidate ``info`` entries are joined the same way (``info["sampling_round"]`` says whose
    each candidate is); the rest are the first round's, its ``seconds`` the rounds' sum."""
    first = rounds[0][0]
    K = len(first)
    info = dict(first.info, seconds=sum(p.info.get("seconds", 0.0) for p, _ in rounds))
    for key, value in first.info.items():
        if isinstance(value, (list, tuple, np.ndarray)) and len(value) == K and all(
                isinstance(p.info.get(key), (list, tuple, np.ndarray)) and len(p.info[key]) == K for p, _ in rounds):
            info[key] = [v for p, _ in rounds for v in list(p.info[key])]
    info["sampling_round"] = [i for i, (p, _) in enumerate(rounds) for _ in range(len(p))]
    out = core_types.PoseProposals(
        X_WG=np.concatenate([p.X_WG for p, _ in rounds]),
        scores=np.concatenate([p.scores - 10.0 * i for i, (p, _) in enumerate(rounds)]),
        stage=first.stage,
        info=info,
    )
    rs = [r.refined for _, r in rounds]
    refined = Refined(**{f.name: np.concatenate([getattr(r, f.name) for r in rs]) for f in fields(Refined)})
    return out, RefinedCandidates(refined, np.concatenate([r.fit for _, r in rounds]), sum(r.seconds for _, r in rounds))


def refine_candidates(proposals: core_types.PoseProposals, scene_xyz_W: np.ndarray,
                      patches: DemoPatches | DemoArrangements, grasp_xyz_G: np.ndarray | None = None,
                      floor_z: Floor | float | None = None) -> RefinedCandidates:
    """``proposals`` refined on the demonstrations' geometry: grasps on ``patches``
    (:func:`~manip_system.learning.refine.refine_poses`), releases on arrangements
    (:func:`~manip_system.learning.arrangements.refine_releases`, which needs the grasp cloud
    ``grasp_xyz_G``). The fit is the residual [m²]; given ``floor_z`` (and ``grasp_xyz_G``), refined
    poses whose grasp cloud goes through the floor (:func:`~manip_system.core.floor.floor_clear`)
    fit 1 m² worse than any other."""
    t0 = time.perf_counter()
    if isinstance(patches, DemoArrangements):
        if grasp_xyz_G is None:
            raise ValueError("refining releases on arrangements needs the grasp cloud (grasp_xyz_G)")
        r = refine_releases(proposals.X_WG, scene_xyz_W, np.asarray(grasp_xyz_G, dtype=np.float64), patches)
    else:
        r = refine_poses(proposals.X_WG, scene_xyz_W, patches)
    fit = np.asarray(r.residual, dtype=np.float64)
    if floor_z is not None and grasp_xyz_G is not None:
        fit = fit + (~floor_clear(r.X_WG, grasp_xyz_G, floor_z)).astype(np.float64)
    return RefinedCandidates(r, fit, time.perf_counter() - t0)


def ranked_proposals(proposals: core_types.PoseProposals, refined: RefinedCandidates, *,
                     alternate: bool = False, num: int | None = None) -> core_types.PoseProposals:
    """The ``num`` (default: all) best of ``proposals`` as ``refined``: by fit, ``scores`` then
    ``-fit``; with ``alternate``, the k-th best fit, then the sampler's k-th, ..., ``scores`` by
    rank. The sampler's scores move to ``info["sampler_scores"]``, the corrections to
    ``info["refine_shift_m"]`` / ``["refine_turn_rad"]`` and the fit to ``info["refine_fit"]``."""
    r, fit = refined.refined, refined.fit
    K = len(proposals)
    num = K if num is None else min(int(num), K)
    info = dict(proposals.info, sampler_scores=proposals.scores.tolist(), refine_shift_m=r.shift.tolist(),
                refine_turn_rad=r.turn.tolist(), refine_patch=r.patch.tolist(), refine_fit=fit.tolist(),
                refine_seconds=refined.seconds)
    order = np.argsort(fit, kind="stable")
    if not alternate:
        out = core_types.PoseProposals(X_WG=r.X_WG, scores=proposals.scores, stage=proposals.stage, info=info)
        return out.take(order[:num], scores=-fit[order[:num]])
    rows = [(True, int(j)) for j in order]
    rows = [row for pair in zip(rows, [(False, i) for i in range(K)]) for row in pair][:num]
    both = core_types.PoseProposals(X_WG=np.concatenate([r.X_WG, proposals.X_WG]),
                                    scores=np.zeros(2 * K), stage=proposals.stage,
                                    info={k: (list(v) + list(v) if isinstance(v, (list, tuple, np.ndarray)) and len(v) == K
                                              else v) for k, v in info.items()})
    both.info["refined"] = [True] * K + [False] * K
    return both.take([j if refined else K + j for refined, j in rows], scores=-np.arange(num, dtype=np.float64))


def refined_proposals(proposals: core_types.PoseProposals, scene_xyz_W: np.ndarray,
                      patches: DemoPatches | DemoArrangements, *, alternate: bool = False,
                      grasp_xyz_G: np.ndarray | None = None, floor_z: Floor | float | None = None) -> core_types.PoseProposals:
    """``proposals`` refined (:func:`refine_candidates`) and ranked by the fit, best first
    (:func:`ranked_proposals`)."""
    return ranked_proposals(proposals, refine_candidates(proposals, scene_xyz_W, patches, grasp_xyz_G, floor_z),
                            alternate=alternate)


def checkpoint_path(task: str, stage: str, checkpoints: str | Path | None = None) -> Path:
    """The checkpoint file of ``task``/``stage``, ``{task}_{stage}.pt`` in the folder
    ``checkpoints`` (default: :data:`SHIPPED_CHECKPOINTS`)."""
    folder = Path(checkpoints) if checkpoints is not None else SHIPPED_CHECKPOINTS
    return folder / f"{task}_{stage}.pt"


def load_task_models(
    task: str, checkpoints: str | Path | None = None, *, stages: tuple[str, ...] = STAGES, **load_kwargs
) -> dict[str, PoseModel]:
    """The models of ``task``, ``{stage: PoseModel}`` (pick and place by default).

    Args:
        task: the task name, e.g. "mug_on_hanger".
        checkpoints: folder holding ``{task}_{stage}.pt`` for each stage (default:
            :data:`SHIPPED_CHECKPOINTS`).
        stages: the stages to load.
        **load_kwargs: passed to :meth:`PoseModel.load` (``device``, ``sampler``).

    Raises:
        FileNotFoundError: a checkpoint is missing (the message names it and how to train it).
    """
    models = {}
    for stage in stages:
        path = checkpoint_path(task, stage, checkpoints)
        if not path.is_file():
            raise FileNotFoundError(
                f"no checkpoint {path}; train one with `manip-system train --task {task} --stage {stage} "
                f"--demos DIR --out {path}` (see README)"
            )
        models[stage] = PoseModel.load(path, **load_kwargs)
    return models


def benchmark(*, train_steps: int = 20, seed: int = 0, threads: int = 1) -> dict:
    """Speed of training and proposing at a realistic size, and fast-vs-full sampler accuracy.

    On synthetic demonstrations (:func:`~manip_system.learning.dataset.synthetic_demo`: a 2000-point
    scene, a 300-point gripper cloud) with the default model: the training speed over
    ``train_steps`` steps, the time of one ``propose`` call for 10 candidates with the fast
    (median of 3) and the full schedule (1 call), and, on an exact stand-in score with two known
    modes (:class:`~manip_system.learning.sampler.AnalyticScore`), how often each sampler's top-1
    and top-10 lie within 1 cm / 5° of a true mode (:func:`~manip_system.learning.sampler.
    compare_samplers`). A JSON-ready dict; a candidate for ``manip-system bench``.
    """
    import os
    import platform
    import statistics
    import tempfile
    import time

    from manip_system.core.config import to_dict
    from manip_system.learning.dataset import synthetic_demo
    from manip_system.learning.sampler import FULL, AnalyticScore, compare_samplers
    from manip_system.learning.train import train

    torch.set_num_threads(threads)
    demos = [synthetic_demo(seed + i) for i in range(2)]
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.pt")
        cfg = config_from_dict({"steps": train_steps, "seed": seed, "threads": threads})
        report = train(demos, "pick", path, cfg, progress=False)
        pm = PoseModel.load(path)
    scene, grasp = demos[0].pick.scene, demos[0].pick.grasp
    times = {}
    for name, sampler, repeats in (("fast", FAST, 3), ("full", FULL, 1)):
        runs = []
        for r in range(repeats):
            t0 = time.perf_counter()
            pm.with_sampler(sampler).propose(scene, grasp, num_samples=10, seed=r)
            runs.append(time.perf_counter() - t0)
        times[name] = statistics.median(runs)
    X0 = torch.as_tensor(demos[0].pick.X_WG)
    yaw = torch.eye(4, dtype=torch.float64)
    yaw[:3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
    shifted = X0.clone()
    shifted[:3, 3] += torch.tensor([0.05, -0.03, 0.0], dtype=torch.float64)
    modes = torch.stack([X0, shifted @ yaw])
    scene_t = PointCloud.from_numpy(scene, dtype=torch.float64)
    grasp_t = PointCloud.from_numpy(grasp, dtype=torch.float64)
    exact = AnalyticScore(scene_t.xyz, modes, kernel=pm.kernel)
    accuracy = compare_samplers(
        exact, scene_t, grasp_t, pm.kernel, k=10, seed=seed, targets=modes.numpy()
    )
    return {
        "benchmark": "learner",
        "seed": seed,
        "sizes": {"scene_points": len(scene), "grasp_points": len(grasp), "candidates": 10},
        "train": {
            "steps": train_steps,
            "steps_per_s": report["steps_per_s"],
            "step_seconds": 1 / report["steps_per_s"],
            "poses_per_step": cfg.times.batch_size,
        },
        "propose_seconds": {"fast": times["fast"], "full": times["full"]},
        "samplers": {"fast": to_dict(FAST), "full": to_dict(FULL)},
        "sampler_accuracy_exact_score": accuracy,
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
        },
    }
