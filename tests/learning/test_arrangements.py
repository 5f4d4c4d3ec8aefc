"""Refinement of releases on the demonstrations' arrangements: recovery, bi-equivariance, limits, storage, use."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from _poses import move as _move
from _poses import pose as _pose
from scipy.spatial import cKDTree

from manip_system.core.types import PointCloud
from manip_system.learning.arrangements import (
    ArrangementConfig,
    DemoArrangements,
    align_axis,
    build_arrangements,
    cylinder_axis,
    held_points,
    is_arrangements_state,
    refine_releases,
    register_held,
    register_local,
)


def _held_object(rng: np.random.Generator) -> np.ndarray:
    """A mug-like object in G, 2 mm apart: a cylinder (radius 3 cm, axis along z_G, 3 cm off along
    -x_G) from the fingers to 9 cm beyond them, and a handle bar on its far side; plus finger points."""
    phi, z = np.meshgrid(np.linspace(0, 2 * np.pi, 95, endpoint=False), np.arange(0.0, 0.09, 0.002))
    body = np.stack([-0.03 + 0.03 * np.cos(phi.ravel()), 0.03 * np.sin(phi.ravel()), z.ravel()], 1)
    t, s = np.meshgrid(np.arange(0.0, 0.04, 0.002), np.linspace(0, 2 * np.pi, 8, endpoint=False))
    handle = np.stack([-0.075 + 0.004 * np.cos(s.ravel()), 0.004 * np.sin(s.ravel()), 0.03 + t.ravel()], 1)
    fingers = rng.uniform([-0.01, -0.01, -0.03], [0.01, 0.01, 0.015], (200, 3))
    pts = np.concatenate([body, handle, fingers])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


def _fixture(rng: np.random.Generator) -> np.ndarray:
    """A fixture in the demonstrated G: a peg through the handle (along y_G), its post and a plate."""
    g = np.arange(-0.05, 0.05, 0.002)
    s = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    a, b = np.meshgrid(g, s)
    peg = np.stack([-0.075 + 0.003 * np.cos(b.ravel()), a.ravel(), 0.05 + 0.003 * np.sin(b.ravel())], 1)
    h = np.arange(0.05, 0.12, 0.002)
    post = np.stack([-0.075 + 0 * h, -0.05 + 0 * h, h], 1)
    u, v = np.meshgrid(np.arange(-0.12, 0.0, 0.003), np.arange(-0.07, -0.03, 0.003))
    plate = np.stack([u.ravel(), v.ravel(), 0.12 + 0 * u.ravel()], 1)
    pts = np.concatenate([peg, post, plate])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


@dataclass
class _Stage:
    scene: PointCloud
    grasp: PointCloud
    X_WG: np.ndarray


@dataclass
class _Demo:
    place: _Stage

    def stage(self, name: str) -> _Stage:
        assert name == "place"
        return self.place


def _cloud(xyz: np.ndarray, frame: str) -> PointCloud:
    return PointCloud(xyz, np.full(xyz.shape, 0.5), frame)


def _world():
    """One demonstration, and a current episode with the object held turned 35 degrees about z_G
    and 4 mm off, and the fixture moved: (arrangements, grasp_now, scene_now, the right release)."""
    rng = np.random.default_rng(0)
    obj, fix = _held_object(rng), _fixture(rng)
    X_d = _pose([0.4, -0.3, 2.5], [0.4, 0.1, 0.3])
    demo = _Demo(_Stage(_cloud(_move(X_d, fix), "W"), _cloud(obj, "G"), X_d))
    arrangements = build_arrangements([demo])
    T_true = _pose([0, 0, np.radians(35.0)], [0.004, -0.002, 0.0])  # demonstrated G -> current G
    grasp_now = _move(T_true, _held_object(np.random.default_rng(1)))
    D = _pose([1.0, 0.5, -0.7], [0.2, -0.3, 0.1])  # the current world's fixture, moved
    scene_now = _move(D @ X_d, _fixture(np.random.default_rng(2)))
    X_true = D @ X_d @ np.linalg.inv(T_true)
    return arrangements, grasp_now, scene_now, X_true


@pytest.fixture(scope="module")
def world():
    return _world()


def _perturbed(X: np.ndarray, n: int, seed: int, shift: float, turn: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        w, v = rng.normal(size=3), rng.normal(size=3)
        out.append(X @ _pose(turn * w / np.linalg.norm(w), shift * v / np.linalg.norm(v)))
    return np.stack(out)


def _errors(X: np.ndarray, Y: np.ndarray) -> tuple[float, float]:
    c = (np.trace(X[:3, :3].T @ Y[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(X[:3, 3] - Y[:3, 3])), float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_refinement_recovers_the_release_for_another_grasp(world) -> None:
    arrangements, grasp, scene, X_true = world
    X = _perturbed(X_true, 6, 1, shift=0.008, turn=np.radians(8.0))
    assert min(_errors(x, X_true)[1] for x in X) > 7.9  # every candidate 8 degrees off
    r = refine_releases(X, scene, grasp, arrangements)
    errors = np.array([_errors(r.X_WG[k], X_true) for k in range(len(X))])
    # within the bench's 1 cm and 5 degrees, most within 2.5 (the clouds are thinned to 4 mm voxels)
    assert np.all(errors[:, 0] < 0.01) and np.all(errors[:, 1] < 4.0), errors
    assert np.median(errors[:, 1]) < 2.5, errors
    assert np.all(r.patch == 0) and np.all((r.shift > 0.003) & (r.shift < 0.03))
    # refined onto one release, all agree: each is averaged with the others, so they come out as one
    assert np.allclose(r.X_WG, r.X_WG[0], atol=1e-9)
    # both fits a few millimetres (the thinned clouds' spacing), a quarter of the worst (2 trim²)
    assert np.all(r.residual < 0.5 * arrangements.config.trim ** 2), r.residual


def test_refinement_is_bi_equivariant(world) -> None:
    arrangements, grasp, scene, X_true = world
    X = _perturbed(X_true, 3, 2, shift=0.006, turn=np.radians(6.0))
    r = refine_releases(X, scene, grasp, arrangements)
    D = _pose([-2.0, 0.3, 0.9], [0.5, 0.1, -0.4])  # the scene moved: the releases move with it
    moved = refine_releases(D @ X, _move(D, scene), grasp, arrangements)
    assert np.allclose(moved.X_WG, D @ r.X_WG, atol=1e-5)
    assert np.allclose(moved.residual, r.residual, rtol=1e-6)
    # the object held otherwise (turned by R in G): the releases turn by R⁻¹ (a quarter turn about
    # z_G, which maps the voxel grid the grasp cloud is thinned on onto itself)
    R = _pose([0, 0, np.pi / 2], [0.0, 0.0, 0.0])
    turned = refine_releases(X @ np.linalg.inv(R), scene, _move(R, grasp), arrangements)
    assert np.allclose(turned.X_WG, r.X_WG @ np.linalg.inv(R), atol=1e-6)
    assert np.allclose(turned.residual, r.residual, rtol=1e-6)


def test_untrusted_or_empty_fits_leave_the_candidate(world) -> None:
    arrangements, grasp, scene, X_true = world
    far = X_true @ _pose([0, 0, 0], [0.0, 0.0, -0.5])  # nothing near the held object there
    X = np.stack([far, _perturbed(X_true, 1, 3, shift=0.008, turn=np.radians(8.0))[0]])
    strict = DemoArrangements(arrangements.held, arrangements.held_offsets, arrangements.fixture,
                              arrangements.fixture_offsets, ArrangementConfig(max_shift=0.001))
    r = refine_releases(X, scene, grasp, strict)
    assert np.array_equal(r.X_WG, X)  # the far one fits nothing, the other's correction is > 1 mm
    assert np.all(r.residual == 2 * strict.config.trim ** 2) and np.all(r.patch == -1) and np.all(r.shift == 0)
    fingers_only = grasp[grasp[:, 2] < 0.015]  # no held object: nothing to refine
    assert np.array_equal(refine_releases(X, scene, fingers_only, arrangements).X_WG, X)
    assert refine_releases(np.zeros((0, 4, 4)), scene, grasp, arrangements).X_WG.shape == (0, 4, 4)


def test_arrangements_round_trip_and_bad_input(world) -> None:
    arrangements, grasp, scene, _ = world
    state = arrangements.state()
    assert is_arrangements_state(state) and not is_arrangements_state({"points": torch.zeros(1, 3)})
    back = DemoArrangements.from_state(state)
    assert len(back) == 1 and back.config == arrangements.config
    assert np.allclose(back.held, arrangements.held, atol=1e-7)
    assert np.array_equal(back.fixture_offsets, arrangements.fixture_offsets)
    cfg = arrangements.config
    assert np.all(arrangements.held_points(0)[:, 2] > cfg.held_margin + cfg.held_slack)  # fingers left out
    assert len(arrangements.held_points(0)) <= cfg.max_points and len(arrangements.fixture_points(0)) <= cfg.max_points
    assert np.all(held_points(grasp, cfg)[:, 2] > cfg.held_margin)
    with pytest.raises(ValueError, match="arrangements need the keys"):
        DemoArrangements.from_state({"held": torch.zeros(3, 3)})
    with pytest.raises(ValueError, match="2 held objects but 1 fixtures"):
        DemoArrangements(np.zeros((4, 3)), np.array([0, 2, 4]), np.zeros((2, 3)), np.array([0, 2]))
    with pytest.raises(ValueError, match="held_offsets must run"):
        DemoArrangements(np.zeros((4, 3)), np.array([0, 5]), np.zeros((2, 3)), np.array([0, 2]))
    with pytest.raises(ValueError, match="ArrangementConfig.trim"):
        ArrangementConfig(trim=0.0)
    with pytest.raises(ValueError, match="ArrangementConfig.turns"):
        ArrangementConfig(turns=0)
    far = _Demo(_Stage(_cloud(scene + [5.0, 0.0, 0.0], "W"), _cloud(grasp, "G"), np.eye(4)))
    with pytest.raises(ValueError, match="none of 1 demonstrations"):
        build_arrangements([far])


def test_training_stores_arrangements_and_propose_refines(tmp_path, capsys) -> None:
    from _tiny import TINY

    from manip_system.learning.checkpoint import load_checkpoint
    from manip_system.learning.dataset import synthetic_demo
    from manip_system.learning.pose_model import PoseModel
    from manip_system.learning.train import TrainConfig, train

    torch.set_num_threads(1)
    demos = [synthetic_demo(i, task="mug_on_hanger", n_scene=3000, n_grasp=300) for i in range(2)]
    path = tmp_path / "place.pt"
    cfg = TrainConfig(model=TINY, steps=3, checkpoint_every=1000, threads=1, seed=0)
    assert train(demos, "place", path, cfg, progress=False)["patches"] == 2
    assert is_arrangements_state(load_checkpoint(path).patches)
    pm = PoseModel.load(path)
    assert isinstance(pm.patches, DemoArrangements) and pm.info["patches"] == 2
    s = demos[0].place
    refined = pm.propose(s.scene, s.grasp, num_samples=5, seed=0)
    plain = pm.with_refinement(False).propose(s.scene, s.grasp, num_samples=5, seed=0)
    assert sorted(refined.info["index"]) == sorted(plain.info["index"])  # the same samples, re-ranked
    assert np.all(np.diff(refined.scores) <= 0) and np.all(refined.scores <= 0)
    moved = np.asarray(refined.info["refine_shift_m"])
    assert np.all((moved >= 0) & (moved <= pm.patches.config.max_shift)) and "refine_seconds" in refined.info
    # a demonstrated release, perturbed, comes back to it through the stored arrangements
    from manip_system.core.types import PoseProposals
    from manip_system.learning.pose_model import refined_proposals

    X = _perturbed(s.X_WG, 3, 4, shift=0.006, turn=np.radians(6.0))
    props = PoseProposals(X_WG=X, scores=np.zeros(3), stage="place", info={})
    back = refined_proposals(props, s.scene.xyz, pm.patches, grasp_xyz_G=s.grasp.xyz)
    dp, da = _errors(back.X_WG[0], s.X_WG)
    assert dp < 0.003 and da < 2.0 and back.info["refine_patch"][0] in (0, 1), (dp, da)
    with pytest.raises(ValueError, match="needs the grasp cloud"):
        refined_proposals(props, s.scene.xyz, pm.patches)
    # the CLI stores them again (as it stores a pick model's patches)
    from manip_system.cli import main
    from manip_system.learning.dataset import save_demo

    folder = tmp_path / "demos"
    folder.mkdir()
    for i, d in enumerate(demos):
        save_demo(folder / f"demo_{i:04d}.npz", d)
    assert main(["patches", "--checkpoint", str(path), "--demos", str(folder)]) == 0
    assert "2 demonstration arrangements (held object and fixture) stored" in capsys.readouterr().out


def test_refinement_is_the_same_on_one_thread_and_on_two(world) -> None:
    """The demonstrations' alignments run on ``torch.get_num_threads()`` threads; the releases,
    fits and demonstrations chosen do not depend on it."""
    arrangements, grasp, scene, X_true = world
    a = arrangements
    three = DemoArrangements(np.concatenate([a.held] * 3), np.arange(4) * len(a.held),
                             np.concatenate([a.fixture + [0.0, 0.0, 0.002 * i] for i in range(3)]),
                             np.arange(4) * len(a.fixture), a.config)
    X = _perturbed(X_true, 4, 5, shift=0.008, turn=np.radians(8.0))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = refine_releases(X, scene, grasp, three)
        torch.set_num_threads(2)
        two = refine_releases(X, scene, grasp, three)
    finally:
        torch.set_num_threads(threads)
    assert np.all(one.patch >= 0)  # every candidate refined
    for name in ("X_WG", "residual", "patch", "shift", "turn"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name


def _bottle(rng: np.random.Generator, length: float, radius: float = 0.03, seen: float = 2 * np.pi) -> np.ndarray:
    """A bottle held by its cap in G, 2 mm apart: a neck (radius 1.2 cm) from the fingers to 3 cm
    beyond them, then a body (``radius`` [m]) to ``length`` [m] beyond them; plus finger points,
    seen over ``seen`` [rad] of its round. Its bottom faces away from the cameras that see it
    held, as it does in the station: no points."""
    phi = np.linspace(0, seen, int(round(95 * seen / (2 * np.pi))), endpoint=False)
    zn = np.arange(0.0, 0.03, 0.002)
    zb = np.arange(0.03, length, 0.002)

    def ring(r: float, z: np.ndarray) -> np.ndarray:
        return np.stack([np.tile(r * np.cos(phi), len(z)), np.tile(r * np.sin(phi), len(z)), np.repeat(z, len(phi))], 1)

    fingers = rng.uniform([-0.01, -0.01, -0.03], [0.01, 0.01, 0.015], (200, 3))
    pts = np.concatenate([ring(0.012, zn), ring(radius, zb), fingers])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


def _tray(rng: np.random.Generator, depth: float) -> np.ndarray:
    """A tray's plate (20 x 16 cm, normal -z_G) ``depth`` [m] beyond the fingers, with a rim 6 cm off
    to one side, in G."""
    u, v = np.meshgrid(np.arange(-0.10, 0.10, 0.003), np.arange(-0.08, 0.08, 0.003))
    plate = np.stack([u.ravel(), v.ravel(), depth + 0 * u.ravel()], 1)
    a, b = np.meshgrid(np.arange(-0.10, 0.10, 0.003), np.arange(0.0, 0.03, 0.003))
    rim = np.stack([a.ravel(), 0.06 + 0 * a.ravel(), depth - b.ravel()], 1)
    pts = np.concatenate([plate, rim])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


def test_an_object_met_end_on_is_released_on_its_far_end() -> None:
    """A bottle 3 cm longer than the demonstrated one, released on the same plate: the registration
    alone slides the demonstration's base 3 cm up the longer body's side wall, which costs nothing,
    and would sink the bottle that far into the plate; matching the far ends stands it on it."""
    rng = np.random.default_rng(0)
    X_d = _pose([np.pi, 0.0, 0.0], [0.5, 0.1, 0.3])  # G pointing down
    demo = _Demo(_Stage(_cloud(_move(X_d, _tray(rng, 0.124)), "W"), _cloud(_bottle(rng, 0.12), "G"), X_d))
    arrangements = build_arrangements([demo])
    u = arrangements.far_ends[0]
    assert u is not None and u[2] > 0.99  # end-on, along +z_G
    # now: a longer bottle, the tray elsewhere; the right release keeps its base 4 mm above the plate
    L = 0.15
    D = _pose([0.2, -0.1, 0.4], [0.1, -0.2, 0.05])
    X_true = D @ X_d @ _pose([0, 0, 0], [0.0, 0.0, -0.03])  # the gripper 3 cm further from the plate
    scene = _move(D @ X_d, _tray(np.random.default_rng(1), 0.124))
    grasp = _bottle(np.random.default_rng(2), L)
    X = _perturbed(X_true, 4, 6, shift=0.006, turn=np.radians(4.0))
    r = refine_releases(X, scene, grasp, arrangements)

    def base_depth(X_WG: np.ndarray) -> list[float]:  # the base's depth beyond the demonstrated gripper
        return [float(_move(np.linalg.inv(D @ X_d) @ x, np.array([[0.0, 0.0, L]]))[0, 2]) for x in X_WG]

    base_gap = base_depth(r.X_WG)
    # the base's depth beyond the demonstrated gripper: the plate is at 0.124, the base 4 mm short of it
    assert np.all(np.abs(np.array(base_gap) - 0.120) < 0.004), base_gap
    off = DemoArrangements(arrangements.held, arrangements.held_offsets, arrangements.fixture,
                           arrangements.fixture_offsets, ArrangementConfig(end_on_fraction=2.0))
    assert off.far_ends == [None]
    sunk = refine_releases(X, scene, grasp, off)
    sunk_gap = base_depth(sunk.X_WG)
    assert np.min(sunk_gap) > 0.126, sunk_gap  # without: the base under the plate's top (0.124)


def test_a_release_sunk_through_the_plate_is_slid_back_onto_it() -> None:
    """Releases 5 cm too deep (the bottle through the plate, as the sampler proposes on raised
    trays) are beyond the coarse alignment's 2.5 cm reach; sliding the end-on arrangement along the
    bottle's axis first stands them on the plate."""
    rng = np.random.default_rng(3)
    X_d = _pose([np.pi, 0.0, 0.0], [0.5, 0.1, 0.3])
    L, plate = 0.12, 0.124
    demo = _Demo(_Stage(_cloud(_move(X_d, _tray(rng, plate)), "W"), _cloud(_bottle(rng, L), "G"), X_d))
    arrangements = build_arrangements([demo])
    D = _pose([-0.3, 0.2, 1.1], [0.2, 0.1, -0.1])
    scene = _move(D @ X_d, _tray(np.random.default_rng(4), plate))
    grasp = _bottle(np.random.default_rng(5), L)
    X_true = D @ X_d
    X = _perturbed(X_true @ _pose([0, 0, 0], [0.0, 0.0, 0.05]), 4, 7, shift=0.004, turn=np.radians(3.0))

    def base_depth(X_WG: np.ndarray) -> np.ndarray:  # the base's depth beyond the demonstrated gripper
        return np.array([_move(np.linalg.inv(X_true) @ x, np.array([[0.0, 0.0, L]]))[0, 2] for x in X_WG])

    assert np.all(base_depth(X) > plate + 0.04)
    slid = refine_releases(X, scene, grasp, arrangements)
    assert np.all(np.abs(base_depth(slid.X_WG) - L) < 0.004), base_depth(slid.X_WG)
    assert max(_errors(x, X_true)[1] for x in slid.X_WG) < 2.0  # degrees
    cfg = dataclasses.replace(arrangements.config, end_slide=0.0)
    off = DemoArrangements(arrangements.held, arrangements.held_offsets, arrangements.fixture,
                           arrangements.fixture_offsets, cfg)
    stuck = refine_releases(X, scene, grasp, off)
    assert np.min(base_depth(stuck.X_WG)) > plate + 0.02, base_depth(stuck.X_WG)  # still through it
    with pytest.raises(ValueError, match="end_slide"):
        ArrangementConfig(end_slide=-0.01)


