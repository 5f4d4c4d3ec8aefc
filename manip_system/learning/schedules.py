"""Diffusion-time schedules: training-time draws over intervals, and the sampler's decreasing times.

Training (as in the reference's low-resolution configs): for every demonstration, draw
``samples_per_interval`` times in each interval, e.g. 10 in [0.15, 1] and 10 in [0.05, 0.15].
Sampling: annealed Langevin from coarse (t ≈ 1) to fine (t ≈ 0.01), possibly in stages (a
low-resolution model, then a high-resolution one), each a strictly decreasing sequence of times.

>>> import torch
>>> cfg = TrainTimeConfig(intervals=((0.5, 1.0),), samples_per_interval=3)
>>> t = sample_train_times(cfg, torch.Generator().manual_seed(0))
>>> t.shape, bool(((t >= 0.5) & (t <= 1.0)).all())
(torch.Size([3]), True)
>>> sampler_times(SamplerStage(t_start=1.0, t_end=0.01, n_steps=3)).tolist()
[1.0, 0.1, 0.01]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch

Tensor = torch.Tensor


def _positive(v: object, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{where} must be a finite number > 0, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class TrainTimeConfig:
    """How training draws diffusion times for one demonstration.

    Attributes:
        intervals: ``(t_min, t_max)`` pairs with ``0 < t_min < t_max``; one group of draws each.
            Default ((0.15, 1.0), (0.05, 0.15)), the reference's low-resolution model
            (its high-resolution model uses ((0.03, 0.1), (0.003, 0.03))).
        samples_per_interval: draws per interval (the reference uses 10).
        distribution: "uniform" in t, or "log_uniform" (uniform in log t).
    """

    intervals: tuple[tuple[float, float], ...] = ((0.15, 1.0), (0.05, 0.15))
    samples_per_interval: int = 10
    distribution: Literal["uniform", "log_uniform"] = "uniform"

    def __post_init__(self) -> None:
        if len(self.intervals) == 0:
            raise ValueError("TrainTimeConfig.intervals must hold at least one (t_min, t_max) pair")
        for i, iv in enumerate(self.intervals):
            if len(iv) != 2:
                raise ValueError(
                    f"TrainTimeConfig.intervals[{i}] must be a (t_min, t_max) pair, got {iv!r}"
                )
            lo = _positive(iv[0], f"TrainTimeConfig.intervals[{i}][0]")
            hi = _positive(iv[1], f"TrainTimeConfig.intervals[{i}][1]")
            if not lo < hi:
                raise ValueError(f"TrainTimeConfig.intervals[{i}] needs t_min < t_max, got {iv!r}")
        n = self.samples_per_interval
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(
                f"TrainTimeConfig.samples_per_interval must be an integer >= 1, got {n!r}"
            )
        if self.distribution not in ("uniform", "log_uniform"):
            raise ValueError(
                f"TrainTimeConfig.distribution must be 'uniform' or 'log_uniform', got {self.distribution!r}"
            )

    @property
    def batch_size(self) -> int:
        """Number of times per demonstration."""
        return len(self.intervals) * self.samples_per_interval


def sample_train_times(
    config: TrainTimeConfig | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Draw the training times of one demonstration.

    Args:
        config: intervals and counts (default :class:`TrainTimeConfig`).
        generator: torch.Generator (same seed, same times).
        dtype: output dtype.
        device: output device (default: the generator's, else CPU).

    Returns:
        [len(intervals) · samples_per_interval] times, grouped by interval in config order.
    """
    cfg = config or TrainTimeConfig()
    gen_device = generator.device if generator is not None else torch.device("cpu")
    out_device = torch.device(device) if device is not None else gen_device
    lo = torch.tensor([iv[0] for iv in cfg.intervals], dtype=torch.float64)
    hi = torch.tensor([iv[1] for iv in cfg.intervals], dtype=torch.float64)
    u = torch.rand(
        len(cfg.intervals),
        cfg.samples_per_interval,
        generator=generator,
        dtype=torch.float64,
        device=gen_device,
    ).cpu()
    if cfg.distribution == "uniform":
        t = lo[:, None] + u * (hi - lo)[:, None]
    else:
        t = torch.exp(torch.log(lo)[:, None] + u * torch.log(hi / lo)[:, None])
    return t.reshape(-1).to(dtype=dtype, device=out_device)


@dataclass(frozen=True)
class SamplerStage:
    """One stage of the sampler's decreasing time schedule.

    Attributes:
        t_start: first (largest) time, > t_end.
        t_end: last (smallest) time, > 0.
        n_steps: number of times in the stage, including both ends (>= 2).
        spacing: "geometric" (uniform in log t, fine steps near t_end) or "linear".
    """

    t_start: float = 1.0
    t_end: float = 0.01
    n_steps: int = 500
    spacing: Literal["geometric", "linear"] = "geometric"

    def __post_init__(self) -> None:
        _positive(self.t_start, "SamplerStage.t_start")
        _positive(self.t_end, "SamplerStage.t_end")
        if not self.t_end < self.t_start:
            raise ValueError(
                f"SamplerStage needs t_end < t_start, got t_start={self.t_start}, t_end={self.t_end}"
            )
        n = self.n_steps
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ValueError(f"SamplerStage.n_steps must be an integer >= 2, got {n!r}")
        if self.spacing not in ("geometric", "linear"):
            raise ValueError(
                f"SamplerStage.spacing must be 'geometric' or 'linear', got {self.spacing!r}"
            )


def sampler_times(stage: SamplerStage, dtype: torch.dtype = torch.float64) -> Tensor:
    """Strictly decreasing times of one stage, from t_start to t_end inclusive: [n_steps]."""
    u = torch.linspace(0.0, 1.0, stage.n_steps, dtype=torch.float64)
    if stage.spacing == "geometric":
        t = stage.t_start * (stage.t_end / stage.t_start) ** u
    else:
        t = stage.t_start + u * (stage.t_end - stage.t_start)
    t[0], t[-1] = stage.t_start, stage.t_end
    return t.to(dtype)


def sampler_schedule(
    stages: Sequence[SamplerStage], dtype: torch.dtype = torch.float64
) -> list[Tensor]:
    """Times of consecutive stages (e.g. low-resolution then high-resolution model).

    Args:
        stages: each must start at or below the previous stage's end.
        dtype: output dtype.

    Returns:
        one strictly decreasing [n_steps] tensor per stage.
    """
    if len(stages) == 0:
        raise ValueError("stages must hold at least one SamplerStage")
    for i in range(1, len(stages)):
        if stages[i].t_start > stages[i - 1].t_end:
            raise ValueError(
                f"stage {i} starts at t={stages[i].t_start}, above the end of stage {i - 1} (t={stages[i - 1].t_end})"
            )
    return [sampler_times(s, dtype) for s in stages]
