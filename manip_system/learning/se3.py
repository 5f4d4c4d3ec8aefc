"""Batched SO(3) / SE(3) maths on torch tensors (float32 and float64, any device).

Conventions (DESIGN.md §2, fixed):

- a rotation is ``R: [..., 3, 3]``; a pose is a homogeneous matrix ``X_AB: [..., 4, 4]``;
- twists are ordered ``xi = (ω, v): [..., 6]`` and act in the body frame: a perturbation of X is
  ``X · se3_exp(xi)``;
- quaternions are ``(w, x, y, z)`` as in Drake, returned with ``w >= 0``.

Every function broadcasts over leading dimensions. ``exp`` and ``log`` are stable at angle 0 (Taylor
branches chosen with ``torch.where`` on safe arguments, so autograd gives finite gradients there) and
near π (the logarithm goes through the quaternion, computed by Shepperd's method).

>>> import torch
>>> w = torch.tensor([0.0, 0.0, torch.pi / 2], dtype=torch.float64)
>>> R = so3_exp(w)
>>> bool(torch.allclose(so3_log(R), w))
True
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor

#: Below this rotation angle [rad] the Taylor branches of exp/log are used.
_SMALL_ANGLE = 0.1


def _check_last(x: Tensor, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(shape) :]) != shape or x.dim() < len(shape):
        raise ValueError(
            f"{name} must have shape [..., {', '.join(map(str, shape))}], got {list(x.shape)}"
        )


def hat(w: Tensor) -> Tensor:
    """The skew-symmetric matrix of a 3-vector, ``hat(w) @ p == w × p``.

    Args:
        w: [..., 3].

    Returns:
        [..., 3, 3].
    """
    _check_last(w, (3,), "w")
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), dim=-1).reshape(*w.shape[:-1], 3, 3)


def vee(W: Tensor) -> Tensor:
    """The 3-vector of the skew-symmetric part of ``W`` (inverse of :func:`hat` on skew matrices).

    Args:
        W: [..., 3, 3].

    Returns:
        [..., 3]: ``0.5 * vee(W - Wᵀ)``, so exactly the ``w`` of ``hat(w)``.
    """
    _check_last(W, (3, 3), "W")
    return 0.5 * torch.stack(
        (W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]),
        dim=-1,
    )


def _theta2_and_theta(w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Squared angle, a safe angle (1 where small) and the small-angle mask, all [...]."""
    theta2 = (w * w).sum(-1)
    small = theta2 < _SMALL_ANGLE**2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    return theta2, theta, small


def _exp_coefficients(w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """A = sinθ/θ, B = (1−cosθ)/θ², C = (θ−sinθ)/θ³ for ``w: [..., 3]``, each [...]."""
    t2, t, small = _theta2_and_theta(w)
    a_taylor = 1 - t2 / 6 * (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72)))
    b_taylor = 0.5 * (1 - t2 / 12 * (1 - t2 / 30 * (1 - t2 / 56 * (1 - t2 / 90))))
    c_taylor = (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110)))) / 6
    half = torch.sin(0.5 * t) / t  # t is 1 on the small branch, so no division by zero
    a = torch.where(small, a_taylor, torch.sin(t) / t)
    b = torch.where(small, b_taylor, 2 * half * half)
    c = torch.where(small, c_taylor, (t - torch.sin(t)) / t**3)
    return a, b, c


