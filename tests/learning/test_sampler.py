"""Annealed Langevin sampling on SE(3) and the ranking, checked against an exact (analytic) score."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from manip_system.learning import se3
from manip_system.learning.dataset import synthetic_demo
from manip_system.learning.diffusion import KernelConfig
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.sampler import (
    FAST,
    AnalyticScore,
    SamplerConfig,
    accuracy,
    compare_samplers,
    contact_gaps,
    langevin,
    rank,
    sample_poses,
    score_residual,
    turned_over,
)
from manip_system.learning.schedules import SamplerStage

torch.set_num_threads(1)
KERNEL = KernelConfig()


@pytest.fixture(scope="module")
def setup() -> tuple[PointCloud, PointCloud, torch.Tensor]:
    demo = synthetic_demo(0, n_scene=300, n_grasp=60)
    scene = PointCloud.from_numpy(demo.pick.scene, dtype=torch.float64)
    grasp = PointCloud.from_numpy(demo.pick.grasp, dtype=torch.float64)
    X0 = torch.tensor(demo.pick.X_WG)
    flip = torch.eye(4, dtype=torch.float64)
    flip[:3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # the same grasp, yawed by π
    other = X0.clone()
    other[:3, 3] += torch.tensor([0.05, -0.03, 0.0])
    return scene, grasp, torch.stack([X0, other @ flip])


def test_fast_sampler_concentrates_on_the_modes(setup) -> None:
    scene, grasp, modes = setup
    model = AnalyticScore(scene.xyz, modes, kernel=KERNEL)
    X, scores, info = sample_poses(model, scene, grasp, 32, FAST, KERNEL, seed=0)
    assert X.shape == (32, 4, 4) and X.dtype == np.float64
    hit = accuracy(X, modes.numpy(), translation=0.005, rotation_deg=2.0)
    assert hit.mean() >= 0.9  # nearly every particle ends within 5 mm / 2° of a mode
    assert info["distinct"] >= 2 and info["num_evaluations"] == 49
    top2 = torch.as_tensor(X[:2])
    assert (
        accuracy(top2[:1].numpy(), modes[:1].numpy())[0]
        != accuracy(top2[1:].numpy(), modes[:1].numpy())[0]
    )
    assert np.all(np.diff(scores) <= 0) and scores[0] > 0.2  # one mode holds ~half the samples
    assert np.allclose(X[:, :3, :3] @ np.swapaxes(X[:, :3, :3], 1, 2), np.eye(3), atol=1e-9)
    X_again, scores_again, _ = sample_poses(model, scene, grasp, 32, FAST, KERNEL, seed=0)
    assert np.array_equal(X, X_again) and np.array_equal(scores, scores_again)


@pytest.mark.parametrize("method", ["langevin", "ode"])
def test_other_methods_concentrate_on_the_modes(setup, method: str) -> None:
    scene, grasp, modes = setup
    model = AnalyticScore(scene.xyz, modes, kernel=KERNEL)
    cfg = SamplerConfig(method=method, num_particles=24)
    X, _, info = sample_poses(model, scene, grasp, 24, cfg, KERNEL, seed=1)
    assert accuracy(X, modes.numpy(), translation=0.005, rotation_deg=2.0).mean() >= 0.9
    assert info["distinct"] >= 2 and info["num_evaluations"] == (50 if method == "langevin" else 49)


def test_langevin_stationary_spread_matches_the_target(setup) -> None:
    """At a fixed time the chain samples the target: drift a·s and noise √(2a) are balanced in
    rotation (a = λ·2ε(t)) and in translation (a = λ·σ(t)²); a wrong factor in either shows."""
    scene, grasp, modes = setup
    model = AnalyticScore(scene.xyz, modes[:1], kernel=KERNEL)
    t = 0.005
    stage = SamplerStage(t_start=t * 1.001, t_end=t, n_steps=300, spacing="linear")
    cfg = SamplerConfig(
        stages=(stage,), method="langevin", step_scale=0.05, final_steps=0, num_particles=300
    )
    enc = model.encode_scene(scene)
    X, _, _ = langevin(
        model, enc, None, modes[:1].expand(300, 4, 4), cfg, KERNEL, torch.Generator().manual_seed(1)
    )
    d = X[:, :3, 3] - modes[0, :3, 3]
    s_p = math.sqrt(model.trans_std**2 + float(KERNEL.sigma(torch.tensor(t))) ** 2)
    s_r = math.sqrt(model.rot_std**2 + 2 * float(KERNEL.eps(torch.tensor(t))))
    spread = d.std(0).numpy() / s_p
    assert spread == pytest.approx([1.0] * 3, rel=0.15) and spread.mean() == pytest.approx(
        1.0, rel=0.07
    )
    theta = se3.rotation_distance(modes[0, :3, :3], X[:, :3, :3])
    assert float(torch.sqrt((theta**2).mean())) == pytest.approx(math.sqrt(3) * s_r, rel=0.07)


def test_fast_agrees_with_a_longer_schedule(setup) -> None:
    scene, grasp, modes = setup
    model = AnalyticScore(scene.xyz, modes, kernel=KERNEL)
    longer = SamplerConfig(
        stages=(SamplerStage(1.0, 0.01, 200),), method="langevin", step_scale=0.2, final_steps=20
    )
    report = compare_samplers(
        model, scene, grasp, KERNEL, full=longer, k=10, seed=3, targets=modes.numpy()
    )
    assert report["fast"]["top1_hit"] and report["full"]["top1_hit"]
    assert report["fast"]["topk_hit_fraction"] >= 0.9 and report["full"]["topk_hit_fraction"] >= 0.9
    assert report["fast_top1_in_full"]
    assert report["full"]["num_evaluations"] == 220 and report["fast"]["num_evaluations"] == 49


def _cluster(
    center: torch.Tensor, n: int, g: torch.Generator, spread: float = 0.002
) -> torch.Tensor:
    xi = torch.randn(n, 6, generator=g, dtype=torch.float64) * spread
    return center @ se3.se3_exp(xi)


def _three_clusters() -> tuple[torch.Tensor, list[torch.Tensor]]:
    """10 samples: clusters of 3, 6 and 1 around random poses."""
    g = torch.Generator().manual_seed(0)
    centers = [
        se3.make_pose(
            se3.random_rotation(1, g, torch.float64)[0],
            torch.rand(3, generator=g, dtype=torch.float64),
        )
        for _ in range(3)
    ]
    X = torch.cat(
        [_cluster(centers[0], 3, g), _cluster(centers[1], 6, g), _cluster(centers[2], 1, g)]
    )
    return X, centers


def test_rank_orders_by_density_and_one_per_mode() -> None:
    X, centers = _three_clusters()
    zero = torch.zeros(10, dtype=torch.float64)
    cfg = SamplerConfig()
    idx, scores, info = rank(X, zero, 5, cfg)
    assert info["distinct"] == 3
    chosen = X[idx]
    for i, c in enumerate([centers[1], centers[0], centers[2]]):  # 6, 3 then 1 members
        assert accuracy(chosen[i : i + 1].numpy(), c[None].numpy(), 0.02, 3.0)[0]
    # zero residuals: every sample earns the full bonus w·c, normalised by 1 + w·c
    wc = cfg.residual_weight * cfg.residual_cap
    expected = [(f + wc) / (1 + wc) for f in (0.6, 0.3, 0.1)]
    assert scores.tolist()[:3] == pytest.approx(expected)
    assert bool((scores[3:] < 0).all()) and bool((scores[:-1] >= scores[1:]).all())
    # within a cluster, the sample with the smallest residual represents it
    res = torch.ones(10, dtype=torch.float64)
    res[3:9] = torch.arange(6, dtype=torch.float64) + 1
    res[3] = 0.0
    idx, _, _ = rank(X, res, 1, cfg)
    assert int(idx[0]) == 3
    with pytest.raises(ValueError, match="k must be in"):
        rank(X, zero, 11, cfg)
    with pytest.raises(ValueError, match="residual must be"):
        rank(X, zero[:9], 5, cfg)
    # samples off the scene (contact gap above the limit) rank after every sample within it,
    # even the densest cluster; scores stay non-increasing
    gaps = torch.full((10,), 0.02, dtype=torch.float64)
    gaps[3:9] = 0.5  # the 6-cluster floats off the scene
    idx, scores, info = rank(X, zero, 10, cfg, gaps)
    assert set(idx[:4].tolist()) == {0, 1, 2, 9} and set(idx[4:].tolist()) == set(range(3, 9))
    assert bool((scores[:-1] >= scores[1:]).all()) and bool((scores[4:] < -1).all())
    assert info["within_contact_gap"] == 4


def test_rank_residual_bonus_outweighs_a_small_density_lead() -> None:
    """A cluster one sample larger but sitting off a mode (large residual) ranks below a cluster
    at a mode; a much denser cluster still wins, and weight 0 ranks by density alone."""
    X, _ = _three_clusters()  # clusters: 0-2 (3 samples), 3-8 (6), 9 (1)
    res = torch.ones(10, dtype=torch.float64)
    res[0:3] = 10.0  # the 3-cluster: residual above the cap
    res[9] = 0.0  # the single sample: at a mode
    cfg = SamplerConfig()
    idx, scores, _ = rank(X, res, 3, cfg)
    # ρ = r / median = r: the 6-cluster earns w·(c - 1), the 3-cluster nothing, the single w·c
    assert int(idx[0]) in range(3, 9)
    assert int(idx[1]) == 9 and int(idx[2]) in range(3)
    w, c = cfg.residual_weight, cfg.residual_cap
    assert scores.tolist() == pytest.approx(
        [(0.6 + w * (c - 1)) / (1 + w * c), (0.1 + w * c) / (1 + w * c), 0.3 / (1 + w * c)]
    )
    idx, _, _ = rank(X, res, 3, SamplerConfig(residual_weight=0.0))
    assert int(idx[1]) in range(3) and int(idx[2]) == 9


def test_score_residual_weights_rotation_and_translation_by_the_kernel() -> None:
    s_w = torch.tensor([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    s_v = torch.tensor([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]], dtype=torch.float64)
    t = torch.tensor(0.01, dtype=torch.float64)
    r = score_residual(s_w, s_v, 0.01, KERNEL)
    expected = [5.0 * math.sqrt(2 * float(KERNEL.eps(t))), 2.0 * float(KERNEL.sigma(t))]
    assert r.tolist() == pytest.approx(expected, rel=1e-12)


def test_contact_gaps() -> None:
    scene = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    grasp = torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, 0.3]], dtype=torch.float64)
    X = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    X[1, :3, 3] = torch.tensor([1.0, 0.0, 0.5], dtype=torch.float64)
    X[2, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))  # flip z
    X[2, :3, 3] = torch.tensor([0.0, 0.0, 0.12], dtype=torch.float64)
    assert contact_gaps(X, scene, grasp).tolist() == pytest.approx([0.1, 0.6, 0.02])


def test_sampler_config_validation() -> None:
    with pytest.raises(ValueError, match="SamplerConfig.step_scale"):
        SamplerConfig(step_scale=0.0)
    with pytest.raises(ValueError, match="SamplerConfig.num_particles"):
        SamplerConfig(num_particles=0)
    with pytest.raises(ValueError, match="SamplerConfig.stages"):
        SamplerConfig(stages=())
    with pytest.raises(ValueError, match="SamplerConfig.cluster_translation"):
        SamplerConfig(cluster_translation=-0.01)
    with pytest.raises(ValueError, match="SamplerConfig.max_contact_gap"):
        SamplerConfig(max_contact_gap=-0.01)
    assert SamplerConfig(max_contact_gap=0.0).max_contact_gap == 0.0  # 0 disables
    assert FAST.num_evaluations == 49 and FAST.t_end == 0.01 and FAST == SamplerConfig()
    with pytest.raises(ValueError, match="SamplerConfig.method"):
        SamplerConfig(method="euler")


class _KernelAbout:
    """Exact score of the training kernel about one reference point x_ref of G (a single mode X0):
    the target that the sampler's preconditioning must match."""

    dtype = torch.float64
    device = torch.device("cpu")

    def __init__(self, X0: torch.Tensor, x_ref: torch.Tensor) -> None:
        self.X0, self.x_ref = X0, x_ref

    def encode_scene(self, scene: PointCloud) -> None:
        return None

    def encode_grasp(self, grasp: PointCloud) -> None:
        return None

    def score(self, X, t, encoding, grasp):
        from manip_system.learning.diffusion import kernel_score

        dX = se3.inverse(self.X0) @ X
        dR = dX[:, :3, :3]
        x_ref = self.x_ref.expand(X.shape[0], 3)
        dx = dX[:, :3, 3] - x_ref + (dR @ x_ref[..., None])[..., 0]
        return kernel_score(dR, dx, x_ref, torch.as_tensor(t).expand(X.shape[0]), KERNEL)


