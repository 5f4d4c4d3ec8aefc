"""Forward diffusion: score targets (finite differences), bi-equivariance, reference points (χ²),
configs and bad input; time schedules."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import stats

from manip_system.core.config import ConfigError, load_dataclass
from manip_system.learning import diffusion as dif
from manip_system.learning import se3
from manip_system.learning.schedules import (
    SamplerStage,
    TrainTimeConfig,
    sample_train_times,
    sampler_schedule,
    sampler_times,
)

torch.set_num_threads(2)
F64 = torch.float64


def _pose(g: torch.Generator, dtype: torch.dtype = F64, scale: float = 0.5) -> torch.Tensor:
    R = se3.random_rotation(1, g, dtype=dtype)[0]
    return se3.make_pose(R, scale * torch.randn(3, generator=g, dtype=dtype))


def _demo(
    seed: int = 0, dtype: torch.dtype = F64
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A target pose, a scene (part of it touching the grasp cloud at X₀, part far away) and a grasp
    cloud, as in a pick: returns (X_WG0 [4,4], scene_W [600,3], grasp_G [120,3])."""
    g = torch.Generator().manual_seed(seed)
    X0 = _pose(g, dtype)
    grasp = 0.05 * torch.randn(120, 3, generator=g, dtype=dtype)
    near_G = grasp[:40] + 0.02 * torch.randn(40, 3, generator=g, dtype=dtype)
    near_G = near_G.repeat(5, 1) + 0.01 * torch.randn(200, 3, generator=g, dtype=dtype)
    far_G = 0.5 + 0.3 * torch.rand(400, 3, generator=g, dtype=dtype)
    scene = se3.apply(X0, torch.cat((near_G, far_G)))
    return X0, scene, grasp


def _times(dtype: torch.dtype = F64) -> torch.Tensor:
    return torch.tensor([1e-3, 0.01, 0.05, 0.1, 0.3, 0.6, 1.0, 1.0], dtype=dtype)


# ---------------------------------------------------------------------------------------- configs


def test_config_defaults_and_validation() -> None:
    cfg = dif.DiffusionConfig()
    t = torch.tensor([0.0016, 1.0], dtype=F64)
    assert torch.allclose(cfg.kernel.eps(t), 2.5**2 * t / 2)
    assert torch.allclose(cfg.kernel.sigma(t), torch.tensor([0.15 * 0.04, 0.15], dtype=F64))
    assert 0.02 <= cfg.contact_radius <= 0.05
    with pytest.raises(ValueError, match="rotation_scale"):
        dif.KernelConfig(rotation_scale=0.0)
    with pytest.raises(ValueError, match="translation_scale"):
        dif.KernelConfig(translation_scale=float("nan"))
    with pytest.raises(ValueError, match="contact_radius"):
        dif.DiffusionConfig(contact_radius=-0.01)
    loaded = load_dataclass(
        dif.DiffusionConfig, {"kernel": {"translation_scale": 0.1}, "contact_radius": 0.04}
    )
    assert loaded.kernel.translation_scale == 0.1 and loaded.kernel.rotation_scale == 2.5
    with pytest.raises(ConfigError, match="radius_m"):
        load_dataclass(dif.DiffusionConfig, {"radius_m": 0.04})
    with pytest.raises(AttributeError):
        cfg.contact_radius = 0.1  # type: ignore[misc]


# ------------------------------------------------------------------------------------ the kernel