def so3_exp(w: Tensor) -> Tensor:
    """Rotation matrix of a rotation vector (Rodrigues' formula).

    Args:
        w: [..., 3] rotation vector (axis times angle, radians).

    Returns:
        R: [..., 3, 3].
    """
    _check_last(w, (3,), "w")
    a, b, _ = _exp_coefficients(w)
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + a[..., None, None] * W + b[..., None, None] * (W @ W)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix of a quaternion ``(w, x, y, z)``; the quaternion is normalised first.

    Args:
        q: [..., 4], not zero.

    Returns:
        R: [..., 3, 3].

    Raises:
        ValueError: wrong shape or a zero / non-finite quaternion.
    """
    _check_last(q, (4,), "q")
    n2 = (q * q).sum(-1)
    if not bool(torch.isfinite(q).all()) or bool((n2 < torch.finfo(q.dtype).tiny).any()):
        raise ValueError("quaternion must be finite and non-zero")
    s = 2.0 / n2
    w, x, y, z = q.unbind(-1)
    R = torch.stack(
        (
            1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y),
            s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x),
            s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y),
        ),
        dim=-1,
    )  # fmt: skip
    return R.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd's method).

    Each element uses the best conditioned of the four formulas, so the result is accurate at every
    angle, including π.

    Args:
        R: [..., 3, 3] rotation matrices.

    Returns:
        q: [..., 4].
    """
    _check_last(R, (3, 3), "R")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tiny = torch.finfo(R.dtype).eps ** 2
    # 4·q_i² for i = w, x, y, z
    d = torch.stack(
        (1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22), dim=-1
    )
    s = 2 * torch.sqrt(d.clamp_min(tiny))  # 4·|q_i|, safe in unused branches
    cand = torch.stack(
        (
            torch.stack((0.25 * s[..., 0], (r21 - r12) / s[..., 0], (r02 - r20) / s[..., 0], (r10 - r01) / s[..., 0]), -1),
            torch.stack(((r21 - r12) / s[..., 1], 0.25 * s[..., 1], (r01 + r10) / s[..., 1], (r02 + r20) / s[..., 1]), -1),
            torch.stack(((r02 - r20) / s[..., 2], (r01 + r10) / s[..., 2], 0.25 * s[..., 2], (r12 + r21) / s[..., 2]), -1),
            torch.stack(((r10 - r01) / s[..., 3], (r02 + r20) / s[..., 3], (r12 + r21) / s[..., 3], 0.25 * s[..., 3]), -1),
        ),
        dim=-2,
    )  # fmt: skip  # [..., 4 candidates, 4]
    best = d.argmax(-1, keepdim=True)[..., None].expand(*d.shape[:-1], 1, 4)
    q = torch.gather(cand, -2, best).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def _quat_log(q: Tensor) -> Tensor:
    """Rotation vector of a unit quaternion with ``w >= 0``: [..., 4] -> [..., 3]."""
    w, v = q[..., 0], q[..., 1:]
    n2 = (v * v).sum(-1)
    small = n2 < (0.5 * _SMALL_ANGLE) ** 2
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    # 2·atan2(n, w)/n; for small n with w ≈ 1: 2/w · (1 − n²/(3w²) + n⁴/(5w⁴) − n⁶/(7w⁶))
    ws = torch.where(small, w, torch.ones_like(w))  # w ≈ 1 on the small branch; never 0 there
    r2 = n2 / (ws * ws)
    taylor = 2 / ws * (1 - r2 * (1 / 3 - r2 * (1 / 5 - r2 * (1 / 7 - r2 / 9))))
    factor = torch.where(small, taylor, 2 * torch.atan2(n, w) / n)
    return factor[..., None] * v


def so3_log(R: Tensor) -> Tensor:
    """Rotation vector (angle in [0, π]) of a rotation matrix.

    Args:
        R: [..., 3, 3] rotation matrices.

    Returns:
        w: [..., 3] with ``|w| <= π``. At exactly π the sign of the axis is arbitrary.
    """
    return _quat_log(matrix_to_quat(R))


def make_pose(R: Tensor, p: Tensor) -> Tensor:
    """Homogeneous pose from a rotation and a translation.

    Args:
        R: [..., 3, 3].
        p: [..., 3] metres (broadcast against R's leading dims).

    Returns:
        X: [..., 4, 4].
    """
    _check_last(R, (3, 3), "R")
    _check_last(p, (3,), "p")
    batch = torch.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    X = torch.zeros(*batch, 4, 4, dtype=R.dtype, device=R.device)
    X[..., :3, :3] = R
    X[..., :3, 3] = p
    X[..., 3, 3] = 1
    return X


