"""learning.introspect: grasp weights, descriptor fields, the score field, denoising paths, and the
proposals following a moved scene, on a tiny untrained model (float64 for the tight checks)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny import TINY

from manip_system.learning import introspect
from manip_system.learning.dataset import synthetic_demo
from manip_system.learning.pose_model import PoseModel
from manip_system.learning.sampler import SamplerConfig
from manip_system.learning.schedules import SamplerStage
from manip_system.learning.score_model import ScoreModel

torch.set_num_threads(1)

QUICK = SamplerConfig(stages=(SamplerStage(1.0, 0.01, 8),), final_steps=2, num_particles=12)
D = introspect.rigid_motion(40.0, (0.3, -0.2, 1.0), (0.12, -0.05, 0.03))


@pytest.fixture(scope="module")
def demo():
    return synthetic_demo(2, n_scene=300, n_grasp=60)


@pytest.fixture(scope="module")
def model() -> PoseModel:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = ScoreModel(TINY, dtype=torch.float64)
    return PoseModel(net.eval(), stage="pick", task="synthetic_mug", sampler=QUICK)


def test_rigid_motion_and_pose_errors() -> None:
    X = introspect.rigid_motion(90.0, (0, 0, 2), (0.1, 0.2, 0.3))
    np.testing.assert_allclose(X[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(X[:3, 3], [0.1, 0.2, 0.3])
    dp, da = introspect.pose_errors(X[None], np.eye(4)[None])
    assert dp[0] == pytest.approx(np.linalg.norm([0.1, 0.2, 0.3])) and np.degrees(da[0]) == pytest.approx(90.0)
    targets = np.stack([np.eye(4), X])
    near_X = X.copy()
    near_X[0, 3] += 0.004
    dp, da = introspect.nearest_pose_errors(np.stack([near_X, np.eye(4)]), targets)
    np.testing.assert_allclose(dp, [0.004, 0.0], atol=1e-12)
    np.testing.assert_allclose(da, [0.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="axis"):
        introspect.rigid_motion(10.0, (0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="K, 4, 4"):
        introspect.pose_errors(np.eye(4)[None], np.eye(4)[None].repeat(2, 0))


def test_grasp_field_weights_and_invariant_descriptors(model, demo) -> None:
    grasp = demo.pick.grasp
    view = introspect.grasp_field(model, grasp, t=0.01)
    M = TINY.grasp_points
    assert view.points.shape == (M, 3) and view.weights.shape == (M,)
    assert view.descriptors.shape == (M, TINY.grasp_channels, 9)
    assert np.all(view.weights >= 0) and np.ptp(view.weights) > 0
    # every query point is a point of the grasp cloud
    d = np.min(np.linalg.norm(view.points[:, None] - grasp.xyz[None], axis=-1), axis=1)
    assert d.max() < 1e-12
    # moving the grasp cloud rigidly keeps weights and invariant parts (descriptors rotate with it)
    moved = introspect.grasp_field(model, grasp.transformed(D, "G"), t=0.01)
    np.testing.assert_allclose(moved.weights, view.weights, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(introspect.invariant_features(moved.descriptors),
                               introspect.invariant_features(view.descriptors), rtol=1e-8, atol=1e-10)
    # a later time changes the weights (time-modulated)
    assert not np.allclose(introspect.grasp_field(model, grasp, t=0.5).weights, view.weights)


def test_scene_descriptors_follow_the_scene(model, demo) -> None:
    scene = demo.pick.scene
    q = scene.xyz[::10]
    desc = introspect.scene_descriptors(model, scene, q)
    assert desc.shape == (len(q), TINY.descriptor_channels, 9)
    moved = introspect.scene_descriptors(model, scene.transformed(D, "W"), q @ D[:3, :3].T + D[:3, 3])
    np.testing.assert_allclose(introspect.invariant_features(moved), introspect.invariant_features(desc),
                               rtol=1e-7, atol=1e-9)
    assert np.abs(moved - desc).max() > 1e-3  # the l >= 1 parts themselves rotate
    rgb = introspect.descriptor_rgb(desc)
    assert rgb.shape == (len(q), 3) and rgb.min() >= 0 and rgb.max() <= 1
    np.testing.assert_allclose(introspect.descriptor_rgb(moved), rgb, atol=1e-6)
    with pytest.raises(ValueError, match="query_xyz"):
        introspect.scene_descriptors(model, scene, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"\[Q, C, 9\]"):
        introspect.invariant_features(np.zeros((3, 4)))


def test_translation_grid() -> None:
    g = introspect.translation_grid(0.02, 5, "xz")
    assert g.shape == (25, 3) and np.all(g[:, 1] == 0)
    assert g[:, 0].min() == -0.02 and g[:, 2].max() == 0.02
    assert np.sum(np.all(g == 0, axis=1)) == 1  # the centre is on an odd grid
    with pytest.raises(ValueError, match="plane"):
        introspect.translation_grid(0.02, 5, "xw")
    with pytest.raises(ValueError, match="n >= 2"):
        introspect.translation_grid(0.02, 1)


def test_score_field_matches_the_model_and_toward_centre(model, demo) -> None:
    s = demo.pick
    off = introspect.translation_grid(0.02, 3, "xy")
    field = introspect.score_field(model, s.scene, s.grasp, s.X_WG, off, t=0.05)
    assert field.s_v.shape == (9, 3) and field.t == 0.05
    net = model.model
    X = torch.as_tensor(s.X_WG)[None]
    with torch.no_grad():
        w, v = net.score(X, 0.05, net.encode_scene(s.scene), s.grasp)
    R = s.X_WG[:3, :3]
    centre = int(np.flatnonzero(np.all(off == 0, axis=1))[0])
    np.testing.assert_allclose(field.s_v[centre], R @ v[0].numpy(), rtol=1e-9)
    np.testing.assert_allclose(field.s_omega[centre], R @ w[0].numpy(), rtol=1e-9)
    inward = introspect.ScoreField(off, np.zeros_like(off), -off, 0.05)
    outward = introspect.ScoreField(off, np.zeros_like(off), off, 0.05)
    assert inward.toward_centre() == 1.0 and outward.toward_centre() == 0.0


def test_denoising_paths_are_those_of_propose(model, demo) -> None:
    s = demo.pick
    den = introspect.denoising_paths(model, s.scene, s.grasp, num_samples=4, seed=3)
    props = model.propose(s.scene, s.grasp, num_samples=4, seed=3)
    np.testing.assert_array_equal(den.proposals.X_WG, props.X_WG)
    assert den.path.shape == (QUICK.num_evaluations + 1, QUICK.num_particles, 4, 4)
    np.testing.assert_allclose(den.path[-1, den.index], props.X_WG, atol=1e-12)  # last step before re-orthonormalising
    assert len(set(den.index.tolist())) == 4


def test_proposals_follow_the_moved_scene(model, demo) -> None:
    s = demo.pick
    same = introspect.propose_moved(model, s.scene, s.grasp, np.eye(4), 4, seed=5)
    np.testing.assert_array_equal(same.X_WG, model.propose(s.scene, s.grasp, 4, seed=5).X_WG)
    check = introspect.equivariance_report(model, s.scene, s.grasp, D, 4, seed=5)
    summary = check.summary()
    assert summary["matched"]["max_translation_m"] < 1e-6, summary
    assert summary["matched"]["max_angle_deg"] < 1e-4, summary
    # a pure translation moves the bounding box the initial poses come from: plain propose agrees
    shift = introspect.rigid_motion(0.0, (0, 0, 1), (0.05, -0.02, 0.01))
    plain = introspect.equivariance_report(model, s.scene, s.grasp, shift, 4, seed=5,
                                           reference=check.reference).summary()["plain"]
    assert plain["top1_translation_m"] < 1e-6 and plain["fraction_within_1cm_5deg"] == 1.0, plain
    with pytest.raises(ValueError, match="num_samples"):
        introspect.equivariance_report(model, s.scene, s.grasp, shift, 3, seed=5, reference=check.reference)