@pytest.mark.parametrize("seed", [0, 1])
def test_targets_are_the_gradient_of_the_log_kernel_density(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    kernel = dif.KernelConfig()
    t = _times()
    X0 = _pose(g)
    x_ref = 0.1 * torch.randn(t.shape[0], 3, generator=g, dtype=F64)
    dR, dx = dif.draw_noise(t, kernel, g)
    X, s_omega, s_v = dif.apply_noise(X0, x_ref, dR, dx, t, kernel)
    s = torch.cat((s_omega, s_v), -1)
    h = 1e-6
    fd = torch.zeros_like(s)
    for i in range(6):
        xi = torch.zeros(6, dtype=F64)
        xi[i] = h
        up = dif.log_kernel_density(X @ se3.se3_exp(xi), X0, x_ref, t, kernel)
        dn = dif.log_kernel_density(X @ se3.se3_exp(-xi), X0, x_ref, t, kernel)
        fd[:, i] = (up - dn) / (2 * h)
    rel = (fd - s).abs() / (1 + s.abs())
    assert float(rel.max()) < 1e-6
    # the same, by autograd through exp
    xi = torch.zeros(t.shape[0], 6, dtype=F64, requires_grad=True)
    dif.log_kernel_density(X @ se3.se3_exp(xi), X0, x_ref, t, kernel).sum().backward()
    assert float(((xi.grad - s).abs() / (1 + s.abs())).max()) < 1e-8


def test_noise_statistics_and_score_mean() -> None:
    g = torch.Generator().manual_seed(5)
    kernel = dif.KernelConfig()
    t = torch.full((20000,), 0.2, dtype=F64)
    dR, dx = dif.draw_noise(t, kernel, g)
    sigma = 0.15 * math.sqrt(0.2)
    assert abs(float(dx.std(0).mean()) / sigma - 1) < 0.02
    x_ref = torch.tensor([0.05, -0.02, 0.1], dtype=F64).expand(20000, 3)
    _, s_omega, s_v = dif.apply_noise(torch.eye(4, dtype=F64), x_ref, dR, dx, t, kernel)
    # E[score] = 0 under the kernel; E[s_v s_vᵀ] = I/σ² (Fisher information of the Gaussian)
    assert float(s_v.mean(0).abs().max()) < 4 / sigma / math.sqrt(20000)
    assert abs(float((s_v * s_v).mean()) * sigma**2 - 1) < 0.03
    assert float(s_omega.mean(0).abs().max()) < 4 * float(s_omega.std(0).max()) / math.sqrt(20000)


def test_reference_point_moves_the_rotation_centre() -> None:
    """With δx = 0 the point x_ref of the gripper stays where it is: X·x_ref = X₀·x_ref."""
    g = torch.Generator().manual_seed(6)
    kernel = dif.KernelConfig()
    t = torch.full((50,), 0.5, dtype=F64)
    X0 = _pose(g)
    x_ref = 0.1 * torch.randn(50, 3, generator=g, dtype=F64)
    dR, _ = dif.draw_noise(t, kernel, g)
    X, _, _ = dif.apply_noise(X0, x_ref, dR, torch.zeros(50, 3, dtype=F64), t, kernel)
    moved = se3.apply(X, x_ref[:, None])[:, 0]
    assert torch.allclose(moved, se3.apply(X0, x_ref), atol=1e-14)


# ------------------------------------------------------------------------------ bi-equivariance


@pytest.mark.parametrize(("dtype", "tol"), [(F64, 1e-10), (torch.float32, 1e-3)])
def test_left_invariance(dtype: torch.dtype, tol: float) -> None:
    X0, scene, grasp = _demo(0, dtype)
    dX = _pose(torch.Generator().manual_seed(11), dtype, scale=2.0)
    t = _times(dtype)
    a = dif.corrupt(X0, scene, grasp, t, generator=torch.Generator().manual_seed(3))
    b = dif.corrupt(
        dX @ X0, se3.apply(dX, scene), grasp, t, generator=torch.Generator().manual_seed(3)
    )
    assert a.in_contact and b.in_contact
    assert torch.equal(a.ref_index, b.ref_index)
    assert float((b.X - dX @ a.X).abs().max()) < tol
    scale = 1 + a.s_v.abs()
    assert float(((b.s_v - a.s_v).abs() / scale).max()) < tol
    assert float(((b.s_omega - a.s_omega).abs() / (1 + a.s_omega.abs())).max()) < tol


@pytest.mark.parametrize(("dtype", "tol"), [(F64, 1e-10), (torch.float32, 1e-3)])
def test_right_equivariance(dtype: torch.dtype, tol: float) -> None:
    X0, scene, grasp = _demo(1, dtype)
    D = _pose(torch.Generator().manual_seed(12), dtype, scale=0.3)
    R, p = D[:3, :3], D[:3, 3]
    X0r, grasp_r = X0 @ se3.inverse(D), se3.apply(D, grasp)
    cfg = dif.DiffusionConfig()
    counts = dif.contact_counts(X0, scene, grasp, cfg.contact_radius)
    assert torch.equal(counts, dif.contact_counts(X0r, scene, grasp_r, cfg.contact_radius))
    t = _times(dtype)
    g = torch.Generator().manual_seed(4)
    idx, x_ref, _ = dif.sample_reference_points(counts, grasp, t.shape[0], g)
    dR, dx = dif.draw_noise(t, cfg.kernel, g)
    X, s_omega, s_v = dif.apply_noise(X0, x_ref, dR, dx, t, cfg.kernel)
    # the same draws seen from the moved grasp frame
    Xr, s_omega_r, s_v_r = dif.apply_noise(X0r, grasp_r[idx], R @ dR @ R.T, dx @ R.T, t, cfg.kernel)
    assert float((Xr - X @ se3.inverse(D)).abs().max()) < tol
    Rs_v = s_v @ R.T
    assert float(((s_v_r - Rs_v).abs() / (1 + Rs_v.abs())).max()) < tol
    expected = s_omega @ R.T + torch.linalg.cross(p.expand_as(Rs_v), Rs_v, dim=-1)
    assert float(((s_omega_r - expected).abs() / (1 + expected.abs())).max()) < tol
    # corrupt() itself draws the same reference points for the moved inputs
    a = dif.corrupt(X0, scene, grasp, t, cfg, torch.Generator().manual_seed(4))
    b = dif.corrupt(X0r, scene, grasp_r, t, cfg, torch.Generator().manual_seed(4))
    assert torch.equal(a.ref_index, idx) and torch.equal(b.ref_index, idx)
    assert (
        torch.allclose(a.X, X) and torch.allclose(a.s_v, s_v) and torch.allclose(a.s_omega, s_omega)
    )
    # and the kernel density is right-invariant
    lp = dif.log_kernel_density(X.double(), X0.double(), x_ref.double(), t.double(), cfg.kernel)
    lpr = dif.log_kernel_density(
        Xr.double(), X0r.double(), grasp_r[idx].double(), t.double(), cfg.kernel
    )
    assert float(((lp - lpr).abs() / (1 + lp.abs())).max()) < tol


# ---------------------------------------------------------------------------- reference points


def _line_demo(
    counts: list[int], shift: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(21)
    X0 = _pose(g)
    grasp = torch.zeros(len(counts), 3, dtype=F64)
    grasp[:, 0] = 0.2 * torch.arange(len(counts), dtype=F64)
    pts = []
    for j, c in enumerate(counts):
        if c:
            d = torch.randn(c, 3, generator=g, dtype=F64)
            d = 0.01 * d / d.norm(dim=-1, keepdim=True) * torch.rand(c, 1, generator=g, dtype=F64)
            pts.append(grasp[j] + d)
    scene_G = torch.cat(pts) + shift
    return X0, se3.apply(X0, scene_G), grasp


def test_contact_counts_and_chunking() -> None:
    counts = [0, 5, 10, 0, 20, 1, 3, 0, 0, 8]
    X0, scene, grasp = _line_demo(counts)
    got = dif.contact_counts(X0, scene, grasp, radius=0.03)
    assert got.tolist() == counts
    X0, scene, grasp = _demo(2)
    full = dif.contact_counts(X0, scene, grasp, 0.03)
    chunked = dif.contact_counts(X0, scene, grasp, 0.03, chunk=257)
    brute = ((grasp[:, None] - se3.apply(se3.inverse(X0), scene)[None]).norm(dim=-1) <= 0.03).sum(
        -1
    )
    assert torch.equal(full, brute) and torch.equal(chunked, brute) and int(full.sum()) > 0


def test_reference_points_follow_contact_counts_chi2() -> None:
    counts = [0, 5, 10, 0, 20, 1, 3, 0, 0, 8]
    X0, scene, grasp = _line_demo(counts)
    c = dif.contact_counts(X0, scene, grasp, 0.03)
    idx, x_ref, in_contact = dif.sample_reference_points(
        c, grasp, 20000, torch.Generator().manual_seed(0)
    )
    assert in_contact
    assert torch.equal(x_ref, grasp[idx])
    hist = np.bincount(idx.numpy(), minlength=len(counts))
    nz = np.array(counts) > 0
    assert hist[~nz].sum() == 0  # never a point without contact
    expected = np.array(counts, dtype=float)[nz] / sum(counts) * 20000
    assert stats.chisquare(hist[nz], expected).pvalue > 0.01
    # a visibly wrong law is rejected by the same test
    assert stats.chisquare(hist[nz], np.full(nz.sum(), 20000 / nz.sum())).pvalue < 1e-6


def test_reference_points_uniform_fallback() -> None:
    X0, scene, grasp = _line_demo([3, 4, 5, 6, 7, 8], shift=10.0)  # every scene point far away
    c = dif.contact_counts(X0, scene, grasp, 0.03)
    assert int(c.sum()) == 0
    idx, _, in_contact = dif.sample_reference_points(
        c, grasp, 12000, torch.Generator().manual_seed(1)
    )
    assert not in_contact
    hist = np.bincount(idx.numpy(), minlength=6)
    assert stats.chisquare(hist).pvalue > 0.01
    batch = dif.corrupt(
        X0, scene, grasp, torch.tensor([0.5], dtype=F64), generator=torch.Generator().manual_seed(0)
    )
    assert not batch.in_contact


# --------------------------------------------------------------------------------- the batch API


def test_corrupt_batch_shapes_seeding_and_loss() -> None:
    X0, scene, grasp = _demo(3, torch.float32)
    t = sample_train_times(TrainTimeConfig(), torch.Generator().manual_seed(0))
    a = dif.corrupt(X0, scene, grasp, t, generator=torch.Generator().manual_seed(9))
    b = dif.corrupt(X0, scene, grasp, t, generator=torch.Generator().manual_seed(9))
    assert a.X.shape == (20, 4, 4) and a.s_omega.shape == (20, 3) and a.s_v.shape == (20, 3)
    assert a.X.dtype == torch.float32 and a.s_v.dtype == torch.float32
    assert torch.equal(a.X, b.X) and torch.equal(a.s_v, b.s_v) and torch.equal(a.s_omega, b.s_omega)
    counts = dif.contact_counts(X0, scene, grasp, dif.DiffusionConfig().contact_radius)
    c = dif.corrupt(X0, scene, grasp, t, generator=torch.Generator().manual_seed(9), counts=counts)
    assert torch.equal(a.X, c.X) and torch.equal(a.ref_index, c.ref_index)
    with pytest.raises(ValueError, match="counts must have shape"):
        dif.corrupt(X0, scene, grasp, t, counts=counts[:5])
    se3.check_pose(a.X)
    assert torch.allclose(a.loss_weight, t.sqrt()) and torch.equal(a.t, t)
    # the noise grows with t: translation error scales like 0.15 √t
    err = se3.translation_distance(a.X, X0.expand_as(a.X))
    assert float(err[:10].mean()) > float(err[10:].mean())
    zero = a.loss(a.s_omega, a.s_v)
    assert float(zero) == 0.0
    pred_v = (a.s_v + 1.0).requires_grad_(True)
    loss = a.loss(a.s_omega, pred_v, length_unit=1.0)
    assert abs(float(loss.detach()) - float(3 * t.mean())) < 1e-5  # mean_b t_b · |1|²·3
    loss.backward()
    assert torch.allclose(pred_v.grad, (2 * t / 20)[:, None].expand(20, 3), atol=1e-7)
    assert a.loss_length_unit == 0.01
    assert abs(float(a.loss(a.s_omega, a.s_v + 1.0)) - float(3e-4 * t.mean())) < 1e-8  # (1 · 0.01)²
    with pytest.raises(ValueError, match="shapes"):
        a.loss(a.s_omega[:3], a.s_v)


def test_bad_inputs_raise() -> None:
    X0, scene, grasp = _demo(4)
    t = torch.tensor([0.1, 0.5], dtype=F64)
    bad = X0.clone()
    bad[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="orthonormal"):
        dif.corrupt(bad, scene, grasp, t)
    nan = X0.clone()
    nan[0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        dif.corrupt(nan, scene, grasp, t)
    with pytest.raises(ValueError, match="grasp_xyz_G is empty"):
        dif.corrupt(X0, scene, grasp[:0], t)
    with pytest.raises(ValueError, match="scene_xyz_W is empty"):
        dif.corrupt(X0, scene[:0], grasp, t)
    cloud = scene.clone()
    cloud[3, 1] = float("inf")
    with pytest.raises(ValueError, match="NaN or infinite"):
        dif.corrupt(X0, cloud, grasp, t)
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        dif.corrupt(X0, scene[:, :2], grasp, t)
    for bad_t in ([0.1, 0.0], [-0.2], [float("nan")]):
        with pytest.raises(ValueError, match="> 0"):
            dif.corrupt(X0, scene, grasp, torch.tensor(bad_t, dtype=F64))
    with pytest.raises(ValueError, match="must be >= 1"):
        dif.sample_reference_points(torch.ones(3, dtype=torch.int64), grasp[:3], 0)


# ------------------------------------------------------------------------------------ schedules


def test_train_times_over_intervals() -> None:
    cfg = TrainTimeConfig()
    assert cfg.batch_size == 20
    t = sample_train_times(cfg, torch.Generator().manual_seed(0), dtype=F64)
    assert torch.equal(t, sample_train_times(cfg, torch.Generator().manual_seed(0), dtype=F64))
    assert bool(((t[:10] >= 0.15) & (t[:10] <= 1.0)).all())
    assert bool(((t[10:] >= 0.05) & (t[10:] <= 0.15)).all())
    big = TrainTimeConfig(intervals=((0.01, 1.0),), samples_per_interval=5000)
    u = sample_train_times(big, torch.Generator().manual_seed(1), dtype=F64).numpy()
    assert stats.kstest(u, stats.uniform(0.01, 0.99).cdf).pvalue > 0.01
    logu = TrainTimeConfig(
        intervals=((0.01, 1.0),), samples_per_interval=5000, distribution="log_uniform"
    )
    v = sample_train_times(logu, torch.Generator().manual_seed(1), dtype=F64).numpy()
    assert stats.kstest(np.log(v), stats.uniform(math.log(0.01), -math.log(0.01)).cdf).pvalue > 0.01
    with pytest.raises(ValueError, match=r"intervals\[1\]"):
        TrainTimeConfig(intervals=((0.1, 1.0), (0.2, 0.1)))
    with pytest.raises(ValueError, match=r"intervals\[0\]\[0\]"):
        TrainTimeConfig(intervals=((0.0, 1.0),))
    with pytest.raises(ValueError, match="samples_per_interval"):
        TrainTimeConfig(samples_per_interval=0)
    loaded = load_dataclass(TrainTimeConfig, {"intervals": [[0.03, 0.1], [0.003, 0.03]]})
    assert loaded.intervals == ((0.03, 0.1), (0.003, 0.03))


def test_sampler_schedule_decreasing() -> None:
    geo = sampler_times(SamplerStage(t_start=1.0, t_end=0.01, n_steps=500))
    assert geo.shape == (500,) and float(geo[0]) == 1.0 and float(geo[-1]) == 0.01
    assert bool((geo[1:] < geo[:-1]).all())
    ratio = geo[1:] / geo[:-1]
    assert float((ratio - ratio[0]).abs().max()) < 1e-12
    lin = sampler_times(SamplerStage(t_start=0.5, t_end=0.1, n_steps=5, spacing="linear"))
    assert torch.allclose(lin, torch.tensor([0.5, 0.4, 0.3, 0.2, 0.1], dtype=F64))
    stages = sampler_schedule([SamplerStage(1.0, 0.1, 300), SamplerStage(0.1, 0.01, 200)])
    assert [s.shape[0] for s in stages] == [300, 200] and float(stages[1][0]) <= float(
        stages[0][-1]
    )
    with pytest.raises(ValueError, match="above the end"):
        sampler_schedule([SamplerStage(1.0, 0.1, 10), SamplerStage(0.5, 0.01, 10)])
    with pytest.raises(ValueError, match="t_end < t_start"):
        SamplerStage(t_start=0.1, t_end=0.2)
    with pytest.raises(ValueError, match="n_steps"):
        SamplerStage(n_steps=1)