def test_a_wider_bottle_is_registered_on_its_axis() -> None:
    """A bottle held in a held-out all-combined scene (body radius 4.0 cm, seen by the station's
    cameras after the pick; ``tests/learning/data/held_bottle_wide.npz``, with its true axis in G)
    and the shipped checkpoint's ten demonstrated ones (3.0-3.5 cm): registered alone, they tilt
    off its axis by up to 12 degrees, which tilts the releases as much; with the fitted axes
    aligned, by under 1.5 degrees."""
    from manip_system.learning.pose_model import load_task_models

    data = np.load(Path(__file__).parent / "data" / "held_bottle_wide.npz")
    arrangements = load_task_models("bottle_on_tray", stages=("place",))["place"].patches
    cfg = arrangements.config
    held_now = held_points(data["grasp_xyz_G"].astype(np.float64), cfg)
    truth = data["axis_G"] / np.linalg.norm(data["axis_G"])

    def off_axis(T: np.ndarray, a_d: np.ndarray) -> float:
        return float(np.degrees(np.arccos(min(1.0, abs(float((T[:3, :3] @ a_d) @ truth))))))

    alone, aligned = [], []
    for d in range(len(arrangements)):
        a_d = arrangements.axes[d]
        assert a_d is not None and abs(a_d[2]) > 0.999  # every demonstrated bottle hangs along z_G
        T, r = register_held(arrangements.held_points(d), held_now, cfg, arrangements.contact_weights[d])
        assert np.isfinite(r)
        a_now = cylinder_axis(held_now, T[:3, :3] @ a_d)
        assert a_now is not None
        T2 = align_axis(T, arrangements.held_points(d), a_d, a_now)
        assert np.allclose(T2[:3, :3] @ a_d, a_now, atol=1e-9)
        alone.append(off_axis(T, a_d))
        aligned.append(off_axis(T2, a_d))
    assert max(alone) > 8.0 and np.median(alone) > 4.0, alone
    assert max(aligned) < 1.5, aligned
    # a cloud that is not round has no axis
    box = np.random.default_rng(0).uniform([-0.05, -0.01, 0.03], [0.05, 0.01, 0.15], (800, 3))
    assert cylinder_axis(box, np.array([0.0, 0.0, 1.0])) is None