def test_steps_about_the_contact_point_converge_where_origin_steps_stall() -> None:
    # A place-like pose: the contact (x_ref) lies 15 cm below G's origin, as for a held bottle.
    g = torch.Generator().manual_seed(3)
    X0 = se3.make_pose(
        se3.random_rotation(1, generator=g, dtype=torch.float64)[0],
        torch.tensor([0.4, 0.1, 0.3], dtype=torch.float64),
    )
    x_ref = torch.tensor([0.0, 0.0, 0.15], dtype=torch.float64)
    contact = x_ref + 0.004 * torch.randn(40, 3, generator=g, dtype=torch.float64)
    far = torch.tensor([0.0, 0.0, 0.0]) + 0.01 * torch.randn(
        40, 3, generator=g, dtype=torch.float64
    )
    grasp_xyz = torch.cat([contact, far])
    scene_xyz = se3.apply(X0, x_ref + 0.01 * torch.randn(60, 3, generator=g, dtype=torch.float64))
    model = _KernelAbout(X0, x_ref)
    start = X0 @ se3.se3_exp(
        torch.cat(
            [
                0.3 * torch.randn(24, 3, generator=g, dtype=torch.float64),
                0.01 * torch.randn(24, 3, generator=g, dtype=torch.float64),
            ],
            -1,
        )
    )
    errors = {}
    for reference in ("contact", "origin"):
        cfg = SamplerConfig(
            stages=(SamplerStage(t_start=0.05, t_end=0.002, n_steps=30),),
            final_steps=20,
            reference=reference,
        )
        X, _, _ = langevin(
            model,
            None,
            None,
            start,
            cfg,
            KERNEL,
            torch.Generator().manual_seed(0),
            scene_xyz=scene_xyz,
            grasp_xyz=grasp_xyz,
        )
        R_rel = X0[:3, :3].T @ X[:, :3, :3]
        angle = torch.arccos(((R_rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
        errors[reference] = float(torch.rad2deg(angle).median())
    # The kernel at t_end = 0.002 has ~6.4 degrees per-axis spread; noise-free steps remove it.
    assert errors["contact"] < 4.0, errors
    assert errors["origin"] > 2 * errors["contact"], errors


def test_contact_centroids_weigh_grasp_points_by_scene_contacts() -> None:
    from scipy.spatial import cKDTree

    from manip_system.learning.sampler import contact_centroids

    grasp = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]], dtype=torch.float64)
    scene = torch.tensor(
        [[0.1, 0.0, 0.01], [0.1, 0.01, 0.0], [0.2, 0.0, 0.01]], dtype=torch.float64
    )
    X = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    X[1, :3, 3] = torch.tensor([0.0, 0.0, 1.0])  # far from every scene point
    c = contact_centroids(X, cKDTree(scene.numpy()), grasp, radius=0.02)
    # pose 0: point 1 touches 2 scene points, point 2 touches 1 -> (2·0.1 + 1·0.2) / 3
    assert torch.allclose(c[0], torch.tensor([0.4 / 3, 0.0, 0.0], dtype=torch.float64), atol=1e-12)
    # pose 1 touches nothing: weights fall off from the nearest point (all three equally far in z
    # but points 1 and 2 are nearer the scene's x) and stay on the grasp segment
    assert 0.1 <= float(c[1, 0]) <= 0.2 and abs(float(c[1, 1])) < 1e-12