def se3_exp(xi: Tensor) -> Tensor:
    """Pose of a body-frame twist ``xi = (ω, v)``.

    Args:
        xi: [..., 6], ω in radians, v in metres.

    Returns:
        X: [..., 4, 4] with rotation ``so3_exp(ω)`` and translation ``V(ω) v``.
    """
    _check_last(xi, (6,), "xi")
    w, v = xi[..., :3], xi[..., 3:]
    a, b, c = _exp_coefficients(w)
    W = hat(w)
    W2 = W @ W
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device)
    R = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    return make_pose(R, (V @ v[..., None])[..., 0])


def se3_log(X: Tensor) -> Tensor:
    """Body-frame twist ``(ω, v)`` of a pose (inverse of :func:`se3_exp`, with ``|ω| <= π``).

    Args:
        X: [..., 4, 4].

    Returns:
        xi: [..., 6].
    """
    _check_last(X, (4, 4), "X")
    w = so3_log(X[..., :3, :3])
    p = X[..., :3, 3]
    t2, t, small = _theta2_and_theta(w)
    # V⁻¹ = I − W/2 + D W²,  D = (1 − (θ/2)·cot(θ/2)) / θ²
    d_taylor = (1 + t2 / 60 * (1 + t2 / 42 * (1 + t2 / 40))) / 12
    half = 0.5 * t
    d = torch.where(small, d_taylor, (1 - half * torch.cos(half) / torch.sin(half)) / t**2)
    W = hat(w)
    Wp = (W @ p[..., None])[..., 0]
    WWp = (W @ Wp[..., None])[..., 0]
    v = p - 0.5 * Wp + d[..., None] * WWp
    return torch.cat((w, v), dim=-1)


def compose(X: Tensor, Y: Tensor) -> Tensor:
    """``X · Y`` for poses [..., 4, 4] (broadcast)."""
    _check_last(X, (4, 4), "X")
    _check_last(Y, (4, 4), "Y")
    return X @ Y


def inverse(X: Tensor) -> Tensor:
    """Inverse of a rigid pose [..., 4, 4] (uses the transpose, not a general inverse)."""
    _check_last(X, (4, 4), "X")
    Rt = X[..., :3, :3].transpose(-1, -2)
    return make_pose(Rt, -(Rt @ X[..., :3, 3:4])[..., 0])


def apply(X: Tensor, p: Tensor) -> Tensor:
    """Transform points: ``p_A = X_AB · p_B``.

    Args:
        X: [..., 4, 4] pose X_AB.
        p: [..., N, 3] points in B (leading dims broadcast against X's).

    Returns:
        [..., N, 3] points in A.
    """
    _check_last(X, (4, 4), "X")
    _check_last(p, (3,), "p")
    if p.dim() < 2:
        raise ValueError(f"p must have shape [..., N, 3], got {list(p.shape)}")
    return p @ X[..., :3, :3].transpose(-1, -2) + X[..., None, :3, 3]


def adjoint(X: Tensor) -> Tensor:
    """Adjoint of a pose for (ω, v)-ordered twists: ``X·exp(ξ)·X⁻¹ = exp(Ad_X ξ)``.

    Args:
        X: [..., 4, 4] pose (R, p).

    Returns:
        [..., 6, 6] ``[[R, 0], [hat(p) R, R]]``. Body-frame scores (covectors) transform with its
        inverse transpose: ``s' = adjoint(X).inverse().mT @ s``.
    """
    _check_last(X, (4, 4), "X")
    R = X[..., :3, :3]
    p = X[..., :3, 3]
    out = torch.zeros(*X.shape[:-2], 6, 6, dtype=X.dtype, device=X.device)
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = hat(p) @ R
    return out


