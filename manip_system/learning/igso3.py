"""The isotropic Gaussian on SO(3), IGSO(3), with parameter ε (DESIGN.md §3).

Density with respect to the normalised Haar measure, as a function of the rotation angle ω ∈ [0, π]:

    f_ε(ω) = Σ_{l≥0} (2l+1) e^{−l(l+1)ε} sin((l+½)ω) / sin(ω/2),

so the angle itself has density ``(1 − cos ω)/π · f_ε(ω)`` on [0, π] (and ``f ≡ 1`` is uniform).
For small ε the angle behaves like the norm of a 3D Gaussian with per-axis variance 2ε.

Numerics (all evaluated in float64 internally, then cast to the caller's dtype):

- ``ε <= 1``: the exact Poisson-summed form (a heat kernel on the circle, wrapped),
  ``f = e^{ε/4} √π / (2 ε^{3/2}) Σ_k (−1)^k (ω − 2πk) e^{−(ω−2πk)²/(4ε)} / sin(ω/2)``, truncated to
  |k| <= 2 (relative error below e^{−6π²/ε} < 1e-25) and written in log form so that it neither
  overflows nor loses the tails: good from ε = 1e-4 (and below) up to the switch.
- ``ε > 1``: the series above, rearranged as a cosine sum ``Σ_m c_m cos(mω)`` (no 0/0 at ω = 0),
  with l <= 12 (dropped terms below e^{−156}).

At ε = 1 both forms agree to about 1e-15 (tested to 1e-10 for ε in {0.2, 0.5, 1}).

Sampling is by inverse CDF: the angle density on TABLE_POINTS equally spaced angles over
[0, min(π, 13·√(2ε))], integrated by the trapezoid rule (CDF error ~1e-6) and inverted by linear
interpolation. Tables are cached per scalar ε (LRU, 64 entries); when every draw has its own ε the
tables of the distinct values are built in chunks (a fraction of a millisecond per value on a
2-core CPU), so thousands of distinct ε per call are possible but slow.
"""

from __future__ import annotations

import functools
import math

import torch

from manip_system.learning import se3

Tensor = torch.Tensor

#: ε at which the evaluation switches from the closed form to the series.
EPS_SWITCH = 1.0
#: Highest degree l kept in the series branch (ε > EPS_SWITCH).
SERIES_L_MAX = 12
#: Points of the per-ε inverse-CDF table used by :func:`sample`.
TABLE_POINTS = 2049
#: The table covers [0, min(π, TAIL_SIGMAS·√(2ε))].
TAIL_SIGMAS = 13.0

#: Distinct ε values whose tables are built at once when each draw has its own ε.
_TABLE_CHUNK = 256

_LOG_HALF_SQRT_PI = math.log(math.sqrt(math.pi) / 2)


def _as_eps(eps: float | Tensor, device: torch.device | None = None) -> Tensor:
    """ε as a float64 tensor, validated (> 0, finite)."""
    e = torch.as_tensor(eps, dtype=torch.float64, device=device)
    if e.numel() == 0:
        raise ValueError("eps must not be empty")
    if not bool(torch.isfinite(e).all()) or bool((e <= 0).any()):
        raise ValueError(
            f"eps must be finite and > 0, got {eps if e.numel() < 8 else 'a tensor with such values'}"
        )
    return e


def _log_w_over_sin_half(w: Tensor) -> tuple[Tensor, Tensor]:
    """log(ω / sin(ω/2)) and its derivative 1/ω − ½ cot(ω/2), with Taylor branches near 0."""
    small = w < 0.1
    ws = torch.where(small, torch.ones_like(w), w)
    u2 = (0.5 * w) ** 2
    log_t = math.log(2.0) + u2 * (1 / 6 + u2 * (1 / 180 + u2 * (1 / 2835 + u2 / 37800)))
    d_t = w * (1 / 12 + w * w * (1 / 720 + w * w * (1 / 30240 + w * w / 1209600)))
    log_v = torch.log(ws / torch.sin(0.5 * ws))
    d_v = 1 / ws - 0.5 / torch.tan(0.5 * ws)
    return torch.where(small, log_t, log_v), torch.where(small, d_t, d_v)


