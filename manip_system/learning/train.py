"""Denoising score matching on demonstrations (DESIGN.md §3): one demo per step, many noisy poses.

Every optimizer step takes one demonstration (a fresh permutation of the demos per epoch), draws
:attr:`TrainConfig.times` diffusion times (about 20, over the configured intervals), corrupts the
demonstrated X_WG with :func:`manip_system.learning.diffusion.corrupt` (contact-based reference
points, contact counts cached per demo), encodes the augmented scene once (the encoder trains: the
encoding is differentiable) and regresses the network's body-frame score on the analytic targets
with the variance-weighted loss of :class:`~manip_system.learning.diffusion.NoisyBatch`.

Augmentation is limited to colour jitter (per-cloud, per-channel gain and offset) and a small
Gaussian noise on the point positions, applied to both clouds, and resampling of the scene: the
targets come from the clean demonstration. No SE(3) augmentation: the model is bi-equivariant by
construction. The scene's sampling and radius graphs are built once per demo in
:attr:`TrainConfig.scene_variants` versions (the deterministic one inference builds, and others
from a random subset of the points with farthest-point sampling started at a random point), and
each step uses one at random: with a single graph per demo the model learns the node layout of 10
scenes, which a new scene does not share. Position noise moves the graph's points but keeps its
edges (a 1 mm jitter changes them negligibly).

Checkpoints (:mod:`manip_system.learning.checkpoint`) are written every
:attr:`TrainConfig.checkpoint_every` steps and at the end, with model, optimizer, step, generator
state, per-step losses, the resolved config, the dataset fingerprint, task and stage; with
``resume=True`` training continues from the checkpoint at ``out_path`` and gives the same result as
an uninterrupted run. The last checkpoint also holds the demonstration templates of the final model
(:func:`attach_templates`, :mod:`manip_system.learning.templates`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from manip_system.core.config import load_dataclass, require_positive, to_dict
from manip_system.learning import diffusion
from manip_system.learning.arrangements import (
    ArrangementConfig,
    DemoArrangements,
    build_arrangements,
    is_arrangements_state,
)
from manip_system.learning.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from manip_system.learning.dataset import STAGES, Demo, dataset_fingerprint
from manip_system.learning.encoder import SceneGraph
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.refine import DemoPatches, PatchConfig, build_patches
from manip_system.learning.schedules import TrainTimeConfig, sample_train_times
from manip_system.learning.score_model import ScoreModel, ScoreModelConfig
from manip_system.learning.templates import build_templates

#: Fields that may differ between a checkpoint and the config that resumes it.
RESUMABLE_CHANGES = ("steps", "checkpoint_every", "device", "threads")


def _default_times() -> TrainTimeConfig:
    return TrainTimeConfig(
        intervals=((0.2, 1.0), (0.04, 0.2), (0.008, 0.04), (0.0005, 0.008)),
        samples_per_interval=24,
    )


#: Length unit of the translational loss term in training. The rotational score is of order
#: 1/(rotation_scale·√t) and the translational one of order 1/(translation_scale·√t) [1/m], so a
#: unit near translation_scale/rotation_scale (0.06 m) weighs them alike. With 0.01 m the
#: translation carried ~1/36 of the loss and was not learned on the real demonstrations (its
#: denoising loss stayed above that of a zero prediction at t <= 0.03); 0.1 m learns it.
TRAIN_LOSS_LENGTH_UNIT = 0.1


def _default_diffusion() -> diffusion.DiffusionConfig:
    return diffusion.DiffusionConfig(loss_length_unit=TRAIN_LOSS_LENGTH_UNIT)


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`train` (saved, resolved, in every checkpoint).

    Attributes:
        steps: total optimizer steps (one demonstration each).
        lr: Adam learning rate at the start.
        lr_final: learning rate at the last step; the rate follows a cosine from ``lr`` down to
            it (``lr_final == lr`` keeps it constant). Default ``lr / 20``.
        times: diffusion times drawn per step; default 24 in each of [0.2, 1], [0.04, 0.2],
            [0.008, 0.04] and [0.0005, 0.008] (96 noisy poses, below the sampler's last time
            0.001, where the kernel spread is ~5 mm / ~4.5 degrees). The scene encoding, which
            costs most of a step, is shared by all of them: 96 poses measured 0.59 s a step
            against 0.51 s for 28 (bottle pick, 1 thread).
        diffusion: kernel scales, contact radius, loss length unit (default
            :data:`TRAIN_LOSS_LENGTH_UNIT`).
        model: score-model sizes.
        color_jitter: std of the per-cloud, per-channel colour gain and offset (0 disables).
        position_noise: std of the per-point position noise [m] (0 disables).
        scene_variants: sampling graphs built per demonstration (1 = only the deterministic one).
        scene_keep: fraction of the scene points each extra variant keeps (drawn at random).
        grad_clip: largest gradient norm (0 disables clipping).
        ema_decay: decay of the reported moving-average loss.
        checkpoint_every: steps between checkpoints (a last one is written at the end).
        seed: seeds the model initialisation, the demo order and every draw.
        device: "cpu" or "cuda" (or "cuda:N").
        threads: torch CPU threads (1 by default: on a 2-core machine shared with other jobs, 2
            threads measured 10x slower per step than 1).
    """

    steps: int = 1500
    lr: float = 1e-3
    lr_final: float = 5e-5
    times: TrainTimeConfig = field(default_factory=_default_times)
    diffusion: diffusion.DiffusionConfig = field(default_factory=_default_diffusion)
    model: ScoreModelConfig = field(default_factory=ScoreModelConfig)
    color_jitter: float = 0.03
    position_noise: float = 0.001
    scene_variants: int = 8
    scene_keep: float = 0.8
    grad_clip: float = 10.0
    ema_decay: float = 0.98
    checkpoint_every: int = 250
    seed: int = 0
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.scene_keep, (int, float)) and 0 < self.scene_keep <= 1):
            raise ValueError(f"TrainConfig.scene_keep must be in (0, 1], got {self.scene_keep!r}")
        for name in ("steps", "checkpoint_every", "threads", "scene_variants"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"TrainConfig.seed must be an integer >= 0, got {self.seed!r}")
        require_positive(self, "lr", "lr_final")
        if self.lr_final > self.lr:
            raise ValueError(
                f"TrainConfig.lr_final ({self.lr_final}) must not exceed TrainConfig.lr ({self.lr})"
            )
        for name in ("color_jitter", "position_noise", "grad_clip"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
            ):
                raise ValueError(f"TrainConfig.{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.ema_decay, (int, float)) and 0 <= self.ema_decay < 1):
            raise ValueError(f"TrainConfig.ema_decay must be in [0, 1), got {self.ema_decay!r}")
        for name, cls in (
            ("times", TrainTimeConfig),
            ("diffusion", diffusion.DiffusionConfig),
            ("model", ScoreModelConfig),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"TrainConfig.{name} must be a {cls.__name__}")
        if not isinstance(self.device, str) or not (
            self.device == "cpu" or self.device.startswith("cuda")
        ):
            raise ValueError(f"TrainConfig.device must be 'cpu' or 'cuda[:N]', got {self.device!r}")


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of (0-based) ``step``: a cosine from ``cfg.lr`` to ``cfg.lr_final``."""
    frac = step / max(1, cfg.steps - 1)
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * frac))


def config_from_dict(data: dict) -> TrainConfig:
    """Rebuild a :class:`TrainConfig` from its :func:`~manip_system.core.config.to_dict` form."""
    return load_dataclass(TrainConfig, data)


@dataclass
class _DemoData:
    """One demonstration's stage prepared for training (tensors, cached graph and counts)."""

    X_WG: torch.Tensor  # [4, 4] float64
    scene_xyz: torch.Tensor  # [N, 3] float64 (for corruption)
    graphs: list[SceneGraph]  # [0] deterministic, as at inference; the rest resampled
    grasp: PointCloud
    counts: torch.Tensor  # [M] int64


def scene_graph_variants(
    model: ScoreModel, scene: PointCloud, n: int, keep: float, gen: torch.Generator
) -> list[SceneGraph]:
    """``n`` sampling graphs of one scene for training, on the model's device and dtype.

    The first is :meth:`ScoreModel.prepare_scene` of the whole cloud, exactly what inference
    builds; each other keeps a random ``keep`` fraction of the points (order preserved) and starts
    every farthest-point sampling at a random point, so the nodes fall elsewhere on the surfaces.
    """
    graphs = [model.prepare_scene(scene)]
    N = scene.xyz.shape[0]
    n_keep = max(1, round(keep * N))
    for _ in range(n - 1):
        idx = torch.randperm(N, generator=gen)[:n_keep].sort().values
        sub = PointCloud(scene.xyz[idx], scene.rgb[idx])
        graphs.append(model.prepare_scene(sub, generator=gen))
    return [g.to(model.device, model.dtype) for g in graphs]


def _prepare(
    demo: Demo, stage: str, model: ScoreModel, cfg: TrainConfig, gen: torch.Generator
) -> _DemoData:
    s = demo.stage(stage)
    scene = PointCloud.from_numpy(s.scene, dtype=model.dtype)
    grasp = PointCloud.from_numpy(s.grasp, dtype=model.dtype, device=model.device)
    X = torch.as_tensor(s.X_WG, dtype=torch.float64)
    scene64 = torch.as_tensor(s.scene.xyz, dtype=torch.float64)
    grasp64 = torch.as_tensor(s.grasp.xyz, dtype=torch.float64)
    counts = diffusion.contact_counts(X, scene64, grasp64, cfg.diffusion.contact_radius)
    graphs = scene_graph_variants(model, scene, cfg.scene_variants, cfg.scene_keep, gen)
    return _DemoData(X, scene64, graphs, grasp, counts)


def _jitter_rgb(rgb: torch.Tensor, std: float, gen: torch.Generator) -> torch.Tensor:
    if std == 0:
        return rgb
    ab = torch.randn(2, 3, generator=gen, dtype=torch.float64).to(rgb)
    return (rgb * (1 + std * ab[0]) + std * ab[1]).clamp(0, 1)


def _noise(x: torch.Tensor, std: float, gen: torch.Generator) -> torch.Tensor:
    if std == 0:
        return x
    return x + std * torch.randn(x.shape, generator=gen, dtype=torch.float64).to(x)


def _augment(d: _DemoData, cfg: TrainConfig, gen: torch.Generator) -> tuple[SceneGraph, PointCloud]:
    # no draw with a single variant, so older single-graph runs replay exactly
    g = d.graphs[0]
    if len(d.graphs) > 1:
        g = d.graphs[int(torch.randint(len(d.graphs), (1,), generator=gen))]
    raw = _noise(g.positions[0], cfg.position_noise, gen)
    positions = [raw]
    for idx in g.fps:  # nested levels are subsets of the level below
        positions.append(positions[-1][idx])
    graph = dataclasses.replace(
        g, positions=positions, rgb=_jitter_rgb(g.rgb, cfg.color_jitter, gen)
    )
    grasp = PointCloud(
        _noise(d.grasp.xyz, cfg.position_noise, gen),
        _jitter_rgb(d.grasp.rgb, cfg.color_jitter, gen),
    )
    return graph, grasp


def _check_resume(
    ckpt: Checkpoint, cfg: TrainConfig, task: str, stage: str, fp: str, path: Path
) -> None:
    if ckpt.task != task or ckpt.stage != stage:
        raise ValueError(
            f"{path}: checkpoint is for {ckpt.task}/{ckpt.stage}, cannot resume {task}/{stage}"
        )
    if ckpt.fingerprint != fp:
        raise ValueError(
            f"{path}: checkpoint was trained on other demonstrations (fingerprint differs)"
        )
    saved, now = dict(ckpt.config), to_dict(cfg)
    for key in sorted(set(saved) | set(now)):
        if key not in RESUMABLE_CHANGES and saved.get(key) != now.get(key):
            raise ValueError(f"{path}: cannot resume with a different TrainConfig.{key}")
    if ckpt.optimizer is None or ckpt.rng is None:
        raise ValueError(
            f"{path}: checkpoint holds no optimizer/RNG state (stripped); cannot resume"
        )
    if ckpt.step > cfg.steps:
        raise ValueError(
            f"{path}: checkpoint is at step {ckpt.step} > TrainConfig.steps={cfg.steps}"
        )


def _subsample(losses: list[float], emas: list[float], n: int = 200) -> list[list[float]]:
    if not losses:
        return []
    m = min(n, len(losses))
    idx = sorted({round(i * (len(losses) - 1) / max(1, m - 1)) for i in range(m)})
    return [[i + 1, losses[i], emas[i]] for i in idx]


def train(
    demos: list[Demo],
    stage: str,
    out_path: str | Path,
    config: TrainConfig | None = None,
    *,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train a score model for one stage of one task and write its checkpoint.

    Args:
        demos: the demonstrations (all of one task), e.g. from
            :func:`~manip_system.learning.dataset.load_demos`.
        stage: "pick" or "place".
        out_path: checkpoint file, rewritten every ``checkpoint_every`` steps and at the end.
        config: settings (default :class:`TrainConfig`).
        resume: continue from the checkpoint at ``out_path`` if it exists (same demos, task, stage
            and config up to :data:`RESUMABLE_CHANGES`); otherwise start afresh. An interrupted
            run resumed with the same ``steps`` ends as if uninterrupted; a larger ``steps``
            stretches the rest of the learning-rate cosine over the new total.
        progress: show a tqdm bar with the moving-average loss and the speed.

    Returns:
        JSON-ready report: ``task``, ``stage``, ``steps``, ``start_step``, ``final_loss`` (moving
        average), ``wall_s`` and ``steps_per_s`` (of this call), ``loss_curve``
        (``[step, loss, moving average]``, at most 200 rows), ``fingerprint``, ``num_demos``,
        ``checkpoint``, ``config``, ``machine``.
    """
    cfg = config if config is not None else TrainConfig()
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"config must be a TrainConfig, got {type(cfg).__name__}")
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    if not demos:
        raise ValueError("train needs at least one demonstration")
    tasks = sorted({d.task for d in demos})
    if len(tasks) != 1:
        raise ValueError(f"demonstrations mix tasks {tasks}; train one task at a time")
    task, out_path = tasks[0], Path(out_path)
    torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    fp = dataset_fingerprint(demos)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = ScoreModel(cfg.model)
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    losses: list[float] = []
    emas: list[float] = []
    start, prior_wall = 0, 0.0
    if resume and out_path.is_file():
        ckpt = load_checkpoint(out_path)
        _check_resume(ckpt, cfg, task, stage, fp, out_path)
        model.load_state_dict(ckpt.model)
        opt.load_state_dict(ckpt.optimizer)
        gen.set_state(ckpt.rng)
        start = ckpt.step
        losses = [float(x) for x in ckpt.losses.tolist()]
        emas = list(ckpt.train_state.get("ema_losses", []))
        prior_wall = float(ckpt.train_state.get("wall_s", 0.0))
    prep_gen = torch.Generator().manual_seed(cfg.seed + 1)  # independent of resume
    data = [_prepare(d, stage, model, cfg, prep_gen) for d in demos]
    n = len(data)
    t0 = time.perf_counter()

    def write(step: int) -> None:
        save_checkpoint(
            out_path,
            Checkpoint(
                task=task,
                stage=stage,
                fingerprint=fp,
                step=step,
                config=to_dict(cfg),
                model=model.state_dict(),
                optimizer=opt.state_dict(),
                rng=gen.get_state(),
                losses=torch.tensor(losses, dtype=torch.float64),
                train_state={
                    "ema_losses": emas,
                    "wall_s": prior_wall + time.perf_counter() - t0,
                },
            ),
        )

    from tqdm import tqdm

    bar = tqdm(
        total=cfg.steps,
        initial=start,
        disable=not progress,
        desc=f"train {task}/{stage}",
        unit="step",
    )
    model.train()
    for step in range(start, cfg.steps):
        for group in opt.param_groups:
            group["lr"] = learning_rate(cfg, step)
        epoch, pos = divmod(step, n)
        order = torch.randperm(
            n, generator=torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch)
        )
        d = data[int(order[pos])]
        t = sample_train_times(cfg.times, gen, dtype=torch.float64)
        batch = diffusion.corrupt(
            d.X_WG, d.scene_xyz, d.grasp.xyz, t, cfg.diffusion, gen, counts=d.counts
        )
        graph, grasp = _augment(d, cfg, gen)
        enc = model.encode_scene(graph)
        s_omega, s_v = model.score(
            batch.X.to(device, model.dtype), batch.t.to(device, model.dtype), enc, grasp
        )
        loss = batch.loss(s_omega.double().cpu(), s_v.double().cpu())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"training loss became {value} at step {step + 1}")
        losses.append(value)
        emas.append(value if not emas else cfg.ema_decay * emas[-1] + (1 - cfg.ema_decay) * value)
        bar.update(1)
        if (step + 1) % 5 == 0 or step + 1 == cfg.steps:
            bar.set_postfix(loss=f"{emas[-1]:.4f}")
        if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
            write(step + 1)
    bar.close()
    write(cfg.steps)
    num_templates = attach_templates(out_path, demos)
    num_patches = 0
    try:
        num_patches = attach_patches(out_path, demos)
    except ValueError as e:  # demonstrations too sparse around their poses: propose unrefined
        warnings.warn(f"{out_path}: no refinement geometry stored ({e})", stacklevel=2)
    wall = time.perf_counter() - t0
    done = cfg.steps - start
    return {
        "task": task,
        "stage": stage,
        "steps": cfg.steps,
        "start_step": start,
        "final_loss": emas[-1] if emas else None,
        "wall_s": wall,
        "total_wall_s": prior_wall + wall,
        "steps_per_s": done / wall if wall > 0 else None,
        "loss_curve": _subsample(losses, emas),
        "fingerprint": fp,
        "num_demos": n,
        "checkpoint": str(out_path),
        "templates": num_templates,
        "patches": num_patches,
        "config": to_dict(cfg),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "device": str(device),
        },
    }


def score_model_from_checkpoint(ckpt: Checkpoint, path: str | Path) -> tuple[ScoreModel, TrainConfig]:
    """The score model (in the saved dtype, on the CPU) and the resolved config of ``ckpt``, read
    from ``path``; a ValueError names the file when the config or the weights do not load."""
    try:
        cfg = config_from_dict(ckpt.config)
    except ValueError as e:
        raise ValueError(f"{path}: checkpoint config does not load: {e}") from e
    dtype = next(iter(ckpt.model.values())).dtype if ckpt.model else torch.float32
    with torch.random.fork_rng(devices=[]):  # the initial weights are overwritten anyway
        model = ScoreModel(cfg.model, dtype=dtype)
    try:
        model.load_state_dict(ckpt.model)
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not fit the saved model config: {e}") from e
    return model, cfg


def attach_templates(path: str | Path, demos: Sequence[Demo]) -> int:
    """Compute the demonstration templates of the model in checkpoint ``path`` from the ``demos``
    it was trained on and store them in the file (:mod:`~manip_system.learning.templates`).

    :func:`train` ends with this; it also brings a checkpoint written without templates up to
    date. Returns the number of templates.

    Raises:
        ValueError: the demonstrations are not the ones the checkpoint was trained on.
    """
    ckpt = load_checkpoint(path)
    fp = dataset_fingerprint(list(demos))
    if fp != ckpt.fingerprint:
        raise ValueError(
            f"{path}: these demonstrations (fingerprint {fp[:12]}) are not the ones the model was "
            f"trained on ({ckpt.fingerprint[:12]})"
        )
    model, _ = score_model_from_checkpoint(ckpt, path)
    templates = build_templates(model.eval(), list(demos), ckpt.stage)
    ckpt.templates = templates.state()
    save_checkpoint(path, ckpt)
    return len(templates)


def attach_patches(path: str | Path, demos: Sequence[Demo], *, other_demos: bool = False,
                   config: PatchConfig | ArrangementConfig | None = None) -> int:
    """Cut the demonstrations' geometry that proposals are refined on and store it, with the
    demonstrations' fingerprint, in the checkpoint ``path``: for a pick model the local scene
    patches (:mod:`~manip_system.learning.refine`), for a place model the arrangements of held
    object and fixture (:mod:`~manip_system.learning.arrangements`).

    :func:`train` ends with this. The geometry is the demonstrations' own, not learned, so with
    ``other_demos`` it may come from other demonstrations of the task than the ones trained on (a
    recollection with the same command, say); their fingerprint is recorded. Returns the number of
    demonstrations stored.

    Raises:
        ValueError: demonstrations of another task, or (without ``other_demos``) not the ones the
            model was trained on, or a ``config`` of the other stage's kind.
    """
    ckpt = load_checkpoint(path)
    demos = list(demos)
    tasks = sorted({d.task for d in demos})
    if tasks != [ckpt.task]:
        raise ValueError(f"{path}: a {ckpt.task} model; these demonstrations are of {', '.join(tasks) or 'nothing'}")
    fp = dataset_fingerprint(demos)
    if fp != ckpt.fingerprint and not other_demos:
        raise ValueError(
            f"{path}: these demonstrations (fingerprint {fp[:12]}) are not the ones the model was "
            f"trained on ({ckpt.fingerprint[:12]}); other_demos=True (CLI: --other-demos) allows them"
        )
    kind = PatchConfig if ckpt.stage == "pick" else ArrangementConfig
    if config is not None and not isinstance(config, kind):
        raise ValueError(f"{path}: a {ckpt.stage} model takes {kind.__name__}, got {type(config).__name__}")
    geometry = build_patches(demos, "pick", config) if ckpt.stage == "pick" else build_arrangements(demos, config)
    ckpt.patches, ckpt.patches_fingerprint = geometry.state(), fp
    save_checkpoint(path, ckpt)
    return len(geometry)


def load_patches(ckpt: Checkpoint, path: str | Path) -> DemoPatches | DemoArrangements | None:
    """The refinement geometry stored in ``ckpt`` (read from ``path``): a pick model's patches, a
    place model's arrangements, or None; a ValueError names the file."""
    if ckpt.patches is None:
        return None
    try:
        if is_arrangements_state(ckpt.patches):
            return DemoArrangements.from_state(ckpt.patches)
        return DemoPatches.from_state(ckpt.patches)
    except ValueError as e:
        raise ValueError(f"{path}: patches do not load: {e}") from e
