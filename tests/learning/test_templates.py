"""Demonstration templates: zero energy at a demonstrated pose, left invariance, storage, ranking."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny import TINY

from manip_system.learning import se3
from manip_system.learning.checkpoint import load_checkpoint, save_checkpoint
from manip_system.learning.dataset import synthetic_demo
from manip_system.learning.pose_model import PoseModel
from manip_system.learning.sampler import FAST, rank
from manip_system.learning.score_model import ScoreModel
from manip_system.learning.templates import (
    DemoTemplates,
    build_templates,
    demonstrated_approach,
    template_energy,
    template_match,
    transferred_approach,
)
from manip_system.learning.train import TrainConfig, attach_templates, train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def demos() -> list:
    return [synthetic_demo(i, n_scene=300, n_grasp=60) for i in range(2)]


@pytest.fixture(scope="module")
def model() -> ScoreModel:
    torch.manual_seed(0)
    return ScoreModel(TINY, dtype=torch.float64).eval()


def _near(X: torch.Tensor, n: int, seed: int, scale: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xi = scale * torch.randn(n, 6, generator=g, dtype=torch.float64)
    return X[None] @ se3.se3_exp(xi)


def test_energy_is_zero_at_a_demonstrated_pose_and_grows_away(model, demos) -> None:
    tpl = build_templates(model, demos, "pick", num_points=6)
    assert len(tpl) == 2 and tuple(tpl.points.shape) == (2, 6, 3)
    assert tuple(tpl.descriptors.shape) == (2, 6, TINY.descriptor_channels, 9)
    assert torch.allclose(tpl.weights.sum(1), torch.ones(2, dtype=torch.float64), atol=1e-12)
    s = demos[0].pick
    enc = model.encode_scene(s.scene)
    X0 = torch.as_tensor(s.X_WG, dtype=torch.float64)
    X = torch.cat([X0[None], _near(X0, 4, 0, 1e-3), _near(X0, 4, 1, 0.3)])
    e = template_energy(model, enc, X, tpl)
    assert e.shape == (9,) and e.dtype == torch.float64
    assert float(e[0]) < 1e-20  # the demo's own template matches exactly
    assert bool((e[1:] > 1e-8).all())
    # the field is continuous: 1 mm / mrad away the energy is a small fraction of that far away
    assert float(e[1:5].max()) < 0.05 * float(e[5:].min())


def test_energy_is_left_invariant(model, demos) -> None:
    tpl = build_templates(model, demos, "pick")
    s = demos[1].pick
    X = _near(torch.as_tensor(s.X_WG, dtype=torch.float64), 5, 2, 0.1)
    D = se3.se3_exp(torch.tensor([[0.4, -1.1, 2.0, 0.3, -0.2, 0.5]], dtype=torch.float64))[0]
    e = template_energy(model, model.encode_scene(s.scene), X, tpl)
    moved = s.scene.transformed(D.numpy(), "W")
    e_moved = template_energy(model, model.encode_scene(moved), D @ X, tpl)
    assert torch.allclose(e, e_moved, rtol=1e-8, atol=1e-12), (e, e_moved)


def test_state_round_trip_and_bad_templates(model, demos) -> None:
    tpl = build_templates(model, demos, "place", num_points=100)  # more than the model's 8 points
    assert tpl.points.shape[1] == TINY.grasp_points
    back = DemoTemplates.from_state(tpl.state())
    assert torch.equal(back.descriptors, tpl.descriptors) and back.time == pytest.approx(tpl.time)
    with pytest.raises(ValueError, match="keys"):
        DemoTemplates.from_state({"points": tpl.points})
    with pytest.raises(ValueError, match=r"points \[D, M, 3\]"):
        replace(tpl, points=tpl.points[:, :3])
    with pytest.raises(ValueError, match="NaN"):
        replace(tpl, descriptors=tpl.descriptors * float("nan"))
    with pytest.raises(ValueError, match="time"):
        replace(tpl, time=0.0)
    with pytest.raises(ValueError, match="at least one"):
        build_templates(model, [], "pick")


def _with_approach(demo, stage: str, a_W) -> object:
    return replace(demo, meta=dict(demo.meta, approach_W={stage: list(a_W)}))


def test_demonstrated_approach_is_carried_over_by_the_best_template(model, demos) -> None:
    rng = np.random.default_rng(3)
    a_W = [rng.normal(size=3) for _ in demos]
    a_W = [a / np.linalg.norm(a) for a in a_W]
    with_a = [_with_approach(d, "place", a) for d, a in zip(demos, a_W)]
    tpl = build_templates(model, with_a, "place")
    assert tpl.approach_G is not None and tuple(tpl.approach_G.shape) == (2, 3)
    for d, a in zip(with_a, a_W):  # a_G = R_dᵀ a_W
        i = with_a.index(d)
        assert np.allclose(tpl.approach_G[i].numpy(), d.place.X_WG[:3, :3].T @ a, atol=1e-12)
    # at a demonstrated pose its own template matches (E = 0) and gives back its world approach
    s = with_a[1].place
    enc = model.encode_scene(s.scene)
    X = torch.as_tensor(s.X_WG, dtype=torch.float64)[None]
    e, index = template_match(model, enc, X, tpl)
    assert int(index[0]) == 1 and float(e[0]) < 1e-20
    assert torch.equal(e, template_energy(model, enc, X, tpl))
    u = transferred_approach(X, tpl, index)
    assert np.allclose(u[0].numpy(), a_W[1], atol=1e-12)
    # moving the scene and the poses by D turns the carried-over directions by R_D
    Xs = _near(X[0], 4, 7, 0.1)
    D = se3.se3_exp(torch.tensor([[1.2, 0.3, -0.7, 0.2, 0.4, -0.1]], dtype=torch.float64))[0]
    e1, i1 = template_match(model, enc, Xs, tpl)
    e2, i2 = template_match(model, model.encode_scene(s.scene.transformed(D.numpy(), "W")), D @ Xs, tpl)
    assert torch.equal(i1, i2) and torch.allclose(e1, e2, rtol=1e-8, atol=1e-12)
    u1, u2 = transferred_approach(Xs, tpl, i1), transferred_approach(D @ Xs, tpl, i2)
    assert torch.allclose(u2, u1 @ D[:3, :3].T, atol=1e-10)
    # stored and restored with the rest
    back = DemoTemplates.from_state(tpl.state())
    assert torch.equal(back.approach_G, tpl.approach_G)


def test_approach_only_when_every_demonstration_recorded_one(model, demos) -> None:
    one = [_with_approach(demos[0], "place", [0.0, 0.0, -2.0]), demos[1]]
    assert demonstrated_approach(one[0], "place") == pytest.approx([0.0, 0.0, -1.0])
    assert demonstrated_approach(one[0], "pick") is None and demonstrated_approach(demos[1], "place") is None
    tpl = build_templates(model, one, "place")
    assert tpl.approach_G is None and "approach_G" not in tpl.state()
    assert transferred_approach(torch.eye(4, dtype=torch.float64)[None], tpl, torch.zeros(1)) is None
    with pytest.raises(ValueError, match=r"approach_W.*finite non-zero"):
        demonstrated_approach(_with_approach(demos[0], "place", [0.0, 0.0, 0.0]), "place")
    both = [_with_approach(d, "place", [0.0, 0.0, -1.0]) for d in demos]
    tpl = build_templates(model, both, "place")
    with pytest.raises(ValueError, match="unit vectors"):
        replace(tpl, approach_G=2 * tpl.approach_G)
    with pytest.raises(ValueError, match="unit vectors"):
        replace(tpl, approach_G=tpl.approach_G[:1])


def test_rank_energy_bonus() -> None:
    # cluster A: 3 samples at the origin (high energy); cluster B: 2 samples 5 cm away (low energy)
    X = torch.eye(4, dtype=torch.float64).repeat(6, 1, 1)
    X[3:5, 0, 3] = 0.05
    X[5, 0, 3] = 0.5
    res = torch.ones(6, dtype=torch.float64)
    energy = torch.tensor([1.0, 1.0, 1.0, 0.1, 0.1, 1.0], dtype=torch.float64)
    idx, _, _ = rank(X, res, 3, FAST)
    assert int(idx[0]) in (0, 1, 2)  # density alone prefers the bigger cluster
    idx, scores, _ = rank(X, res, 3, FAST, energy=energy)
    assert int(idx[0]) in (3, 4) and int(idx[1]) in (0, 1, 2)
    # score: (f + w(c - ρ) + γ(c - min(E/med, c))) / (1 + wc + γc), med E = 1, ρ = 1
    w, c, g = FAST.residual_weight, FAST.residual_cap, FAST.template_weight
    expect = (2 / 6 + w * (c - 1) + g * (c - 0.1)) / (1 + w * c + g * c)
    assert float(scores[0]) == pytest.approx(expect, rel=1e-6)  # scores are float32
    off = replace(FAST, template_weight=0.0)
    assert int(rank(X, res, 3, off, energy=energy)[0][0]) in (0, 1, 2)
    with pytest.raises(ValueError, match="energy"):
        rank(X, res, 3, FAST, energy=energy[:4])
    with pytest.raises(ValueError, match="template_weight"):
        replace(FAST, template_weight=-1.0)


def test_training_stores_templates_and_propose_uses_them(tmp_path: Path, demos) -> None:
    path = tmp_path / "pick.pt"
    cfg = TrainConfig(model=TINY, steps=3, checkpoint_every=1000, threads=1, seed=0)
    report = train(demos, "pick", path, cfg, progress=False)
    assert report["templates"] == 2
    pm = PoseModel.load(path)
    assert pm.templates is not None and len(pm.templates) == 2 and pm.info["templates"] == 2
    s = demos[0].pick
    props = pm.propose(s.scene, s.grasp, num_samples=4, seed=0)
    energies = props.info["template_energy"]
    assert len(energies) == 4 and all(math.isfinite(e) and e >= 0 for e in energies)
    assert "approach_hint_W" not in props.info  # the synthetic demos recorded no approach
    # attach_templates recomputes exactly what training stored
    before = load_checkpoint(path).templates
    assert attach_templates(path, demos) == 2
    after = load_checkpoint(path).templates
    assert all(torch.equal(before[k], after[k]) for k in before)
    # the wrong demonstrations are refused, naming the mismatch
    other = [synthetic_demo(5, n_scene=300, n_grasp=60)]
    with pytest.raises(ValueError, match="not the ones the model was trained on"):
        attach_templates(path, other)
    # a checkpoint without templates still loads and proposes (ranking without the bonus)
    ckpt = load_checkpoint(path)
    ckpt.templates = None
    save_checkpoint(tmp_path / "plain.pt", ckpt)
    plain = PoseModel.load(tmp_path / "plain.pt")
    assert plain.templates is None and plain.info["templates"] == 0
    p2 = plain.propose(s.scene, s.grasp, num_samples=4, seed=0)
    assert "template_energy" not in p2.info
    assert np.all(np.diff(p2.scores) <= 1e-12)
    # demonstrations with their approach (meta is not part of the fingerprint): each candidate
    # gets a world approach direction from its best-matching template
    assert attach_templates(path, [_with_approach(d, "pick", [0.0, 0.0, -1.0]) for d in demos]) == 2
    hinted = PoseModel.load(path).propose(s.scene, s.grasp, num_samples=4, seed=0)
    hint = np.asarray(hinted.info["approach_hint_W"])
    assert hint.shape == (4, 3) and np.allclose(np.linalg.norm(hint, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(hinted.X_WG, props.X_WG)  # the ranking itself is unchanged