def test_a_handle_round_a_peg_is_not_end_on(world) -> None:
    assert world[0].far_ends == [None]


def test_the_shipped_bottle_releases_are_end_on_and_the_mug_releases_are_not() -> None:
    from manip_system.learning.pose_model import load_task_models

    bottle = load_task_models("bottle_on_tray", stages=("place",))["place"].patches
    mug = load_task_models("mug_on_hanger", stages=("place",))["place"].patches
    assert all(u is not None and u @ [0.0, 0.0, 1.0] > 0.95 for u in bottle.far_ends)  # the base, along +z_G
    assert all(u is None for u in mug.far_ends)


def _hanger(rng: np.random.Generator, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """A hanger in the demonstrated G: a peg (radius 3 mm) along y_G through the handle of
    :func:`_held_object`, from a post (radius 1.2 cm, along z_G, many more points than the peg's
    stretch near the handle), the peg tilted ``tilt`` [rad] about x_G where it leaves the post.
    Returns (points, the tilt as a transform in G)."""
    a, b = np.meshgrid(np.arange(-0.05, 0.05, 0.002), np.linspace(0, 2 * np.pi, 10, endpoint=False))
    peg = np.stack([-0.075 + 0.003 * np.cos(b.ravel()), a.ravel(), 0.05 + 0.003 * np.sin(b.ravel())], 1)
    pivot = np.array([-0.075, -0.05, 0.05])
    R = _pose([tilt, 0.0, 0.0], [0.0, 0.0, 0.0])
    R[:3, 3] = pivot - R[:3, :3] @ pivot
    h, s = np.meshgrid(np.arange(-0.02, 0.12, 0.002), np.linspace(0, 2 * np.pi, 24, endpoint=False))
    post = np.stack([-0.075 + 0.012 * np.cos(s.ravel()), -0.062 + 0.012 * np.sin(s.ravel()), h.ravel()], 1)
    pts = np.concatenate([_move(R, peg), post])
    return pts + rng.normal(0.0, 2e-4, pts.shape), R


def test_a_peg_at_another_angle_is_met_on_its_local_part() -> None:
    """The current hanger's peg leaves its post 10 degrees steeper than the demonstrated one's: the
    whole fixture's alignment settles between post and peg, the release 5-7 degrees off the peg;
    the local steps on the peg's stretch through the handle put it back on it (within the
    registration's few degrees: the clouds are thinned to 4 mm voxels)."""
    rng = np.random.default_rng(0)
    X_d = _pose([0.4, -0.3, 2.5], [0.4, 0.1, 0.3])
    demo = _Demo(_Stage(_cloud(_move(X_d, _hanger(rng, 0.0)[0]), "W"), _cloud(_held_object(rng), "G"), X_d))
    arrangements = build_arrangements([demo])
    held_part, fixture_part = arrangements.local_parts[0]
    assert 0 < held_part.sum() < len(held_part) and 0 < fixture_part.sum() < len(fixture_part)
    scene, R = _hanger(np.random.default_rng(2), np.radians(10.0))
    D = _pose([1.0, 0.5, -0.7], [0.2, -0.3, 0.1])
    X_true = D @ X_d @ R  # the object held as demonstrated, tilted with the peg
    X = _perturbed(X_true, 6, 1, shift=0.008, turn=np.radians(6.0))
    grasp = _held_object(np.random.default_rng(1))

    def off_peg(X_WG: np.ndarray) -> np.ndarray:  # the angle between the releases' and the peg's y_G
        return np.degrees(np.arccos(np.clip(np.abs(X_WG[:, :3, 1] @ X_true[:3, 1]), -1.0, 1.0)))

    local = off_peg(refine_releases(X, _move(D @ X_d, scene), grasp, arrangements).X_WG)
    whole = DemoArrangements(arrangements.held, arrangements.held_offsets, arrangements.fixture,
                             arrangements.fixture_offsets, ArrangementConfig(local_steps=0))
    settled = off_peg(refine_releases(X, _move(D @ X_d, scene), grasp, whole).X_WG)
    assert np.all(local < 3.5), local
    assert np.median(settled) > 5.0, settled


def _mug(rng: np.random.Generator, radius: float) -> np.ndarray:
    """:func:`_held_object` with a body of ``radius`` [m]; the handle 1.5 cm beyond its far wall."""
    phi, z = np.meshgrid(np.linspace(0, 2 * np.pi, 95, endpoint=False), np.arange(0.0, 0.09, 0.002))
    body = np.stack([-radius + radius * np.cos(phi.ravel()), radius * np.sin(phi.ravel()), z.ravel()], 1)
    t, s = np.meshgrid(np.arange(0.0, 0.04, 0.002), np.linspace(0, 2 * np.pi, 8, endpoint=False))
    handle = np.stack([-2 * radius - 0.015 + 0.004 * np.cos(s.ravel()), 0.004 * np.sin(s.ravel()), 0.03 + t.ravel()], 1)
    fingers = rng.uniform([-0.01, -0.01, -0.03], [0.01, 0.01, 0.015], (200, 3))
    pts = np.concatenate([body, handle, fingers])
    return pts + rng.normal(0.0, 2e-4, pts.shape)


def test_a_wider_mug_is_registered_on_the_part_that_meets_the_fixture(world) -> None:
    """A body 4 mm wider than the demonstrated one turns the weighted whole-object registration 5
    degrees; finished on the part near the fixture (:func:`register_local`) it is within 2."""
    arrangements = world[0]
    cfg = arrangements.config
    held_d, part = arrangements.held_points(0), arrangements.local_parts[0][0]
    now = held_points(_mug(np.random.default_rng(1), 0.034), cfg)
    tree = cKDTree(now)
    T_true = _pose([0, 0, 0], [-0.008, 0.0, 0.0])  # the handle, 8 mm further out

    def turn(T: np.ndarray) -> float:
        return _errors(T, T_true)[1]

    T, r = register_held(held_d, now, cfg, arrangements.contact_weights[0], tree=tree)
    assert np.isfinite(r) and turn(T) > 3.5
    T_local = register_local(T, held_d, part, now, tree, cfg)
    assert turn(T_local) < 2.0 and _errors(T_local, T_true)[0] < 0.003
    off = ArrangementConfig(local_steps=0)
    assert np.array_equal(register_local(T, held_d, part, now, tree, off), T)