def test_initial_poses_move_with_the_scene() -> None:
    from manip_system.learning.sampler import initial_poses, scene_frame

    g = torch.Generator().manual_seed(5)
    # an elongated, skewed cloud (distinct spreads and third moments along every axis)
    xyz = torch.rand(400, 3, generator=g, dtype=torch.float64) ** 2 * torch.tensor([0.6, 0.3, 0.1])
    X = se3.make_pose(
        se3.random_rotation(1, generator=g, dtype=torch.float64)[0],
        torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64),
    )
    a = initial_poses(xyz, 16, 0.05, torch.Generator().manual_seed(0))
    b = initial_poses(se3.apply(X, xyz), 16, 0.05, torch.Generator().manual_seed(0))
    torch.testing.assert_close(b, X @ a, rtol=0, atol=1e-9)
    F = scene_frame(xyz)
    torch.testing.assert_close(
        F[:3, :3] @ F[:3, :3].T, torch.eye(3, dtype=torch.float64), atol=1e-12, rtol=0
    )
    assert float(torch.linalg.det(F[:3, :3])) == pytest.approx(1.0, abs=1e-12)
    # positions lie in the cloud's box (in its own frame) grown by the margin
    local = se3.apply(se3.inverse(F), a[:, :3, 3])
    box = se3.apply(se3.inverse(F), xyz)
    assert bool(
        (local >= box.amin(0) - 0.05 - 1e-12).all() and (local <= box.amax(0) + 0.05 + 1e-12).all()
    )


