"""IGSO(3): density against an independent series, normalisation, switch, sampling (KS), score."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from manip_system.learning import igso3, se3

torch.set_num_threads(2)


def _series_density(w: np.ndarray, eps: float) -> np.ndarray:
    """Independent reference: the angle density from the raw character series (numpy)."""
    n_terms = int(math.sqrt(60 / eps)) + 5
    ls = np.arange(n_terms + 1)[:, None]
    chi = np.sin((ls + 0.5) * w) / np.sin(w / 2)
    f = ((2 * ls + 1) * np.exp(-ls * (ls + 1) * eps) * chi).sum(0)
    return (1 - np.cos(w)) / np.pi * f


@pytest.mark.parametrize("eps", [1e-3, 0.05, 0.3, 1.0, 3.0, 10.0])
def test_density_matches_raw_series(eps: float) -> None:
    w = np.linspace(1e-3, np.pi - 1e-9, 2001)
    ref = _series_density(w, eps)
    mine = igso3.angle_density(torch.tensor(w), eps).numpy()
    bulk = ref > 1e-6 * ref.max()  # the raw series loses relative precision in the far tail
    np.testing.assert_allclose(mine[bulk], ref[bulk], rtol=1e-8)


@pytest.mark.parametrize("eps", [1e-4, 1e-3, 0.05, 0.5, 1.0, 5.0, 10.0])
def test_angle_density_integrates_to_one(eps: float) -> None:
    def dens(x: float) -> float:
        return float(igso3.angle_density(torch.tensor(x, dtype=torch.float64), eps))

    total, _ = integrate.quad(
        dens, 0.0, math.pi, points=[math.sqrt(2 * eps)] if eps < 1 else None, limit=200
    )
    assert abs(total - 1.0) < 1e-9


def test_closed_form_and_series_agree_at_the_switch() -> None:
    w = torch.linspace(0.0, math.pi, 2001, dtype=torch.float64)
    for eps in (igso3.EPS_SWITCH, 0.5, 0.2):
        e = torch.tensor(eps, dtype=torch.float64)
        lf_c, d_c = igso3._closed_form(w, e)
        lf_s, d_s = igso3._series(w, e, l_max=60)
        assert float((lf_c - lf_s).abs().max()) < 1e-10, eps
        assert float((d_c - d_s).abs().max()) < 1e-10, eps
    # continuity of the public function across the switch
    lo = igso3.log_f(w, igso3.EPS_SWITCH)
    hi = igso3.log_f(w, igso3.EPS_SWITCH * (1 + 1e-12))
    assert float((lo - hi).abs().max()) < 1e-10


def test_small_eps_tail_is_finite_and_gaussian_like() -> None:
    # ε = 1e-4: log density at π is about −π²/(4ε); no overflow, no NaN
    w = torch.tensor([0.0, 1e-8, 0.01, 1.0, math.pi], dtype=torch.float64)
    lf = igso3.log_f(w, 1e-4)
    assert bool(torch.isfinite(lf).all())
    expected = 1e-4 / 4 + math.log(math.sqrt(math.pi) / 2) - 1.5 * math.log(1e-4) + math.log(2)
    assert abs(float(lf[0]) - expected) < 1e-12
    assert abs(float(lf[-1]) - float(lf[0]) + math.pi**2 / 4e-4) < 10  # −ω²/(4ε) dominates
    # near-uniform at ε = 10: f ≈ 1 everywhere
    assert (
        float(igso3.log_f(torch.linspace(0, math.pi, 50, dtype=torch.float64), 10.0).abs().max())
        < 1e-7
    )


def _reference_cdf(eps: float):
    grid = np.linspace(0.0, min(np.pi, 20 * math.sqrt(2 * eps)), 50001)
    dens = np.concatenate(([0.0], _series_density(grid[1:], eps)))
    cdf = integrate.cumulative_trapezoid(dens, grid, initial=0.0)
    cdf /= cdf[-1]
    return lambda x: np.interp(x, grid, cdf)


@pytest.mark.parametrize("eps", [1e-3, 0.05, 0.5, 5.0])
def test_samples_match_angle_law_ks(eps: float) -> None:
    g = torch.Generator().manual_seed(1234)
    R = igso3.sample(eps, 20000, generator=g, dtype=torch.float64)
    assert R.shape == (20000, 3, 3)
    se3.check_rotation(R)
    theta = se3.rotation_angle(R).numpy()
    res = stats.kstest(theta, _reference_cdf(eps))
    assert res.pvalue > 0.01, res


def test_eps_10_is_uniform() -> None:
    g = torch.Generator().manual_seed(99)
    R = igso3.sample(10.0, 20000, generator=g, dtype=torch.float64)
    theta = se3.rotation_angle(R).numpy()
    assert stats.kstest(theta, lambda x: (x - np.sin(x)) / np.pi).pvalue > 0.01
    # the image of a fixed unit vector is uniform on the sphere: each coordinate ~ U[-1, 1]
    for axis in range(3):
        assert stats.kstest(R[:, axis, 2].numpy(), stats.uniform(-1, 2).cdf).pvalue > 0.01


def test_per_draw_eps_and_seeding() -> None:
    eps = torch.tensor([1e-4, 0.01, 0.3, 2.0, 10.0] * 400, dtype=torch.float64)
    a = igso3.sample(eps, 2000, generator=torch.Generator().manual_seed(3))
    b = igso3.sample(eps, 2000, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    theta = se3.rotation_angle(a.double()).reshape(400, 5)
    med = theta.median(0).values
    # small ε: angle ≈ Maxwell with σ² = 2ε, median ≈ 1.5382 σ
    assert abs(float(med[0]) / (1.5382 * math.sqrt(2e-4)) - 1) < 0.1
    assert abs(float(med[1]) / (1.5382 * math.sqrt(2e-2)) - 1) < 0.1
    assert float(med[4]) > 2.0  # near-uniform (Haar median ≈ 2.31)
    # a vector eps with one value equals the scalar path's law (same uniforms, tables agree)
    s = igso3.sample_angle(0.3, 1000, generator=torch.Generator().manual_seed(5))
    v = igso3.sample_angle(
        torch.full((1000,), 0.3, dtype=torch.float64),
        1000,
        generator=torch.Generator().manual_seed(5),
    )
    assert float((s - v).abs().max()) < 1e-12


def _random_rotations_with_extremes(n: int, eps: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(7)
    R = torch.cat(
        (
            igso3.sample(eps, n, g, dtype=torch.float64),
            se3.random_rotation(n, g, dtype=torch.float64),
        )
    )
    ax = torch.tensor([0.6, 0.0, 0.8], dtype=torch.float64)
    extra = torch.stack([ax * a for a in (1e-5, 0.05, 0.1, 1.0, math.pi - 1e-3)])
    return torch.cat((R, se3.so3_exp(extra)))


@pytest.mark.parametrize("eps", [1e-3, 0.05, 0.5, 1.0, 2.0, 8.0])
def test_score_matches_autograd_and_finite_differences(eps: float) -> None:
    R = _random_rotations_with_extremes(20, eps)
    s = igso3.score(R, eps)
    eta = torch.zeros(R.shape[0], 3, dtype=torch.float64, requires_grad=True)
    igso3.log_density(R @ se3.so3_exp(eta), eps).sum().backward()
    scale = 1.0 + s.abs()
    assert float(((eta.grad - s).abs() / scale).max()) < 1e-6
    h = 1e-6
    fd = torch.zeros_like(s)
    for i in range(3):
        d = torch.zeros(3, dtype=torch.float64)
        d[i] = h
        up = igso3.log_density(R @ se3.so3_exp(d), eps)
        dn = igso3.log_density(R @ se3.so3_exp(-d), eps)
        fd[:, i] = (up - dn) / (2 * h)
    assert float(((fd - s).abs() / scale).max()) < 1e-6


def test_score_points_back_to_identity_and_float32() -> None:
    w = torch.tensor([[0.3, 0.0, 0.0]], dtype=torch.float64)
    s = igso3.score(se3.so3_exp(w), 0.05)
    assert float(s[0, 0]) < 0 and float(s[0, 1:].abs().max()) < 1e-15
    # small ε: score ≈ −w/(2ε) (Gaussian with variance 2ε per axis)
    w_small = torch.tensor([[0.0, 1e-3, 0.0]], dtype=torch.float64)
    assert torch.allclose(igso3.score(se3.so3_exp(w_small), 1e-3), -w_small / 2e-3, rtol=1e-3)
    s32 = igso3.score(se3.so3_exp(w.float()), 0.05)
    assert s32.dtype == torch.float32 and torch.allclose(s32.double(), s, rtol=1e-5)
    assert float(igso3.score(torch.eye(3, dtype=torch.float64), 0.1).abs().max()) == 0.0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_eps_raises(bad: float) -> None:
    with pytest.raises(ValueError, match="eps"):
        igso3.sample(bad, 10)
    with pytest.raises(ValueError, match="eps"):
        igso3.log_density(torch.eye(3), bad)
    with pytest.raises(ValueError, match="eps"):
        igso3.sample(torch.tensor([0.1, bad]), 2)


def test_per_draw_tables_are_chunked_consistently(monkeypatch: pytest.MonkeyPatch) -> None:
    eps = torch.linspace(1e-3, 4.0, 300, dtype=torch.float64)[
        torch.randperm(300, generator=torch.Generator().manual_seed(0))
    ]
    whole = igso3.sample_angle(eps, 300, generator=torch.Generator().manual_seed(8))
    monkeypatch.setattr(igso3, "_TABLE_CHUNK", 7)
    chunked = igso3.sample_angle(eps, 300, generator=torch.Generator().manual_seed(8))
    assert torch.equal(whole, chunked)
    # each draw comes from its own ε's table: compare with the one-table path on the same uniform
    u = torch.rand(300, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    for i in (0, 123, 299):
        grid, cdf = igso3._tables(eps[i : i + 1])
        assert (
            abs(float(igso3._invert(grid, cdf, u[i : i + 1, None])[0, 0]) - float(whole[i])) < 1e-14
        )
