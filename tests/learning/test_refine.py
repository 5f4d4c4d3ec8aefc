"""Refinement on the demonstrations' scene patches: recovery, equivariance, limits, storage, use."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny import TINY
from scipy.spatial.transform import Rotation

from manip_system.cli import main
from manip_system.core.types import PointCloud
from manip_system.learning.checkpoint import load_checkpoint
from manip_system.learning.dataset import dataset_fingerprint, save_demo, synthetic_demo
from manip_system.learning.pose_model import PICK_RETRIES, RETRY_FIT, PoseModel
from manip_system.learning.refine import (
    COARSE_PATCHES,
    DemoPatches,
    PatchConfig,
    build_patches,
    consensus_pose,
    pose_distance,
    refine_poses,
)
from manip_system.learning.train import TrainConfig, attach_patches, train

torch.set_num_threads(1)


def _corner(rng: np.random.Generator) -> np.ndarray:
    """Points on three faces of a box corner and a post beside it (no symmetry), 2 mm apart."""
    g = np.arange(0.0, 0.06, 0.002)
    a, b = np.meshgrid(g, g)
    a, b = a.ravel(), b.ravel()
    faces = [np.stack([a, b, 0 * a], 1), np.stack([a, 0 * a, b], 1), np.stack([0 * a, a, b], 1)]
    post = np.stack([0.02 + 0 * g[:10], 0.01 + 0 * g[:10], g[:10]], 1)
    pts = np.concatenate(faces + [post])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


def _pose(rotvec, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    X[:3, 3] = p
    return X


@dataclass
class _Stage:
    scene: PointCloud
    X_WG: np.ndarray


@dataclass
class _Demo:
    stage_demo: _Stage

    def stage(self, name: str) -> _Stage:
        return self.stage_demo


@pytest.fixture(scope="module")
def world():
    rng = np.random.default_rng(0)
    scene = _corner(rng)
    X_demo = _pose([0.3, -0.2, 0.5], [0.012, 0.015, 0.01])  # G near the corner
    demo = _Demo(_Stage(PointCloud(scene, np.full(scene.shape, 0.5)), X_demo))
    return scene, X_demo, build_patches([demo], "pick")


def _perturbed(X: np.ndarray, n: int, seed: int, shift: float, turn: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w = rng.normal(size=3)
        v = rng.normal(size=3)
        out.append(X @ _pose(turn * w / np.linalg.norm(w), shift * v / np.linalg.norm(v)))
    return np.stack(out)


def _errors(X: np.ndarray, Y: np.ndarray) -> tuple[float, float]:
    dp = float(np.linalg.norm(X[:3, 3] - Y[:3, 3]))
    c = (np.trace(X[:3, :3].T @ Y[:3, :3]) - 1.0) / 2.0
    return dp, float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_refinement_recovers_a_perturbed_grasp(world) -> None:
    scene, X_demo, patches = world
    X = _perturbed(X_demo, 6, 1, shift=0.006, turn=np.radians(6.0))
    assert min(_errors(x, X_demo)[1] for x in X) > 5.9  # every candidate 6 degrees off
    r = refine_poses(X, scene, patches)
    for k in range(len(X)):
        dp, da = _errors(r.X_WG[k], X_demo)
        assert dp < 5e-4 and da < 0.5, (k, dp, da)
        assert 0.005 < r.shift[k] < 0.007 and r.patch[k] == 0
    assert np.all(r.residual < (1e-3) ** 2)  # sub-millimetre fit (the points carry 0.2 mm noise)


def test_refinement_is_left_equivariant(world) -> None:
    scene, X_demo, patches = world
    X = _perturbed(X_demo, 3, 2, shift=0.004, turn=np.radians(4.0))
    D = _pose([1.1, -0.4, 2.0], [0.3, -0.5, 0.2])
    r = refine_poses(X, scene, patches)
    moved = refine_poses(D @ X, scene @ D[:3, :3].T + D[:3, 3], patches)
    assert np.allclose(moved.X_WG, D @ r.X_WG, atol=1e-6)
    assert np.allclose(moved.residual, r.residual, rtol=1e-6, atol=1e-12)


def test_coarse_patches_reach_candidates_the_fine_ones_miss(world) -> None:
    # 3 cm and 15 degrees off: beyond the fine patches' reach, within the coarse ones'.
    scene, X_demo, patches = world
    X = _perturbed(X_demo, 8, 7, shift=0.03, turn=np.radians(15.0))
    assert patches.coarse is not None and patches.coarse.config == COARSE_PATCHES
    fine = DemoPatches(patches.points, patches.offsets, patches.config)
    for k, (x, y) in enumerate(zip(refine_poses(X, scene, fine).X_WG, refine_poses(X, scene, patches).X_WG)):
        assert _errors(x, X_demo)[0] > 0.005, k  # the fine patches alone leave it centimetres off
        dp, da = _errors(y, X_demo)
        assert dp < 5e-4 and da < 0.5, (k, dp, da)
    near = _perturbed(X_demo, 3, 2, shift=0.004, turn=np.radians(4.0))  # within both reaches
    alone, with_coarse = refine_poses(near, scene, fine), refine_poses(near, scene, patches)
    assert np.all(with_coarse.residual <= alone.residual)  # the better fit is kept
    assert all(_errors(y, X_demo)[0] < 5e-4 and _errors(y, X_demo)[1] < 0.5 for y in with_coarse.X_WG)
    assert np.allclose((with_coarse.shift, with_coarse.turn),
                       np.array([pose_distance(x, y) for x, y in zip(near, with_coarse.X_WG)]).T)


def test_untrusted_or_empty_fits_leave_the_candidate(world) -> None:
    scene, X_demo, patches = world
    far = X_demo @ _pose([0, 0, 0], [0.3, 0.0, 0.0])  # nothing around it
    X = np.stack([far, _perturbed(X_demo, 1, 3, shift=0.006, turn=np.radians(6.0))[0]])
    strict = DemoPatches(patches.points, patches.offsets, PatchConfig(max_shift=0.001))
    r = refine_poses(X, scene, strict)
    assert np.array_equal(r.X_WG, X)  # the far one has no points, the other's correction is 6 mm > 1 mm
    assert np.all(r.residual == strict.config.trim ** 2) and np.all(r.patch == -1) and np.all(r.shift == 0)
    assert refine_poses(np.zeros((0, 4, 4)), scene, patches).X_WG.shape == (0, 4, 4)


def test_agreeing_fits_are_averaged(world) -> None:
    # Two demonstrations of the same corner whose grasps are 2 degrees off either way about the same
    # axis: each alignment alone lands 2 degrees off the middle, their mean within half a degree.
    scene, X_demo, _ = world
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    tilted = [X_demo @ _pose(sign * np.radians(2.0) * axis, [0, 0, 0]) for sign in (1.0, -1.0)]
    demos = [_Demo(_Stage(PointCloud(scene, np.full(scene.shape, 0.5)), X)) for X in tilted]
    X = _perturbed(X_demo, 4, 5, shift=0.004, turn=np.radians(4.0))
    for one in demos:
        alone = refine_poses(X, scene, build_patches([one], "pick"))
        assert all(1.7 < _errors(x, X_demo)[1] < 2.3 for x in alone.X_WG)
    both = refine_poses(X, scene, build_patches(demos, "pick"))
    for k in range(len(X)):
        dp, da = _errors(both.X_WG[k], X_demo)
        assert dp < 1e-3 and da < 0.5, (k, dp, da)
        assert np.allclose((both.shift[k], both.turn[k]), pose_distance(X[k], both.X_WG[k]))


def test_consensus_pose_leaves_out_disagreeing_poses() -> None:
    X = _pose([0.2, 0.1, -0.3], [0.5, 0.0, 0.2])
    near = [X @ _pose([0, 0, sign * 0.05], [sign * 0.002, 0, 0]) for sign in (1.0, -1.0)]
    far_turn, far_shift = X @ _pose([0.2, 0, 0], [0, 0, 0]), X @ _pose([0, 0, 0], [0, 0.02, 0])
    mean = consensus_pose(near[0], [near[0], near[1], far_turn, far_shift], 0.008, 0.105)
    assert np.allclose(mean, X, atol=1e-12)  # the two near ones cancel; the far ones are left out
    assert np.allclose(mean[:3, :3] @ mean[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.allclose(consensus_pose(far_turn, [far_turn], 0.008, 0.105), far_turn)
    dp, da = pose_distance(X, far_turn)
    assert dp < 1e-12 and da == pytest.approx(0.2, abs=1e-12)


def test_patches_round_trip_and_bad_input(world) -> None:
    scene, X_demo, patches = world
    back = DemoPatches.from_state(patches.state())
    assert len(back) == 1 and back.config == patches.config
    assert np.allclose(back.points, patches.points, atol=1e-7) and np.array_equal(back.offsets, patches.offsets)
    assert back.coarse.config == COARSE_PATCHES and np.allclose(back.coarse.points, patches.coarse.points, atol=1e-7)
    r = np.linalg.norm(patches.coarse.points, axis=1)  # 6 cm around G, plus the 1.5 cm trim
    assert r.max() < 0.075 and np.mean(r > 0.04) > 0.3
    older = {k: v for k, v in patches.state().items() if not k.startswith("coarse_")}  # a file from before
    assert DemoPatches.from_state(older).coarse is None
    with pytest.raises(ValueError, match="coarse"):
        DemoPatches(patches.points, patches.offsets, coarse=patches)
    assert np.all(np.linalg.norm(patches.patch(0), axis=1) < 0.04)  # radius + trim
    with pytest.raises(ValueError, match="patches need the keys"):
        DemoPatches.from_state({"points": torch.zeros(3, 3)})
    with pytest.raises(ValueError, match="offsets"):
        DemoPatches(np.zeros((5, 3)), np.array([0, 7]))
    with pytest.raises(ValueError, match="PatchConfig.radius"):
        PatchConfig(radius=0.0)
    with pytest.raises(ValueError, match="PatchConfig.iterations"):
        PatchConfig(iterations=0)
    lonely = _Demo(_Stage(PointCloud(scene[:5], np.full((5, 3), 0.5)), X_demo))
    with pytest.raises(ValueError, match="none of 1 demonstrations"):
        build_patches([lonely], "pick")


@pytest.fixture(scope="module")
def demos() -> list:
    return [synthetic_demo(i, task="mug_on_hanger", n_scene=3000, n_grasp=60) for i in range(2)]


def test_training_stores_patches_and_propose_refines(tmp_path: Path, demos) -> None:
    path = tmp_path / "pick.pt"
    cfg = TrainConfig(model=TINY, steps=3, checkpoint_every=1000, threads=1, seed=0)
    assert train(demos, "pick", path, cfg, progress=False)["patches"] == 2
    ckpt = load_checkpoint(path)
    assert ckpt.patches_fingerprint == dataset_fingerprint(demos) == ckpt.fingerprint
    pm = PoseModel.load(path)
    assert pm.info["patches"] == 2 and len(pm.patches) == 2 and pm.retries == PICK_RETRIES
    # one sampling round (see the next test for more), no floor: refined and plain proposals then
    # come from the same samples (with a floor, only the plain sampler is told it)
    pm = pm.with_retries(0).with_support(False)
    s = demos[0].pick
    refined = pm.propose(s.scene, s.grasp, num_samples=5, seed=0)
    plain = pm.with_refinement(False).propose(s.scene, s.grasp, num_samples=5, seed=0)
    # the same samples, refined and re-ranked by their fit: scores are minus the residual, best first
    assert sorted(refined.info["index"]) == sorted(plain.info["index"])
    assert np.all(np.diff(refined.scores) <= 0) and np.all(refined.scores <= 0)
    assert len(refined.info["sampler_scores"]) == 5 and "refine_seconds" in refined.info
    assert "sampler_scores" not in plain.info
    moved = np.asarray(refined.info["refine_shift_m"])
    assert np.all((moved >= 0) & (moved <= pm.patches.config.max_shift))
    # per-candidate entries follow the new order: the unrefined pose of each refined candidate
    # is the sampler's candidate of the same particle
    for k, i in enumerate(refined.info["index"]):
        j = plain.info["index"].index(i)
        shift = np.linalg.norm(refined.X_WG[k, :3, 3] - plain.X_WG[j, :3, 3])
        assert shift == pytest.approx(moved[k], abs=0.03)  # G's origin moves by at most the shift + turn lever
    # with the floor found in the scene cloud: a model refining every candidate judges the refined
    # ones and leaves its sampler untold; the plain one's sampler ranks through the floor last
    found = pm.with_support(True).propose(s.scene, s.grasp, num_samples=5, seed=0)
    found_plain = pm.with_support(True).with_refinement(False).propose(s.scene, s.grasp, num_samples=5, seed=0)
    assert found.info["floor"] == found_plain.info["floor"] == "found"
    assert "through_floor" not in found.info and found_plain.info["through_floor"] >= 0
    # alternately: the best fit, the sampler's best, the second-best fit, ...; scores by rank
    alt = pm.with_refinement("alternate").propose(s.scene, s.grasp, num_samples=5, seed=0)
    assert alt.info["refined"] == [True, False, True, False, True]
    assert np.array_equal(alt.scores, -np.arange(5.0))
    for k, (src, j) in enumerate([(refined, 0), (plain, 0), (refined, 1), (plain, 1), (refined, 2)]):
        assert np.allclose(alt.X_WG[k], src.X_WG[j]) and alt.info["index"][k] == src.info["index"][j]
    assert pm.with_refinement(True).refine == "ranked" and pm.with_refinement(False).refine == "off"
    with pytest.raises(ValueError, match="refine must be"):
        pm.with_refinement("sometimes")


def test_picks_that_fit_badly_are_sampled_again(world, monkeypatch) -> None:
    """Round one's candidates lie 20 cm off the demonstrated grasp and fit no patch; round two's lie
    near it: the call samples a second round, stops there (it fits), and returns the best fits of
    both; without retries, or with a fit that counts as good, it stays with round one."""
    scene, X_demo, patches = world
    seeds = []

    def fake_sample_poses(model, scene_t, grasp_t, k, sampler, kernel, seed, **kw):
        seeds.append(seed)
        X = (_perturbed(X_demo @ _pose([0, 0, 0], [0.2, 0.0, 0.0]), k, 1, 0.003, 0.05) if seed == 0
             else _perturbed(X_demo, k, seed % 1000, 0.003, np.radians(3.0)))
        return X, np.linspace(1.0, 0.5, k), {"seconds": 0.0, "index": [100 * len(seeds) + i for i in range(k)]}

    monkeypatch.setattr("manip_system.learning.pose_model.sample_poses", fake_sample_poses)
    model = type("Fake", (), {"dtype": torch.float64, "device": torch.device("cpu"),
                              "encode_scene": lambda self, c: None, "encode_grasp": lambda self, c: None})()
    pm = PoseModel(model, stage="pick", task="mug_on_hanger", patches=patches)
    assert pm.retries == PICK_RETRIES
    cloud, grasp = PointCloud(scene, np.full(scene.shape, 0.5)), PointCloud(np.zeros((5, 3)), np.zeros((5, 3)), "G")
    one = pm.with_retries(0).propose(cloud, grasp, num_samples=4, seed=0)
    assert seeds == [0] and one.info["sampling_rounds"] == 1
    assert -one.scores[0] > RETRY_FIT and _errors(one.X_WG[0], X_demo)[0] > 0.1
    seeds.clear()
    two = pm.propose(cloud, grasp, num_samples=4, seed=0)
    assert len(seeds) == 2 and seeds[0] == 0 and seeds[1] != 0 and two.info["sampling_rounds"] == 2
    assert -two.scores[0] < RETRY_FIT and np.all(np.diff(two.scores) <= 0) and len(two) == 4
    dp, da = _errors(two.X_WG[0], X_demo)
    assert dp < 0.002 and da < 2.0, (dp, da)
    # per-candidate entries follow the candidates across rounds: the best fits are round two's
    assert two.info["sampling_round"][0] == 1 and two.info["index"][0] // 100 == 2
    alt = pm.with_refinement("alternate").propose(cloud, grasp, num_samples=4, seed=0)
    assert alt.info["refined"] == [True, False, True, False] and np.allclose(alt.X_WG[0], two.X_WG[0])
    assert _errors(alt.X_WG[1], X_demo)[0] > 0.1  # the sampler's first: round one's
    monkeypatch.setattr("manip_system.learning.pose_model.RETRY_FIT", 1.0)
    good = pm.propose(cloud, grasp, num_samples=4, seed=0)
    assert good.info["sampling_rounds"] == 1 and np.array_equal(good.X_WG, one.X_WG)
    with pytest.raises(ValueError, match="retries"):
        pm.with_retries(-1)


def test_attach_patches_checks_the_demonstrations(tmp_path: Path, demos) -> None:
    cfg = TrainConfig(model=TINY, steps=2, checkpoint_every=1000, threads=1, seed=0)
    pick, place = tmp_path / "pick.pt", tmp_path / "place.pt"
    train(demos, "pick", pick, cfg, progress=False)
    # a place model stores arrangements instead (tests/learning/test_arrangements.py); these
    # demonstrations hold too few object points beyond the fingers for one
    with pytest.warns(UserWarning, match="no refinement geometry stored"):
        report = train(demos, "place", place, cfg, progress=False)
    assert report["patches"] == 0 and load_checkpoint(place).patches is None
    with pytest.raises(ValueError, match="none of 2 demonstrations has 30 held-object"):
        attach_patches(place, demos)
    with pytest.raises(ValueError, match="takes ArrangementConfig, got PatchConfig"):
        attach_patches(place, demos, config=PatchConfig())
    other = [synthetic_demo(7, task="mug_on_hanger", n_scene=3000, n_grasp=60)]
    with pytest.raises(ValueError, match="not the ones the model was trained on"):
        attach_patches(pick, other)
    assert attach_patches(pick, other, other_demos=True) == 1
    ckpt = load_checkpoint(pick)
    assert ckpt.patches_fingerprint == dataset_fingerprint(other) != ckpt.fingerprint
    bottles = [synthetic_demo(7, task="bottle_on_tray", n_scene=3000, n_grasp=60)]
    with pytest.raises(ValueError, match="these demonstrations are of bottle_on_tray"):
        attach_patches(pick, bottles, other_demos=True)


def test_patches_cli(tmp_path: Path, demos, capsys) -> None:
    folder = tmp_path / "demos"
    folder.mkdir()
    for i, d in enumerate(demos):
        save_demo(folder / f"demo_{i:04d}.npz", d)
    out = tmp_path / "pick.pt"
    argv = ["train", "--task", "mug_on_hanger", "--stage", "pick", "--demos", str(folder), "--out", str(out)]
    assert main([*argv, "--steps", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["patches"] == 2
    assert main(["patches", "--checkpoint", str(out), "--demos", str(folder)]) == 0
    assert "2 demonstration scene patches stored" in capsys.readouterr().out
    assert main(["patches", "--checkpoint", str(tmp_path / "none.pt"), "--demos", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a file" in err[0]


def test_refine_picks_needs_the_learned_policy(capsys) -> None:
    assert main(["run", "--task", "mug_on_hanger", "--scripted", "--refine-picks"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--refine-picks needs the learned policy" in err[0]
    assert main(["run", "--task", "mug_on_hanger", "--scripted", "--refine-picks", "off"]) == 2
    assert "--refine-picks needs the learned policy" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: an unknown mode
        main(["eval", "--task", "mug_on_hanger", "--out", "x", "--refine-picks", "sometimes"])

