"""Training checkpoints of a pose model, loadable without executing code.

A checkpoint is one file written by ``torch.save`` holding only plain containers, strings,
numbers and tensors, and read back with ``torch.load(..., weights_only=True)`` (no pickled
classes, no code). Its top-level dict (format ``manip_system.PoseCheckpoint`` version 1) holds:

- ``format``, ``version``;
- ``task``, ``stage`` ("pick" or "place"), ``fingerprint`` (:func:`~manip_system.learning.dataset.
  dataset_fingerprint` of the demonstrations trained on), ``step`` (optimizer steps done);
- ``config_json``: the resolved :class:`~manip_system.learning.train.TrainConfig` as JSON (with the
  nested :class:`~manip_system.learning.score_model.ScoreModelConfig`, diffusion and kernel
  settings and training-time intervals), so the model is rebuilt from the file alone;
- ``model``: the score model's ``state_dict``;
- ``optimizer`` (Adam ``state_dict``), ``rng`` (the training generator's ``ByteTensor`` state),
  ``losses`` (``[step]`` float64 per-step losses) and ``train_state_json`` (moving-average loss,
  accumulated wall time) for resuming; ``optimizer`` and ``rng`` may be absent in a shipped
  (inference-only) checkpoint, see :func:`strip_checkpoint`;
- ``templates`` (optional): the demonstration templates of the final model
  (:meth:`~manip_system.learning.templates.DemoTemplates.state`: ``points``, ``weights``,
  ``descriptors``, ``time``), which the ranking's template-energy bonus uses; a file without them
  loads and ranks without that bonus;
- ``patches`` and ``patches_fingerprint`` (optional): the demonstrations' geometry that proposals
  are refined and ranked on, for a pick model their local scene patches
  (:meth:`~manip_system.learning.refine.DemoPatches.state`: ``points``, ``offsets``, ``config``,
  and the coarse patches' ``coarse_points``, ``coarse_offsets``, ``coarse_config``, absent in older files),
  for a place model their arrangements of held object and fixture
  (:meth:`~manip_system.learning.arrangements.DemoArrangements.state`: ``held``, ``held_offsets``,
  ``fixture``, ``fixture_offsets``, ``config``), and the fingerprint of the demonstrations they
  were cut from (the training ones, or a recollection of them); a file without them proposes
  unrefined.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

FORMAT = "manip_system.PoseCheckpoint"
VERSION = 1


@dataclass
class Checkpoint:
    """The content of a checkpoint file (see the module docstring).

    Attributes:
        task: task name.
        stage: "pick" or "place".
        fingerprint: sha256 of the demonstrations.
        step: optimizer steps done.
        config: resolved TrainConfig as a JSON-ready dict.
        model: score-model state dict.
        optimizer: Adam state dict, or None (inference-only file).
        rng: training generator state, or None.
        losses: ``[step]`` per-step training losses (float64).
        train_state: JSON-ready extras (``ema_loss``, ``wall_s``).
        templates: demonstration templates as plain tensors, or None.
        patches: demonstration scene patches (pick) or arrangements (place) as plain tensors, or None.
        patches_fingerprint: fingerprint of the demonstrations the patches come from, or None.
    """

    task: str
    stage: str
    fingerprint: str
    step: int
    config: dict
    model: dict[str, torch.Tensor]
    optimizer: dict | None = None
    rng: torch.Tensor | None = None
    losses: torch.Tensor = field(default_factory=lambda: torch.zeros(0))
    train_state: dict = field(default_factory=dict)
    templates: dict[str, torch.Tensor] | None = None
    patches: dict[str, torch.Tensor] | None = None
    patches_fingerprint: str | None = None


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` to ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload: dict = {
        "format": FORMAT,
        "version": VERSION,
        "task": ckpt.task,
        "stage": ckpt.stage,
        "fingerprint": ckpt.fingerprint,
        "step": int(ckpt.step),
        "config_json": json.dumps(ckpt.config, sort_keys=True),
        "model": {k: v.detach().cpu().contiguous() for k, v in ckpt.model.items()},
        "losses": ckpt.losses.detach().cpu().to(torch.float64),
        "train_state_json": json.dumps(ckpt.train_state, sort_keys=True),
    }
    if ckpt.optimizer is not None:
        payload["optimizer"] = ckpt.optimizer
    if ckpt.rng is not None:
        payload["rng"] = ckpt.rng.cpu()
    if ckpt.templates is not None:
        payload["templates"] = {k: v.detach().cpu().contiguous() for k, v in ckpt.templates.items()}
    if ckpt.patches is not None:
        payload["patches"] = {k: v.detach().cpu().contiguous() for k, v in ckpt.patches.items()}
        payload["patches_fingerprint"] = str(ckpt.patches_fingerprint)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (tensors on the CPU).

    Raises:
        ValueError: naming the file, for a missing, corrupt or foreign file or another version.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: checkpoint file not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for corrupt or foreign files
        raise ValueError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fmt = data.get("format") if isinstance(data, dict) else None
        raise ValueError(f"{path}: not a manip_system pose checkpoint (format {fmt!r})")
    if data.get("version") != VERSION:
        raise ValueError(
            f"{path}: checkpoint version {data.get('version')!r} is not supported (reads {VERSION})"
        )
    try:
        return Checkpoint(
            task=str(data["task"]),
            stage=str(data["stage"]),
            fingerprint=str(data["fingerprint"]),
            step=int(data["step"]),
            config=json.loads(data["config_json"]),
            model=dict(data["model"]),
            optimizer=data.get("optimizer"),
            rng=data.get("rng"),
            losses=data.get("losses", torch.zeros(0)),
            train_state=json.loads(data.get("train_state_json", "{}")),
            templates=data.get("templates"),
            patches=data.get("patches"),
            patches_fingerprint=data.get("patches_fingerprint"),
        )
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: incomplete checkpoint ({type(e).__name__}: {e})") from e


def strip_checkpoint(src: str | Path, dst: str | Path) -> int:
    """Copy a checkpoint without the optimizer and RNG state (for shipping); returns its bytes.

    The result loads with :meth:`manip_system.learning.pose_model.PoseModel.load` but cannot be
    resumed.
    """
    ckpt = load_checkpoint(src)
    ckpt.optimizer = None
    ckpt.rng = None
    save_checkpoint(dst, ckpt)
    return os.path.getsize(dst)