def _closed_form(w: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
    """log f and d log f / dω from the wrapped (Poisson) form; float64, broadcast shapes."""
    log_ws, d_ws = _log_w_over_sin_half(w)
    b = torch.ones_like(w + eps)
    db = torch.zeros_like(b)
    for k in (1, 2):
        sign = -1.0 if k % 2 else 1.0
        pk = math.pi * k
        e_plus = torch.exp(pk * (w - pk) / eps)  # E_k e^{+a}
        e_minus = torch.exp(-pk * (w + pk) / eps)  # E_k e^{-a}
        a = pk * w / eps
        small = a < 1e-2
        a_s = torch.where(small, torch.ones_like(a), a)
        e_k = torch.exp(-(pk**2) / eps)
        a2 = a * a
        e_cosh = 0.5 * (e_plus + e_minus)
        e_sinh = 0.5 * (e_plus - e_minus)
        e_shc = torch.where(
            small, e_k * (1 + a2 * (1 / 6 + a2 * (1 / 120 + a2 / 5040))), e_sinh / a_s
        )
        e_dshc = torch.where(
            small,
            e_k * a * (1 / 3 + a2 * (1 / 30 + a2 * (1 / 840 + a2 / 45360))),
            (a_s * e_cosh - e_sinh) / (a_s * a_s),
        )
        c = 2 * pk**2 / eps
        b = b + 2 * sign * (e_cosh - c * e_shc)
        db = db + 2 * sign * (pk / eps) * (e_sinh - c * e_dshc)
    log_f = (
        eps / 4
        + _LOG_HALF_SQRT_PI
        - 1.5 * torch.log(eps)
        - w * w / (4 * eps)
        + log_ws
        + torch.log(b)
    )
    d_log_f = -w / (2 * eps) + d_ws + db / b
    return log_f, d_log_f


def _series(w: Tensor, eps: Tensor, l_max: int = SERIES_L_MAX) -> tuple[Tensor, Tensor]:
    """log f and d log f / dω from the character series as a cosine sum; float64."""
    ls = torch.arange(l_max + 1, dtype=torch.float64, device=w.device)
    a = (2 * ls + 1) * torch.exp(-ls * (ls + 1) * eps[..., None])  # [..., L+1]
    tail = torch.flip(torch.cumsum(torch.flip(a, (-1,)), -1), (-1,))  # Σ_{l>=m} a_l
    c = torch.cat((tail[..., :1], 2 * tail[..., 1:]), -1)
    mw = w[..., None] * ls
    f = (c * torch.cos(mw)).sum(-1)
    df = -(c * ls * torch.sin(mw)).sum(-1)
    return torch.log(f), df / f


def _log_f_and_derivative(omega: Tensor, eps: float | Tensor) -> tuple[Tensor, Tensor]:
    w = omega.to(torch.float64)
    e = _as_eps(eps, device=w.device)
    w, e = torch.broadcast_tensors(w, e)
    closed = e <= EPS_SWITCH
    if bool(closed.all()):
        return _closed_form(w, e)
    if not bool(closed.any()):
        return _series(w, e)
    # Mixed: evaluate each branch only where it applies (index_put keeps autograd working).
    lf = torch.empty_like(w + e)
    d = torch.empty_like(lf)
    lf[closed], d[closed] = _closed_form(w[closed], e[closed])
    lf[~closed], d[~closed] = _series(w[~closed], e[~closed])
    return lf, d


def log_f(omega: Tensor, eps: float | Tensor) -> Tensor:
    """log f_ε(ω): log density w.r.t. the normalised Haar measure as a function of the angle.

    Args:
        omega: [...] angles in [0, π].
        eps: float or tensor broadcastable to ``omega``, > 0.

    Returns:
        [...] in ``omega``'s dtype (computed in float64).
    """
    return _log_f_and_derivative(omega, eps)[0].to(omega.dtype)


def angle_density(omega: Tensor, eps: float | Tensor) -> Tensor:
    """Density of the rotation angle on [0, π]: ``(1 − cos ω)/π · f_ε(ω)`` (integrates to 1).

    Args:
        omega: [...] angles in [0, π].
        eps: float or tensor broadcastable to ``omega``, > 0.

    Returns:
        [...] in ``omega``'s dtype.
    """
    w = omega.to(torch.float64)
    lf = _log_f_and_derivative(w, eps)[0]
    haar = 2 * torch.sin(0.5 * w) ** 2 / math.pi
    return (haar * torch.exp(lf)).to(omega.dtype)


def log_density(R: Tensor, eps: float | Tensor) -> Tensor:
    """Log density of rotations w.r.t. the normalised Haar measure (0 for the uniform law).

    Args:
        R: [..., 3, 3] rotation matrices.
        eps: float or tensor broadcastable to ``R.shape[:-2]``, > 0.

    Returns:
        [...] in ``R``'s dtype. Differentiable (autograd) in R.
    """
    theta = se3.rotation_angle(R)
    lf, _ = _log_f_and_derivative(theta, eps)
    return lf.to(R.dtype)


def score(R: Tensor, eps: float | Tensor) -> Tensor:
    """Body-frame score: ``∂/∂η log p(R · exp(η))`` at η = 0, a 3-vector.

    It equals ``(d log f/dω)(θ) · w/θ`` with ``w = so3_log(R)``, θ = |w| (the angle grows along the
    rotation axis in the body frame as in the space frame). Zero at the identity and at angle π.

    Args:
        R: [..., 3, 3] rotation matrices.
        eps: float or tensor broadcastable to ``R.shape[:-2]``, > 0.

    Returns:
        [..., 3] in ``R``'s dtype.
    """
    w = se3.so3_log(R).to(torch.float64)
    theta = torch.linalg.vector_norm(w, dim=-1)
    _, d = _log_f_and_derivative(theta, eps)
    pos = theta > 0
    unit = w / torch.where(pos, theta, torch.ones_like(theta))[..., None]
    return (torch.where(pos, d, torch.zeros_like(d))[..., None] * unit).to(R.dtype)


def _series_log_f_rows(w: Tensor, eps: Tensor, l_max: int = SERIES_L_MAX) -> Tensor:
    """log f for rows of angles ``w: [B, P]`` with one ``eps: [B]`` per row (Clenshaw recurrence)."""
    ls = torch.arange(l_max + 1, dtype=torch.float64, device=w.device)
    a = (2 * ls + 1) * torch.exp(-ls * (ls + 1) * eps[:, None])  # [B, L+1]
    tail = torch.flip(torch.cumsum(torch.flip(a, (-1,)), -1), (-1,))
    c = torch.cat((tail[:, :1], 2 * tail[:, 1:]), -1)
    x = torch.cos(w)
    b1 = torch.zeros_like(w)
    b2 = torch.zeros_like(w)
    for k in range(l_max, 0, -1):
        b1, b2 = c[:, k : k + 1] + 2 * x * b1 - b2, b1
    return torch.log(c[:, :1] + x * b1 - b2)


def _tables(eps: Tensor, points: int = TABLE_POINTS) -> tuple[Tensor, Tensor]:
    """Inverse-CDF tables for ε: [B] (float64) -> angle grid [B, P] and normalised CDF [B, P]."""
    top = torch.clamp(TAIL_SIGMAS * torch.sqrt(2 * eps), max=math.pi)
    u = torch.linspace(0.0, 1.0, points, dtype=torch.float64, device=eps.device)
    grid = top[:, None] * u  # [B, P]
    log_f_rows = torch.empty_like(grid)
    closed = eps <= EPS_SWITCH
    if bool(closed.any()):
        log_f_rows[closed] = _closed_form(grid[closed], eps[closed][:, None])[0]
    if not bool(closed.all()):
        log_f_rows[~closed] = _series_log_f_rows(grid[~closed], eps[~closed])
    dens = 2 * torch.sin(0.5 * grid) ** 2 / math.pi * torch.exp(log_f_rows)
    steps = 0.5 * (dens[:, 1:] + dens[:, :-1]) * (grid[:, 1:] - grid[:, :-1])
    cdf = torch.cat((torch.zeros_like(steps[:, :1]), torch.cumsum(steps, -1)), -1)
    return grid, cdf / cdf[:, -1:]


@functools.lru_cache(maxsize=64)
def _cached_table(eps: float, device: str) -> tuple[Tensor, Tensor]:
    g, c = _tables(torch.tensor([eps], dtype=torch.float64, device=device))
    return g[0], c[0]


def _invert(grid: Tensor, cdf: Tensor, u: Tensor) -> Tensor:
    """Linear interpolation of the inverse CDF; grid/cdf [B, P], u [B, n] -> [B, n]."""
    idx = torch.searchsorted(cdf, u.contiguous()).clamp(1, cdf.shape[-1] - 1)
    c0, c1 = cdf.gather(-1, idx - 1), cdf.gather(-1, idx)
    g0, g1 = grid.gather(-1, idx - 1), grid.gather(-1, idx)
    frac = torch.where(c1 > c0, (u - c0) / (c1 - c0).clamp_min(1e-300), torch.zeros_like(u))
    return g0 + frac.clamp(0, 1) * (g1 - g0)


def sample_angle(
    eps: float | Tensor,
    n: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Draw rotation angles from the IGSO(3) angle law by inverse CDF (float64).

    Args:
        eps: a float (one table, cached per value) or a tensor [n] (one ε per draw).
        n: number of draws.
        generator: torch.Generator for the uniforms.
        device: output device (default: the generator's, else CPU).

    Returns:
        [n] angles in [0, π], float64.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if device is None:
        device = generator.device if generator is not None else torch.device("cpu")
    device = torch.device(device)
    e = _as_eps(eps, device=device)
    gen_device = generator.device if generator is not None else device
    u = torch.rand(n, generator=generator, dtype=torch.float64, device=gen_device).to(device)
    if e.dim() == 0:
        grid, cdf = _cached_table(float(e), str(device))
        return _invert(grid[None], cdf[None], u[None])[0]
    if e.shape != (n,):
        raise ValueError(f"eps must be a float or a tensor of shape [{n}], got {list(e.shape)}")
    uniq, inv = torch.unique(e, return_inverse=True)
    out = torch.empty(n, dtype=torch.float64, device=device)
    for lo in range(0, uniq.shape[0], _TABLE_CHUNK):  # bounded memory for many distinct ε
        grid, cdf = _tables(uniq[lo : lo + _TABLE_CHUNK])
        sel = (inv >= lo) & (inv < lo + _TABLE_CHUNK)
        rows = inv[sel] - lo
        out[sel] = _invert(grid[rows], cdf[rows], u[sel][:, None])[:, 0]
    return out


def sample(
    eps: float | Tensor,
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Draw rotations from IGSO(3): angle by inverse CDF, axis uniform on the sphere.

    The generator is used for n uniforms (angles) and then n×3 normals (axes), in that order.

    Args:
        eps: a float, or a tensor [n] giving each draw its own ε; > 0.
        n: number of draws.
        generator: torch.Generator (same seed, same rotations).
        dtype: float32 or float64.
        device: output device (default: the generator's, else CPU).

    Returns:
        R: [n, 3, 3].
    """
    angle = sample_angle(eps, n, generator=generator, device=device)
    gen_device = generator.device if generator is not None else angle.device
    axis = torch.randn(n, 3, generator=generator, dtype=torch.float64, device=gen_device).to(
        angle.device
    )
    norm = torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    axis = torch.where(
        norm > 1e-12,
        axis / norm.clamp_min(1e-12),
        torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64, device=angle.device),
    )
    return se3.so3_exp(axis * angle[:, None]).to(dtype)