def random_rotation(
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Rotations uniform under the Haar measure (normalised Gaussian quaternions).

    Args:
        n: how many.
        generator: source of randomness (its device must match ``device``).
        dtype: float32 or float64.
        device: where to put them; defaults to the generator's device, else CPU.

    Returns:
        R: [n, 3, 3].
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if device is None and generator is not None:
        device = generator.device
    q = torch.randn(n, 4, generator=generator, dtype=dtype, device=device)
    q = torch.where((q * q).sum(-1, keepdim=True) > 1e-12, q, torch.ones_like(q))
    return quat_to_matrix(q)


def rotation_angle(R: Tensor) -> Tensor:
    """Rotation angle in [0, π] of ``R: [..., 3, 3]``, accurate at 0 and π (atan2 of sin and cos)."""
    _check_last(R, (3, 3), "R")
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1)
    s2 = (vee(R) ** 2).sum(-1)
    s = torch.sqrt(s2.clamp_min(torch.finfo(R.dtype).tiny))
    return torch.atan2(s, c)


def rotation_distance(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic distance [rad] in [0, π]: the angle of ``R1ᵀ R2``. Shapes [..., 3, 3] -> [...]."""
    _check_last(R1, (3, 3), "R1")
    _check_last(R2, (3, 3), "R2")
    return rotation_angle(R1.transpose(-1, -2) @ R2)


def translation_distance(X1: Tensor, X2: Tensor) -> Tensor:
    """Euclidean distance [m] between the origins of two poses [..., 4, 4] -> [...]."""
    _check_last(X1, (4, 4), "X1")
    _check_last(X2, (4, 4), "X2")
    return torch.linalg.vector_norm(X1[..., :3, 3] - X2[..., :3, 3], dim=-1)


def _default_atol(dtype: torch.dtype) -> float:
    return 1e-6 if dtype == torch.float64 else 1e-4


def check_rotation(R: Tensor, atol: float | None = None, name: str = "R") -> Tensor:
    """Raise ValueError unless ``R`` holds finite proper rotation matrices.

    Args:
        R: [..., 3, 3].
        atol: tolerance on ``|RᵀR − I|`` and ``|det R − 1|``; default 1e-6 (float64) / 1e-4 (other).
        name: the argument name used in the message.

    Returns:
        R, unchanged (for chaining).
    """
    _check_last(R, (3, 3), name)
    if not R.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {R.dtype}")
    if not bool(torch.isfinite(R).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    tol = _default_atol(R.dtype) if atol is None else atol
    if R.numel() == 0:
        return R
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    err = (R.transpose(-1, -2) @ R - eye).abs().amax()
    if float(err) > tol:
        raise ValueError(f"{name} is not orthonormal: max |RᵀR − I| = {float(err):.3g} > {tol:g}")
    det_err = (torch.linalg.det(R) - 1).abs().amax()
    if float(det_err) > tol:
        raise ValueError(f"{name} is not a proper rotation: max |det R − 1| = {float(det_err):.3g}")
    return R


def check_pose(X: Tensor, atol: float | None = None, name: str = "X") -> Tensor:
    """Raise ValueError unless ``X`` holds finite rigid poses (rotation block, last row 0 0 0 1).

    Args:
        X: [..., 4, 4].
        atol: tolerance, as in :func:`check_rotation`.
        name: the argument name used in the message.

    Returns:
        X, unchanged (for chaining).
    """
    _check_last(X, (4, 4), name)
    if not X.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {X.dtype}")
    if not bool(torch.isfinite(X).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    tol = _default_atol(X.dtype) if atol is None else atol
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=X.dtype, device=X.device)
    if X.numel() and float((X[..., 3, :] - last).abs().amax()) > tol:
        raise ValueError(f"{name} must have last row [0, 0, 0, 1]")
    check_rotation(X[..., :3, :3], atol=tol, name=f"{name}[..., :3, :3]")
    return X
