"""Test helper for the model's central promise: bi-equivariance of the body-frame score.

Like ``e3nn.util.test.assert_equivariant``, one function transforms the inputs, runs the model and
compares with the transformed outputs (DESIGN.md §3):

- left invariance: ``score(ΔX·X, t, encode(ΔX·O_s), O_e) = score(X, t, encode(O_s), O_e)``;
- right equivariance, Δ = (R, p): ``score(X·Δ⁻¹, t, encode(O_s), Δ·O_e)`` has
  ``s_v' = R s_v`` and ``s_ω' = R s_ω + p × (R s_v)``.

Transformed clouds and poses are formed in float64 and then cast to the model dtype, so float32
runs see only the rounding of their own inputs.
"""

from __future__ import annotations

import torch

from manip_system.learning import se3
from manip_system.learning.pointcloud import PointCloud


def random_pose(
    n: int,
    translation: float,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """``[n, 4, 4]`` poses: Haar-uniform rotations, translations uniform in ``[-translation, translation]³``."""
    X = torch.eye(4, dtype=dtype).repeat(n, 1, 1)
    X[:, :3, :3] = se3.random_rotation(n, generator=generator, dtype=dtype)
    X[:, :3, 3] = (2 * torch.rand(n, 3, generator=generator, dtype=dtype) - 1) * translation
    return X


def _moved(cloud: PointCloud, X_AF: torch.Tensor) -> PointCloud:
    xyz = cloud.xyz.to(torch.float64) @ X_AF[:3, :3].T + X_AF[:3, 3]
    return PointCloud(xyz.to(cloud.dtype), cloud.rgb)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    scale = float(b.abs().max().clamp_min(torch.finfo(torch.float64).tiny))
    return float((a.to(torch.float64) - b.to(torch.float64)).abs().max()) / scale


@torch.no_grad()
def bi_equivariance_errors(
    model,
    scene: PointCloud,
    grasp: PointCloud,
    X: torch.Tensor,
    t: torch.Tensor,
    *,
    n_trials: int = 2,
    translation: float = 1.0,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """Largest relative errors of both laws over ``n_trials`` random motions.

    Args:
        model: a :class:`~manip_system.learning.ScoreModel` (any object with ``encode_scene``,
            ``score`` and ``dtype``).
        scene: scene cloud O_s in W.
        grasp: grasp cloud O_e in G.
        X: ``[B, 4, 4]`` poses X_WG.
        t: ``[B]`` times.
        n_trials: random motions ΔX (left) and Δ (right) tried.
        translation: translations are drawn uniformly in ``[-translation, translation]³`` metres.
        generator: source of the random motions.

    Returns:
        ``{"left": e, "right": e}``: max over trials and over (ω, v) of
        ``max|got − expected| / max|expected|``.
    """
    dt = model.dtype
    X64 = X.to(torch.float64)
    scene, grasp = scene.to(dtype=dt), grasp.to(dtype=dt)
    enc = model.encode_scene(scene)
    s_omega, s_v = (s.to(torch.float64) for s in model.score(X64.to(dt), t, enc, grasp))
    errors = {"left": 0.0, "right": 0.0}
    motions = random_pose(2 * n_trials, translation, generator)
    for k in range(n_trials):
        dX = motions[2 * k]
        lw, lv = model.score((dX @ X64).to(dt), t, model.encode_scene(_moved(scene, dX)), grasp)
        errors["left"] = max(errors["left"], _rel(lw, s_omega), _rel(lv, s_v))
        D = motions[2 * k + 1]
        R, p = D[:3, :3], D[:3, 3]
        rw, rv = model.score((X64 @ se3.inverse(D)).to(dt), t, enc, _moved(grasp, D))
        exp_v = s_v @ R.T
        exp_w = s_omega @ R.T + torch.linalg.cross(p.expand_as(exp_v), exp_v, dim=-1)
        errors["right"] = max(errors["right"], _rel(rw, exp_w), _rel(rv, exp_v))
    return errors


def assert_bi_equivariant(
    model,
    scene: PointCloud,
    grasp: PointCloud,
    X: torch.Tensor,
    t: torch.Tensor,
    *,
    rtol: float | None = None,
    n_trials: int = 2,
    translation: float = 1.0,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """Raise AssertionError unless both laws hold to ``rtol`` (1e-9 in float64, 1e-4 in float32).

    Arguments are those of :func:`bi_equivariance_errors`; returns its errors.
    """
    if rtol is None:
        rtol = 1e-9 if model.dtype == torch.float64 else 1e-4
    errors = bi_equivariance_errors(
        model, scene, grasp, X, t, n_trials=n_trials, translation=translation, generator=generator
    )
    bad = {k: v for k, v in errors.items() if not v <= rtol}
    if bad:
        raise AssertionError(
            f"score is not bi-equivariant to rtol={rtol:g} ({model.dtype}): "
            + ", ".join(f"{k} error {v:.3g}" for k, v in bad.items())
        )
    return errors
