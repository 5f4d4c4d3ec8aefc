"""Training: the loss falls on two tiny demos, checkpoints hold everything, resume is exact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny import TINY

from manip_system.core.config import to_dict
from manip_system.learning.checkpoint import load_checkpoint, save_checkpoint, strip_checkpoint
from manip_system.learning.dataset import dataset_fingerprint, synthetic_demo
from manip_system.learning.diffusion import DiffusionConfig
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.schedules import TrainTimeConfig
from manip_system.learning.score_model import ScoreModel
from manip_system.learning.train import TrainConfig, config_from_dict, scene_graph_variants, train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def demos() -> list:
    return [synthetic_demo(i, n_scene=300, n_grasp=60) for i in range(2)]


def _cfg(**kw) -> TrainConfig:
    base = dict(model=TINY, checkpoint_every=1000, threads=1, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def test_loss_decreases(tmp_path: Path, demos: list) -> None:
    # translation weighted in metres (it is learned fastest); 16 times in [0.05, 1] per step
    cfg = _cfg(
        steps=80,
        lr=1e-2,
        diffusion=DiffusionConfig(loss_length_unit=1.0),
        times=TrainTimeConfig(intervals=((0.05, 1.0),), samples_per_interval=16),
    )
    report = train(demos, "pick", tmp_path / "pick.pt", cfg, progress=False)
    losses = np.array([row[1] for row in report["loss_curve"]])
    assert len(losses) == 80 and report["steps"] == 80 and report["start_step"] == 0
    first, last = losses[:20].mean(), losses[-20:].mean()
    assert last < 0.8 * first, (first, last)
    assert report["final_loss"] == pytest.approx(report["loss_curve"][-1][2])
    assert report["steps_per_s"] > 0 and report["wall_s"] > 0
    assert report["fingerprint"] == dataset_fingerprint(demos) and report["task"] == "synthetic_mug"


def test_checkpoint_content_and_config_round_trip(tmp_path: Path, demos: list) -> None:
    cfg = _cfg(steps=4, checkpoint_every=2)
    path = tmp_path / "place.pt"
    train(demos, "place", path, cfg, progress=False)
    ckpt = load_checkpoint(path)
    assert (ckpt.task, ckpt.stage, ckpt.step) == ("synthetic_mug", "place", 4)
    assert ckpt.fingerprint == dataset_fingerprint(demos)
    assert config_from_dict(ckpt.config) == cfg  # resolved, incl. model, kernel and times
    assert ckpt.config["diffusion"]["kernel"] == {"rotation_scale": 2.5, "translation_scale": 0.15}
    assert ckpt.optimizer is not None and ckpt.rng is not None and ckpt.losses.shape == (4,)
    # loads without executing code
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "manip_system.PoseCheckpoint" and raw["version"] == 1
    small = tmp_path / "shipped.pt"
    n_bytes = strip_checkpoint(path, small)
    stripped = load_checkpoint(small)
    assert stripped.optimizer is None and n_bytes < path.stat().st_size
    assert all(torch.equal(stripped.model[k], ckpt.model[k]) for k in ckpt.model)


def test_resume_continues_exactly(tmp_path: Path, demos: list) -> None:
    # A constant rate: the cosine schedule spans `steps`, which a resume may extend.
    lr = {"lr": 1e-3, "lr_final": 1e-3}
    straight = tmp_path / "straight.pt"
    train(demos, "pick", straight, _cfg(steps=6, **lr), progress=False)
    split = tmp_path / "split.pt"
    first = train(demos, "pick", split, _cfg(steps=3, **lr), progress=False)
    assert load_checkpoint(split).step == 3
    second = train(demos, "pick", split, _cfg(steps=6, **lr), resume=True, progress=False)
    assert second["start_step"] == 3 and second["steps"] == 6
    a, b = load_checkpoint(straight), load_checkpoint(split)
    assert b.step == 6
    for k in a.model:
        torch.testing.assert_close(a.model[k], b.model[k], rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.losses.numpy(), b.losses.numpy(), rtol=1e-5)
    assert [r[1] for r in second["loss_curve"][:3]] == [r[1] for r in first["loss_curve"]]


def test_resume_rejects_mismatches(tmp_path: Path, demos: list) -> None:
    path = tmp_path / "c.pt"
    train(demos, "pick", path, _cfg(steps=2), progress=False)
    with pytest.raises(ValueError, match="TrainConfig.lr"):
        train(demos, "pick", path, _cfg(steps=4, lr=3e-4), resume=True, progress=False)
    with pytest.raises(ValueError, match="fingerprint"):
        train(demos[:1], "pick", path, _cfg(steps=4), resume=True, progress=False)
    with pytest.raises(ValueError, match="pick, cannot resume synthetic_mug/place"):
        train(demos, "place", path, _cfg(steps=4), resume=True, progress=False)


def test_bad_inputs_and_files(tmp_path: Path, demos: list) -> None:
    with pytest.raises(ValueError, match="TrainConfig.steps"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="TrainConfig.position_noise"):
        TrainConfig(position_noise=-1.0)
    with pytest.raises(ValueError, match="TrainConfig.device"):
        TrainConfig(device="tpu")
    with pytest.raises(ValueError, match="stage must be one of"):
        train(demos, "lift", tmp_path / "x.pt", _cfg(steps=1), progress=False)
    other = synthetic_demo(5, task="other", n_scene=50, n_grasp=12)
    with pytest.raises(ValueError, match="mix tasks"):
        train([*demos, other], "pick", tmp_path / "x.pt", _cfg(steps=1), progress=False)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"bad\.pt: not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"format": "manip_system.PoseCheckpoint", "version": 9}, bad)
    with pytest.raises(ValueError, match="version 9 is not supported"):
        load_checkpoint(bad)


def test_config_dict_is_json_ready() -> None:
    import json

    d = to_dict(TrainConfig())
    assert config_from_dict(json.loads(json.dumps(d))) == TrainConfig()
    assert TrainConfig().times.batch_size == 96
    # the fine interval reaches below the sampler's end; translation weighted per 0.1 m
    assert min(lo for lo, _ in TrainConfig().times.intervals) == 0.0005
    assert TrainConfig().diffusion.loss_length_unit == 0.1 and TrainConfig().lr == 1e-3


def test_save_checkpoint_is_atomic(tmp_path: Path, demos: list) -> None:
    path = tmp_path / "a.pt"
    train(demos, "pick", path, _cfg(steps=1), progress=False)
    ckpt = load_checkpoint(path)
    save_checkpoint(path, ckpt)
    assert not (tmp_path / "a.pt.tmp").exists() and load_checkpoint(path).step == 1


def test_learning_rate_follows_a_cosine_from_lr_to_lr_final() -> None:
    from manip_system.learning.train import learning_rate

    cfg = TrainConfig(steps=101, lr=1e-3, lr_final=1e-4)
    assert learning_rate(cfg, 0) == pytest.approx(1e-3, rel=1e-12)
    assert learning_rate(cfg, 50) == pytest.approx(5.5e-4, rel=1e-12)
    assert learning_rate(cfg, 100) == pytest.approx(1e-4, rel=1e-12)
    rates = [learning_rate(cfg, i) for i in range(101)]
    assert all(b <= a for a, b in zip(rates, rates[1:]))
    with pytest.raises(ValueError, match="lr_final"):
        TrainConfig(lr=1e-3, lr_final=2e-3)


def test_scene_graph_variants_resample_nodes(demos: list) -> None:
    model = ScoreModel(TINY)
    scene = PointCloud.from_numpy(demos[0].pick.scene, dtype=model.dtype)
    N = scene.xyz.shape[0]
    graphs = scene_graph_variants(model, scene, 4, 0.8, torch.Generator().manual_seed(3))
    assert len(graphs) == 4
    ref = model.prepare_scene(scene)
    # the first is the graph inference builds
    for a, b in zip(graphs[0].positions, ref.positions):
        assert torch.equal(a, b)
    for g in graphs[1:]:
        raw = g.positions[0] + g.centroid
        assert raw.shape[0] == round(0.8 * N)
        # a subset of the scene's points (up to the re-centring's rounding)
        d = torch.cdist(raw, scene.xyz, compute_mode="donot_use_mm_for_euclid_dist").amin(1)
        assert float(d.max()) < 1e-6
        # level-1 nodes fall elsewhere: most are not nodes of the deterministic graph
        moved = torch.cdist(g.positions[1] + g.centroid, ref.positions[1] + ref.centroid, compute_mode="donot_use_mm_for_euclid_dist").amin(1)
        assert float((moved > 1e-6).float().mean()) > 0.3
    again = scene_graph_variants(model, scene, 4, 0.8, torch.Generator().manual_seed(3))
    assert all(torch.equal(a.positions[1], b.positions[1]) for a, b in zip(graphs, again))
    with pytest.raises(ValueError, match="TrainConfig.scene_keep"):
        TrainConfig(scene_keep=0.0)
    with pytest.raises(ValueError, match="TrainConfig.scene_variants"):
        TrainConfig(scene_variants=0)
