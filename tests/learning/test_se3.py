"""SO(3)/SE(3) maths: round trips (incl. angles near 0 and π), group laws, adjoint, validators."""

from __future__ import annotations

import math

import pytest
import torch

from manip_system.learning import se3

torch.set_num_threads(2)

TOL = {torch.float32: 1e-6, torch.float64: 1e-12}
DTYPES = (torch.float32, torch.float64)


def _rotation_vectors(dtype: torch.dtype, n: int = 4000, seed: int = 0) -> torch.Tensor:
    """Random axes with angles uniform in [0, π − 1e-6] plus hand-picked angles at 0, at the Taylor
    switch and within 1e-6 of π."""
    g = torch.Generator().manual_seed(seed)
    special = [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 1e-3, 0.0999999, 0.1, 0.1000001, 1.0, 3.0]
    special += [math.pi - 1e-4, math.pi - 1e-5, math.pi - 1e-6]
    angles = torch.cat(
        (
            torch.rand(n, generator=g, dtype=torch.float64) * (math.pi - 1e-6),
            torch.tensor(special * 20, dtype=torch.float64),
        )
    )
    axis = torch.randn(angles.shape[0], 3, generator=g, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    return (axis * angles[:, None]).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_so3_log_exp_round_trip(dtype: torch.dtype) -> None:
    w = _rotation_vectors(dtype)
    err = (se3.so3_log(se3.so3_exp(w)) - w).abs().max()
    assert float(err) < TOL[dtype]


@pytest.mark.parametrize("dtype", DTYPES)
def test_so3_exp_log_round_trip_including_pi(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(1)
    R = se3.random_rotation(3000, g, dtype=torch.float64)
    # exactly π and within 1e-6 of it, and close to the identity
    near = _rotation_vectors(torch.float64, n=0)
    exact_pi = torch.tensor([[math.pi, 0, 0], [0, 0, math.pi], [1, 1, 1]], dtype=torch.float64)
    exact_pi[2] *= math.pi / math.sqrt(3)
    R = torch.cat((R, se3.so3_exp(near), se3.so3_exp(exact_pi))).to(dtype)
    w = se3.so3_log(R)
    assert float(w.norm(dim=-1).max()) <= math.pi + TOL[dtype]
    assert float((se3.so3_exp(w) - R).abs().max()) < TOL[dtype]


@pytest.mark.parametrize("dtype", DTYPES)
def test_se3_round_trips(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(2)
    w = _rotation_vectors(torch.float64)
    v = torch.rand(w.shape[0], 3, generator=g, dtype=torch.float64) - 0.5  # metres
    xi = torch.cat((w, v), -1).to(dtype)
    assert float((se3.se3_log(se3.se3_exp(xi)) - xi).abs().max()) < TOL[dtype]
    X = se3.se3_exp(xi)
    assert float((se3.se3_exp(se3.se3_log(X)) - X).abs().max()) < TOL[dtype]


def test_se3_exp_matches_matrix_exponential() -> None:
    w = _rotation_vectors(torch.float64, n=500)
    v = torch.randn(w.shape[0], 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    xi = torch.cat((w, v), -1)
    M = torch.zeros(xi.shape[0], 4, 4, dtype=torch.float64)
    M[:, :3, :3] = se3.hat(w)
    M[:, :3, 3] = v
    assert float((torch.linalg.matrix_exp(M) - se3.se3_exp(xi)).abs().max()) < 1e-12


def test_hat_vee_and_cross_product() -> None:
    g = torch.Generator().manual_seed(4)
    a, b = torch.randn(2, 10, 3, generator=g, dtype=torch.float64)
    assert torch.allclose((se3.hat(a) @ b[..., None])[..., 0], torch.linalg.cross(a, b), atol=1e-14)
    assert torch.allclose(se3.vee(se3.hat(a)), a, atol=1e-15)


def test_quaternion_conventions_and_round_trip() -> None:
    # (w, x, y, z): a quarter turn about z
    q = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], dtype=torch.float64)
    Rz = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(se3.quat_to_matrix(q), Rz, atol=1e-15)
    R = torch.cat(
        (
            se3.random_rotation(500, torch.Generator().manual_seed(5), dtype=torch.float64),
            se3.so3_exp(_rotation_vectors(torch.float64, n=0)),
        )
    )
    q = se3.matrix_to_quat(R)
    assert bool((q[:, 0] >= 0).all())
    assert torch.allclose(q.norm(dim=-1), torch.ones(len(q), dtype=torch.float64), atol=1e-14)
    assert float((se3.quat_to_matrix(q) - R).abs().max()) < 1e-13
    with pytest.raises(ValueError, match="non-zero"):
        se3.quat_to_matrix(torch.zeros(4))


def test_group_operations_and_broadcasting() -> None:
    g = torch.Generator().manual_seed(6)
    X = se3.make_pose(
        se3.random_rotation(5, g, dtype=torch.float64),
        torch.randn(5, 3, generator=g, dtype=torch.float64),
    )
    Y = se3.make_pose(
        se3.random_rotation(5, g, dtype=torch.float64),
        torch.randn(5, 3, generator=g, dtype=torch.float64),
    )
    eye = torch.eye(4, dtype=torch.float64).expand(5, 4, 4)
    assert torch.allclose(se3.compose(X, se3.inverse(X)), eye, atol=1e-14)
    assert torch.allclose(
        se3.inverse(se3.compose(X, Y)), se3.compose(se3.inverse(Y), se3.inverse(X)), atol=1e-14
    )
    p = torch.randn(5, 7, 3, generator=g, dtype=torch.float64)
    ph = torch.cat((p, torch.ones(5, 7, 1, dtype=torch.float64)), -1)
    assert torch.allclose(se3.apply(X, p), (ph @ X.mT)[..., :3], atol=1e-14)
    # one pose applied to a [N, 3] cloud, and a batch of poses to one cloud
    assert se3.apply(X[0], p[0]).shape == (7, 3)
    assert torch.allclose(se3.apply(X, p[0]), se3.apply(X, p[0].expand(5, 7, 3)), atol=1e-14)
    assert torch.allclose(se3.translation_distance(X, Y), (X[:, :3, 3] - Y[:, :3, 3]).norm(dim=-1))


def test_adjoint_conjugation_and_score_law() -> None:
    g = torch.Generator().manual_seed(7)
    X = se3.make_pose(
        se3.random_rotation(8, g, dtype=torch.float64),
        torch.randn(8, 3, generator=g, dtype=torch.float64),
    )
    xi = torch.randn(8, 6, generator=g, dtype=torch.float64)
    lhs = X @ se3.se3_exp(xi) @ se3.inverse(X)
    rhs = se3.se3_exp((se3.adjoint(X) @ xi[..., None])[..., 0])
    assert torch.allclose(lhs, rhs, atol=1e-13)
    # The covector law of DESIGN.md: Ad_X^{-T} s = (R s_ω + p × R s_v, R s_v)
    s = torch.randn(8, 6, generator=g, dtype=torch.float64)
    out = (torch.linalg.inv(se3.adjoint(X)).mT @ s[..., None])[..., 0]
    R, p = X[:, :3, :3], X[:, :3, 3]
    Rsv = (R @ s[:, 3:, None])[..., 0]
    assert torch.allclose(out[:, 3:], Rsv, atol=1e-13)
    assert torch.allclose(
        out[:, :3], (R @ s[:, :3, None])[..., 0] + torch.linalg.cross(p, Rsv), atol=1e-13
    )


def test_random_rotation_is_seeded_and_haar() -> None:
    a = se3.random_rotation(20000, torch.Generator().manual_seed(8), dtype=torch.float64)
    b = se3.random_rotation(20000, torch.Generator().manual_seed(8), dtype=torch.float64)
    assert torch.equal(a, b)
    se3.check_rotation(a)
    # Haar: E[R] = 0 and the angle has CDF (θ − sin θ)/π (median ≈ 2.3099 rad)
    assert float(a.mean(0).abs().max()) < 0.02
    theta = se3.rotation_angle(a)
    assert abs(float(theta.median()) - 2.30988) < 0.02
    assert se3.random_rotation(3, dtype=torch.float32).dtype == torch.float32


def test_rotation_distance_at_extremes() -> None:
    w = _rotation_vectors(torch.float64, n=200)
    R0 = se3.random_rotation(w.shape[0], torch.Generator().manual_seed(9), dtype=torch.float64)
    d = se3.rotation_distance(R0, R0 @ se3.so3_exp(w))
    assert float((d - w.norm(dim=-1)).abs().max()) < 1e-12


def test_exp_gradients_are_finite_at_zero() -> None:
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    p = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    se3.apply(se3.se3_exp(xi), p[None]).sum().backward()
    assert xi.grad is not None and bool(torch.isfinite(xi.grad).all())
    # d/dω (R p) at 0 is −hat(p), summed over rows; d/dv is the identity, summed
    expected = torch.cat(
        (
            torch.linalg.cross(p, torch.ones(3, dtype=torch.float64)),
            torch.ones(3, dtype=torch.float64),
        )
    )
    assert torch.allclose(xi.grad, expected, atol=1e-14)


def test_validators_reject_bad_input() -> None:
    R = se3.random_rotation(4, torch.Generator().manual_seed(10), dtype=torch.float64)
    se3.check_rotation(R)
    with pytest.raises(ValueError, match="orthonormal"):
        se3.check_rotation(R * 1.01)
    with pytest.raises(ValueError, match="proper rotation"):
        se3.check_rotation(-R)
    bad = R.clone()
    bad[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        se3.check_rotation(bad)
    X = se3.make_pose(R, torch.zeros(4, 3, dtype=torch.float64))
    se3.check_pose(X)
    Xn = X.clone()
    Xn[2, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        se3.check_pose(Xn)
    Xr = X.clone()
    Xr[0, 3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        se3.check_pose(Xr)
    with pytest.raises(ValueError, match=r"\[\.\.\., 4, 4\]"):
        se3.check_pose(torch.eye(3))
    # float32 tolerance accepts float32 rounding
    se3.check_pose(se3.se3_exp(torch.randn(100, 6, generator=torch.Generator().manual_seed(0))))


def test_log_gradients_are_finite_at_zero_and_pi() -> None:
    for angle in (0.0, 1e-8, 1.0, math.pi - 1e-9, math.pi):
        R = se3.so3_exp(torch.tensor([0.0, angle, 0.0], dtype=torch.float64)).requires_grad_(True)
        X = se3.make_pose(R, torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64))
        se3.se3_log(X).sum().backward()
        assert R.grad is not None and bool(torch.isfinite(R.grad).all()), angle
    for dtype in DTYPES:  # exactly π (quaternion w = 0) and exactly the identity
        for diag in ((1.0, -1.0, -1.0), (1.0, 1.0, 1.0)):
            R = torch.diag(torch.tensor(diag, dtype=dtype)).requires_grad_(True)
            w = se3.so3_log(R)
            assert abs(float(w.detach().norm()) - (math.pi if diag[1] < 0 else 0.0)) < 1e-6
            w.sum().backward()
            assert bool(torch.isfinite(R.grad).all()), (dtype, diag)