def test_rank_puts_samples_through_the_floor_last_and_leaves_the_others() -> None:
    X, _ = _three_clusters()
    res = torch.linspace(0.5, 1.5, 10, dtype=torch.float64)
    cfg = SamplerConfig()
    idx0, s0, _ = rank(X, res, 10, cfg)
    through = torch.zeros(10, dtype=torch.bool)
    through[3:9] = True  # the densest cluster goes through the floor
    idx, s, info = rank(X, res, 10, cfg, through_floor=through)
    assert set(idx[:4].tolist()) == {0, 1, 2, 9} and set(idx[4:].tolist()) == set(range(3, 9))
    assert bool((s[:-1] >= s[1:]).all()) and bool((s[4:] < -1).all()) and info["through_floor"] == 6
    # the others keep their scores exactly (representatives and duplicates alike): no median moves
    before = dict(zip(idx0.tolist(), s0.tolist()))
    assert {i: v for i, v in zip(idx[:4].tolist(), s[:4].tolist())} == {i: before[i] for i in (0, 1, 2, 9)}
    with pytest.raises(ValueError, match="through_floor must be"):
        rank(X, res, 5, cfg, through_floor=through[:9])


def test_turned_over_stands_a_hanging_pose_on_its_contact() -> None:
    # a 'bottle' along +z_G from G (cap) to 0.2 m (base); the scene is a plate at z = 0.10
    grasp = torch.stack([torch.zeros(41), torch.zeros(41), torch.linspace(0.0, 0.2, 41)], 1).double()
    plate = torch.tensor([[x, y, 0.10] for x in np.linspace(-0.1, 0.1, 21) for y in np.linspace(-0.1, 0.1, 21)],
                         dtype=torch.float64)
    from scipy.spatial import cKDTree

    X = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    X[0, :3, 3] = torch.tensor([0.0, 0.0, 0.30])  # right: z_G down, base on the plate
    X[0, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    X[1, :3, 3] = torch.tensor([0.0, 0.0, -0.09])  # mirrored: z_G up, base at the plate, G under the table
    out = turned_over(X, grasp, 0.0, cKDTree(plate.numpy()), grasp, 0.01)
    assert torch.equal(out[0], X[0])  # clear of the floor: untouched
    R = out[1, :3, :3]
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
    assert float(R[2, 2]) == pytest.approx(-1.0, abs=1e-12)  # z_G now points down
    pts = grasp @ R.T + out[1, :3, 3]
    assert float(pts[:, 2].min()) == pytest.approx(0.09, abs=0.006)  # the base stays at the plate
    assert float(pts[:, 2].max()) == pytest.approx(0.29, abs=0.006)  # the gripper above it
    # the contact point (the base's points near the plate) does not move
    near = (grasp @ X[1, :3, :3].T + X[1, :3, 3] - torch.tensor([0.0, 0.0, 0.10])).norm(dim=1) < 0.01
    assert torch.allclose(pts[near].mean(0), (grasp @ X[1, :3, :3].T + X[1, :3, 3])[near].mean(0), atol=2e-3)


def test_turned_over_about_a_tilted_floor_moves_with_it() -> None:
    """The same two poses, plate and floor moved by a rigid ΔX (the floor now a tilted plane):
    the turned poses are the level case's, moved by ΔX."""
    from scipy.spatial import cKDTree

    from manip_system.core.floor import Floor

    grasp = torch.stack([torch.zeros(41), torch.zeros(41), torch.linspace(0.0, 0.2, 41)], 1).double()
    plate = torch.tensor([[x, y, 0.10] for x in np.linspace(-0.1, 0.1, 21) for y in np.linspace(-0.1, 0.1, 21)],
                         dtype=torch.float64)
    X = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    X[0, :3, 3] = torch.tensor([0.0, 0.0, 0.30])
    X[0, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    X[1, :3, 3] = torch.tensor([0.02, -0.01, -0.09])  # hanging under the plate, through the floor
    level = turned_over(X, grasp, 0.0, cKDTree(plate.numpy()), grasp, 0.01)
    c, s_ = np.cos(0.7), np.sin(0.7)
    D = torch.eye(4, dtype=torch.float64)
    D[:3, :3] = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]]) @ torch.tensor(
        [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    D[:3, 3] = torch.tensor([0.4, -0.3, 0.2])
    n = D[:3, 2].numpy()
    floor = Floor(n, float(n @ D[:3, 3].numpy()))  # z = 0, moved
    moved = turned_over(D @ X, grasp, floor, cKDTree((plate @ D[:3, :3].T + D[:3, 3]).numpy()), grasp, 0.01)
    assert not torch.equal(level[1], X[1])  # the level case did turn it
    assert torch.allclose(moved, D @ level, atol=1e-9)


def test_sample_poses_with_a_floor_ranks_the_mode_through_it_last(setup) -> None:
    scene, grasp, two = setup
    modes = two.clone()
    modes[1, 2, 3] -= 0.08  # the second mode 8 cm lower
    model = AnalyticScore(scene.xyz, modes, kernel=KERNEL)
    g = grasp.xyz.numpy()

    def low(P: np.ndarray) -> float:
        return float((g @ P[:3, :3].T + P[:3, 3])[:, 2].min())

    lows = [low(m) for m in modes.numpy()]
    floor = (lows[0] + lows[1]) / 2 + 0.01  # the lower mode goes through it, the other does not
    keep = int(np.argmax(lows))
    X, scores, info = sample_poses(model, scene, grasp, 10, FAST, KERNEL, seed=0, floor_z=floor)
    clear = [low(P) >= floor - 0.01 for P in X]
    n = sum(clear)
    assert n >= 1 and clear == [True] * n + [False] * (10 - n)  # the clear ones first
    assert accuracy(X[:1], modes[keep:keep + 1].numpy(), translation=0.005, rotation_deg=2.0)[0]
    assert bool((np.diff(scores) <= 0).all()) and info["through_floor"] >= 10 - n
    X_free, _, _ = sample_poses(model, scene, grasp, 10, FAST, KERNEL, seed=0)
    assert not all(low(P) >= floor - 0.01 for P in X_free)  # without the floor some go through it
