"""The bi-equivariant forward diffusion on SE(3) (DESIGN.md §3): kernel, reference points, targets.

A noisy gripper pose is ``X = X₀ · δX`` with the perturbation applied in the body frame about a
reference point ``x_ref`` (in G, on the grasp cloud):

    δX = (δR, δx + x_ref − δR·x_ref),   δR ~ IGSO(3)(ε(t)),   δx ~ N(0, σ(t)² I),

with ``ε(t) = rotation_scale² · t / 2`` and ``σ(t) = translation_scale · √t`` (metres). Equivalently
``δX = T·Y·T⁻¹`` with ``T = (I, x_ref)`` and ``Y = (δR, δx)``; conjugation and left/right
translation preserve the Haar measure of SE(3), so the kernel density at X is the density of Y.

The score targets are the exact body-frame scores of that kernel, ``∂/∂ξ log p(X·exp(ξ))`` at
ξ = 0, ordered (ω, v) and referred to the origin of G:

    s_v = −δRᵀ δx / σ²,   s_ω = s_IGSO(3)(δR) + x_ref × s_v.

Bi-equivariance: moving the scene and X₀ by ΔX from the left changes nothing but X (→ ΔX·X); moving
the grasp cloud by Δ = (R, p) (with X₀ → X₀Δ⁻¹ and the draws rotated along, δR → R δR Rᵀ,
δx → R δx) gives X → XΔ⁻¹, s_v → R s_v, s_ω → R s_ω + p × R s_v (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from manip_system.learning import igso3, se3

Tensor = torch.Tensor


@dataclass(frozen=True)
class KernelConfig:
    """Scales of the SE(3) Brownian kernel (defaults from the reference implementation).

    Attributes:
        rotation_scale: ε(t) = rotation_scale² · t / 2 (IGSO(3) parameter). Default 2.5.
        translation_scale: translation std σ(t) = translation_scale · √t, metres. Default 0.15.
    """

    rotation_scale: float = 2.5
    translation_scale: float = 0.15

    def __post_init__(self) -> None:
        for name in ("rotation_scale", "translation_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"KernelConfig.{name} must be a finite number > 0, got {v!r}")

    def eps(self, t: Tensor) -> Tensor:
        """IGSO(3) parameter ε for times ``t: [...]``."""
        return self.rotation_scale**2 * t / 2

    def sigma(self, t: Tensor) -> Tensor:
        """Translation standard deviation [m] for times ``t: [...]``."""
        return self.translation_scale * torch.sqrt(t)


@dataclass(frozen=True)
class DiffusionConfig:
    """Forward-diffusion settings for training.

    Attributes:
        kernel: rotation and translation scales.
        contact_radius: a grasp point counts the scene points within this distance [m] (2–5 cm).
        loss_length_unit: length unit [m] in which the loss measures the translational score
            (s_ω does not depend on the length unit); 0.01 reproduces the reference's centimetre
            weighting of rotation against translation, 1.0 weighs them in metres.
    """

    kernel: KernelConfig = field(default_factory=KernelConfig)
    contact_radius: float = 0.03
    loss_length_unit: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.kernel, KernelConfig):
            raise ValueError(f"DiffusionConfig.kernel must be a KernelConfig, got {self.kernel!r}")
        for name in ("contact_radius", "loss_length_unit"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"DiffusionConfig.{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class NoisyBatch:
    """Noisy poses of one demonstration and their score targets (a training batch).

    Attributes:
        X: [B, 4, 4] noisy gripper poses X_WG.
        s_omega: [B, 3] rotational score target, body frame of X, at G's origin [1/rad].
        s_v: [B, 3] translational score target, body frame of X [1/m].
        t: [B] diffusion times.
        loss_weight: [B] √t; multiplies the residual, so the squared error is weighted by t.
        x_ref: [B, 3] reference points in G [m].
        ref_index: [B] indices of x_ref in the grasp cloud (−1 where given directly).
        in_contact: whether the reference points were drawn from contact (False: uniform fallback).
        loss_length_unit: the config's :attr:`DiffusionConfig.loss_length_unit`, used by :meth:`loss`.
    """

    X: Tensor
    s_omega: Tensor
    s_v: Tensor
    t: Tensor
    loss_weight: Tensor
    x_ref: Tensor
    ref_index: Tensor
    in_contact: bool
    loss_length_unit: float = 0.01

    def loss(self, pred_omega: Tensor, pred_v: Tensor, length_unit: float | None = None) -> Tensor:
        """Variance-weighted denoising score-matching loss (scalar).

        ``mean_b t_b (|ŝ_ω − s_ω|² + u² |ŝ_v − s_v|²)`` with ``u = length_unit``: the translational
        score measured per ``length_unit`` instead of per metre (s_ω is unit-free).

        Args:
            pred_omega: [B, 3] predicted s_ω (SI units, like the targets).
            pred_v: [B, 3] predicted s_v [1/m].
            length_unit: overrides :attr:`loss_length_unit` (see :class:`DiffusionConfig`).
        """
        if pred_omega.shape != self.s_omega.shape or pred_v.shape != self.s_v.shape:
            raise ValueError(
                f"predictions must have shapes {list(self.s_omega.shape)} and {list(self.s_v.shape)}, "
                f"got {list(pred_omega.shape)} and {list(pred_v.shape)}"
            )
        w = self.loss_weight[:, None]
        d_omega = w * (pred_omega - self.s_omega)
        unit = self.loss_length_unit if length_unit is None else length_unit
        d_v = w * (pred_v - self.s_v) * unit
        return (d_omega.pow(2).sum(-1) + d_v.pow(2).sum(-1)).mean()


def _check_cloud(xyz: Tensor, name: str) -> None:
    if not isinstance(xyz, torch.Tensor) or xyz.dim() != 2 or xyz.shape[-1] != 3:
        shape = list(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise ValueError(f"{name} must be a tensor of shape [N, 3], got {shape}")
    if xyz.shape[0] == 0:
        raise ValueError(f"{name} is empty: at least one point is needed")
    if not bool(torch.isfinite(xyz).all()):
        raise ValueError(f"{name} contains NaN or infinite coordinates")


def _check_times(t: Tensor | float, like: Tensor) -> Tensor:
    t = torch.as_tensor(t, dtype=like.dtype, device=like.device)
    if t.dim() == 0:
        t = t[None]
    if t.dim() != 1 or t.shape[0] == 0:
        raise ValueError(f"t must be a non-empty 1-D tensor of times, got shape {list(t.shape)}")
    if not bool(torch.isfinite(t).all()) or bool((t <= 0).any()):
        raise ValueError("t must be finite and > 0 (ε and σ must be positive)")
    return t


def contact_counts(
    X_WG0: Tensor, scene_xyz_W: Tensor, grasp_xyz_G: Tensor, radius: float, chunk: int = 1 << 20
) -> Tensor:
    """Number of scene points within ``radius`` of each grasp point, scene mapped into G by X₀⁻¹.

    Args:
        X_WG0: [4, 4] target gripper pose.
        scene_xyz_W: [N, 3] scene cloud in W [m].
        grasp_xyz_G: [M, 3] grasp cloud in G [m].
        radius: contact radius [m], > 0.
        chunk: largest number of point pairs measured at once (memory bound).

    Returns:
        [M] int64 counts.
    """
    se3.check_pose(X_WG0, name="X_WG0")
    if X_WG0.shape != (4, 4):
        raise ValueError(f"X_WG0 must have shape [4, 4], got {list(X_WG0.shape)}")
    _check_cloud(scene_xyz_W, "scene_xyz_W")
    _check_cloud(grasp_xyz_G, "grasp_xyz_G")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    scene_G = se3.apply(se3.inverse(X_WG0), scene_xyz_W.to(X_WG0))
    grasp = grasp_xyz_G.to(X_WG0)
    # only scene points inside the grasp cloud's box grown by the radius can be in contact
    lo, hi = grasp.amin(0) - radius, grasp.amax(0) + radius
    near = scene_G[((scene_G >= lo) & (scene_G <= hi)).all(-1)]
    counts = torch.zeros(grasp.shape[0], dtype=torch.int64, device=grasp.device)
    if near.shape[0] == 0:
        return counts
    # squared distances as |a|² + |b|² − 2a·b in float64 (a matrix product; rounding ~1e-17 m²)
    a, b = grasp.to(torch.float64), near.to(torch.float64)
    a2, b2 = (a * a).sum(-1), (b * b).sum(-1)
    step = max(1, chunk // near.shape[0])
    r2 = float(radius) ** 2
    for i in range(0, grasp.shape[0], step):
        d2 = a2[i : i + step, None] + b2[None] - 2 * (a[i : i + step] @ b.T)
        counts[i : i + step] = (d2 <= r2).sum(-1)
    return counts


def sample_reference_points(
    counts: Tensor, grasp_xyz_G: Tensor, k: int, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor, bool]:
    """Draw k reference points with probability proportional to their contact counts.

    Args:
        counts: [M] non-negative contact counts (see :func:`contact_counts`).
        grasp_xyz_G: [M, 3] grasp cloud in G [m].
        k: number of draws (with replacement).
        generator: torch.Generator (CPU, or the counts' device).

    Returns:
        (index [k] int64, x_ref [k, 3], in_contact): uniform over the cloud when all counts are 0.
    """
    _check_cloud(grasp_xyz_G, "grasp_xyz_G")
    if counts.shape != (grasp_xyz_G.shape[0],):
        raise ValueError(
            f"counts must have shape [{grasp_xyz_G.shape[0]}], got {list(counts.shape)}"
        )
    if bool((counts < 0).any()):
        raise ValueError("counts must be non-negative")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    in_contact = bool(counts.sum() > 0)
    weights = (
        counts.to(torch.float64) if in_contact else torch.ones_like(counts, dtype=torch.float64)
    )
    gen_device = generator.device if generator is not None else weights.device
    idx = torch.multinomial(weights.to(gen_device), k, replacement=True, generator=generator)
    idx = idx.to(grasp_xyz_G.device)
    return idx, grasp_xyz_G[idx], in_contact


def draw_noise(
    t: Tensor,
    kernel: KernelConfig,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Draw the kernel's raw noise ``Y = (δR, δx)`` for times ``t: [B]``.

    Draw order: IGSO(3) angles, axes, then the translation normals.

    Args:
        t: [B] times, > 0 (floating point).
        kernel: scales.
        generator: torch.Generator (same seed, same draws).

    Returns:
        (δR [B, 3, 3], δx [B, 3]) in t's dtype and device.
    """
    if not isinstance(t, torch.Tensor) or not t.is_floating_point():
        raise ValueError("t must be a floating-point tensor of shape [B]")
    t = _check_times(t, t)
    dR = igso3.sample(
        kernel.eps(t).to(torch.float64),
        t.shape[0],
        generator=generator,
        dtype=t.dtype,
        device=t.device,
    )
    gen_device = generator.device if generator is not None else t.device
    z = torch.randn(t.shape[0], 3, generator=generator, dtype=t.dtype, device=gen_device).to(
        t.device
    )
    return dR, z * kernel.sigma(t)[:, None]


def perturbation(dR: Tensor, dx: Tensor, x_ref: Tensor) -> Tensor:
    """``δX = (δR, δx + x_ref − δR·x_ref)`` for [B, 3, 3], [B, 3], [B, 3] -> [B, 4, 4]."""
    return se3.make_pose(dR, dx + x_ref - (dR @ x_ref[..., None])[..., 0])


def kernel_score(
    dR: Tensor, dx: Tensor, x_ref: Tensor, t: Tensor, kernel: KernelConfig
) -> tuple[Tensor, Tensor]:
    """Body-frame score of the kernel density at ``X = X₀·δX``, referred to G's origin.

    Args:
        dR: [B, 3, 3], dx: [B, 3]: the raw noise.
        x_ref: [B, 3] reference points in G [m].
        t: [B] times.
        kernel: scales.

    Returns:
        (s_omega [B, 3], s_v [B, 3]).
    """
    sigma2 = kernel.sigma(t) ** 2
    s_v = -(dR.transpose(-1, -2) @ dx[..., None])[..., 0] / sigma2[:, None]
    s_omega_ref = igso3.score(dR, kernel.eps(t))
    return s_omega_ref + torch.linalg.cross(x_ref, s_v, dim=-1), s_v


def log_kernel_density(
    X: Tensor, X0: Tensor, x_ref: Tensor, t: Tensor, kernel: KernelConfig
) -> Tensor:
    """Log density (w.r.t. Haar × Lebesgue on SE(3)) of the kernel about x_ref, evaluated at X.

    Args:
        X: [B, 4, 4] poses; X0: [4, 4] or [B, 4, 4] clean pose; x_ref: [B, 3]; t: [B].

    Returns:
        [B].
    """
    T = se3.make_pose(
        torch.eye(3, dtype=X.dtype, device=X.device).expand(x_ref.shape[0], 3, 3), x_ref
    )
    Y = se3.inverse(T) @ se3.inverse(X0) @ X @ T
    sigma = kernel.sigma(t)
    p = Y[..., :3, 3]
    log_gauss = -(p * p).sum(-1) / (2 * sigma**2) - 1.5 * torch.log(2 * math.pi * sigma**2)
    return igso3.log_density(Y[..., :3, :3], kernel.eps(t)) + log_gauss


def apply_noise(
    X_WG0: Tensor, x_ref: Tensor, dR: Tensor, dx: Tensor, t: Tensor, kernel: KernelConfig
) -> tuple[Tensor, Tensor, Tensor]:
    """Deterministic part of the corruption: noisy poses and targets from given draws.

    Args:
        X_WG0: [4, 4] (or [B, 4, 4]) clean gripper pose.
        x_ref: [B, 3] reference points in G [m].
        dR: [B, 3, 3], dx: [B, 3]: the raw noise (see :func:`draw_noise`).
        t: [B] times.
        kernel: scales.

    Returns:
        (X [B, 4, 4], s_omega [B, 3], s_v [B, 3]).
    """
    X = X_WG0 @ perturbation(dR, dx, x_ref)
    s_omega, s_v = kernel_score(dR, dx, x_ref, t, kernel)
    return X, s_omega, s_v


def corrupt(
    X_WG0: Tensor,
    scene_xyz_W: Tensor,
    grasp_xyz_G: Tensor,
    t: Tensor,
    config: DiffusionConfig | None = None,
    generator: torch.Generator | None = None,
    counts: Tensor | None = None,
) -> NoisyBatch:
    """Corrupt one demonstration's pose at B times and return the training targets.

    Reference points are drawn first (one per time), then the kernel noise (:func:`draw_noise`).
    Everything is computed in X_WG0's dtype and on its device.

    Args:
        X_WG0: [4, 4] demonstrated gripper pose in W.
        scene_xyz_W: [N, 3] scene cloud in W [m].
        grasp_xyz_G: [M, 3] grasp cloud in G [m].
        t: [B] diffusion times, > 0.
        config: diffusion settings (defaults from DESIGN.md).
        generator: torch.Generator; the same seed gives the same batch.
        counts: [M] precomputed :func:`contact_counts` of this demo (they depend only on X₀ and the
            clouds, so a trainer may compute them once per demonstration); None computes them.

    Returns:
        A :class:`NoisyBatch`.

    Raises:
        ValueError: a non-rigid or NaN pose, an empty or non-finite cloud, a time ≤ 0.
    """
    cfg = config or DiffusionConfig()
    se3.check_pose(X_WG0, name="X_WG0")
    t = _check_times(t, X_WG0)
    if counts is None:
        counts = contact_counts(X_WG0, scene_xyz_W, grasp_xyz_G, cfg.contact_radius)
    else:
        _check_cloud(scene_xyz_W, "scene_xyz_W")
    _check_cloud(grasp_xyz_G, "grasp_xyz_G")
    grasp = grasp_xyz_G.to(X_WG0)
    idx, x_ref, in_contact = sample_reference_points(counts, grasp, t.shape[0], generator)
    dR, dx = draw_noise(t, cfg.kernel, generator)
    X, s_omega, s_v = apply_noise(X_WG0, x_ref, dR, dx, t, cfg.kernel)
    return NoisyBatch(
        X=X,
        s_omega=s_omega,
        s_v=s_v,
        t=t,
        loss_weight=torch.sqrt(t),
        x_ref=x_ref,
        ref_index=idx,
        in_contact=in_contact,
        loss_length_unit=cfg.loss_length_unit,
    )
