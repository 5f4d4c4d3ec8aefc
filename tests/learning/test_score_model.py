"""The bi-equivariant score model: equivariance laws, invariances, batching, I/O, golden output.

Golden output: ``tests/learning/data/score_golden.json`` (inputs and outputs) and
``tests/learning/data/score_golden.safetensors`` (the tiny seeded model). After an intended change
of the model's forward pass, regenerate both with

    MANIP_SYSTEM_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest tests/learning/test_score_model.py -k golden

and say in the commit message why the outputs changed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from manip_system.core import types as core_types
from manip_system.core.config import ConfigError, load_dataclass
from manip_system.learning import PointCloud, SceneEncoding, ScoreModel, ScoreModelConfig, diffusion
from manip_system.learning.bench_model import synthetic_gripper, synthetic_scene
from manip_system.learning.encoder import _e3nn_sh9, soft_cutoff, spherical_harmonics9
from manip_system.learning.equivariance import assert_bi_equivariant, bi_equivariance_errors
from manip_system.learning.field import channel_gate

DATA = Path(__file__).parent / "data"

#: Small but complete: three scales, every layer present.
SMALL = ScoreModelConfig(
    channels=4,
    descriptor_channels=4,
    grasp_channels=4,
    head_channels=3,
    scale_points=(128, 32, 8),
    grasp_points=8,
    n_radial=6,
    radial_hidden=8,
    n_geo=4,
    time_dim=8,
)
X_DEMO = torch.tensor(
    [[1.0, 0, 0, 0.23], [0, -1.0, 0, 0.35], [0, 0, -1.0, 0.12], [0, 0, 0, 1.0]], dtype=torch.float64
)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """One intra-op thread here (restored after): on the shared 2-core CPU two threads spin-wait."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _model(dtype=torch.float64, config=SMALL, seed=0) -> ScoreModel:
    torch.manual_seed(seed)
    return ScoreModel(config, dtype=dtype)


@pytest.fixture(scope="module")
def clouds() -> tuple[PointCloud, PointCloud]:
    scene, grasp = synthetic_scene(1200, seed=3), synthetic_gripper(150, seed=4)
    return scene.to(dtype=torch.float64), grasp.to(dtype=torch.float64)


@pytest.fixture(scope="module")
def poses(clouds) -> tuple[torch.Tensor, torch.Tensor]:
    """Noisy poses around a demo grasp, where the scene field is non-zero."""
    scene, grasp = clouds
    t = torch.tensor([0.02, 0.1, 0.4, 1.0], dtype=torch.float64)
    batch = diffusion.corrupt(
        X_DEMO, scene.xyz, grasp.xyz, t, generator=torch.Generator().manual_seed(0)
    )
    return batch.X, t


def _train(model: ScoreModel, scene: PointCloud, grasp: PointCloud, steps: int) -> list[float]:
    gen = torch.Generator().manual_seed(1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    graph = model.prepare_scene(scene)
    losses = []
    for _ in range(steps):
        t = (torch.rand(8, generator=gen, dtype=torch.float64) * 0.9 + 0.05).to(model.dtype)
        batch = diffusion.corrupt(X_DEMO.to(model.dtype), scene.xyz, grasp.xyz, t, generator=gen)
        s_omega, s_v = model.score(batch.X, batch.t, model.encode_scene(graph), grasp)
        loss = batch.loss(s_omega, s_v)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


@pytest.fixture(scope="module")
def trained(clouds) -> tuple[ScoreModel, list[float]]:
    model = _model()
    losses = _train(model, *clouds, steps=6)
    return model, losses


def test_bi_equivariance_float64_untrained(clouds, poses):
    errors = assert_bi_equivariant(
        _model(), *clouds, *poses, generator=torch.Generator().manual_seed(0)
    )
    assert errors["left"] < 1e-9 and errors["right"] < 1e-9


def test_bi_equivariance_float32_untrained(clouds, poses):
    X, t = poses
    model = _model(torch.float32)
    scene, grasp = (c.to(dtype=torch.float32) for c in clouds)
    assert_bi_equivariant(
        model, scene, grasp, X.float(), t.float(), generator=torch.Generator().manual_seed(1)
    )


def test_bi_equivariance_after_training(trained, clouds, poses):
    model, losses = trained
    assert all(np.isfinite(losses))
    assert_bi_equivariant(model, *clouds, *poses, generator=torch.Generator().manual_seed(2))
    model32 = ScoreModel(model.config, dtype=torch.float32)
    model32.load_state_dict(model.state_dict())
    scene, grasp = (c.to(dtype=torch.float32) for c in clouds)
    X, t = poses
    assert_bi_equivariant(
        model32, scene, grasp, X.float(), t.float(), generator=torch.Generator().manual_seed(3)
    )


def test_training_changes_weights_and_outputs(trained, clouds, poses):
    model, _ = trained
    fresh = _model()
    with torch.no_grad():
        a = fresh.score(*poses, fresh.encode_scene(clouds[0]), clouds[1])
        b = model.score(*poses, model.encode_scene(clouds[0]), clouds[1])
    assert float((a[0] - b[0]).abs().max()) > 1e-3


def test_default_config_float32_equivariance_2k_points():
    scene, grasp = synthetic_scene(2000), synthetic_gripper(300)
    t = torch.tensor([0.05, 0.5])
    X = diffusion.corrupt(
        X_DEMO.float(), scene.xyz, grasp.xyz, t, generator=torch.Generator().manual_seed(5)
    ).X
    torch.manual_seed(0)
    model = ScoreModel()
    assert model.config == ScoreModelConfig()
    errors = assert_bi_equivariant(
        model, scene, grasp, X, t, n_trials=1, generator=torch.Generator().manual_seed(4)
    )
    assert errors["left"] < 1e-4


def test_equivariance_check_detects_a_broken_law(clouds, poses):
    class Broken:  # adds a fixed vector to s_v: still left-invariant, no longer right-equivariant
        def __init__(self, model):
            self.model, self.dtype = model, model.dtype

        def encode_scene(self, scene):
            return self.model.encode_scene(scene)

        def score(self, X, t, enc, grasp):
            s_omega, s_v = self.model.score(X, t, enc, grasp)
            return s_omega, s_v + torch.tensor([0.0, 0.0, 1.0], dtype=s_v.dtype)

    broken = Broken(_model())
    gen = torch.Generator().manual_seed(0)
    errors = bi_equivariance_errors(broken, *clouds, *poses, n_trials=1, generator=gen)
    assert errors["right"] > 1e-3 and errors["left"] < 1e-9
    with pytest.raises(AssertionError, match="not bi-equivariant"):
        assert_bi_equivariant(broken, *clouds, *poses, n_trials=1, generator=gen)


def test_point_order_invariance(clouds, poses):
    model, (scene, grasp) = _model(), clouds
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        a = model.score(*poses, model.encode_scene(scene), grasp)
        ps = scene.permuted(torch.randperm(len(scene), generator=g))
        pg = grasp.permuted(torch.randperm(len(grasp), generator=g))
        b = model.score(*poses, model.encode_scene(ps), pg)
    for x, y in zip(a, b):
        assert torch.allclose(x, y, rtol=0, atol=1e-10 * float(x.abs().max()))


def test_batch_equals_single_calls(clouds, poses):
    model, (scene, grasp) = _model(), clouds
    X, t = poses
    with torch.no_grad():
        enc = model.encode_scene(scene)
        s_omega, s_v = model.score(X, t, enc, grasp)
        for b in range(X.shape[0]):
            o1, v1 = model.score(X[b : b + 1], t[b : b + 1], enc, grasp)
            assert torch.allclose(o1[0], s_omega[b], rtol=1e-12, atol=1e-14)
            assert torch.allclose(v1[0], s_v[b], rtol=1e-12, atol=1e-14)


def test_field_is_continuous_in_the_pose(clouds):
    """Sliding the gripper 10 cm through the scene in 0.5 mm steps: no jumps (soft cut-offs)."""
    model, (scene, grasp) = _model(), clouds
    X = X_DEMO.repeat(200, 1, 1)
    X[:, 2, 3] = torch.linspace(0.02, 0.12, 200, dtype=torch.float64)
    with torch.no_grad():
        s_omega, s_v = model.score(
            X, torch.full((200,), 0.1, dtype=torch.float64), model.encode_scene(scene), grasp
        )
    for s in (s_omega, s_v):
        jumps = (s[1:] - s[:-1]).abs().max()
        assert float(jumps) < 0.05 * float(s.abs().max())
        assert float(s.abs().max()) > 0  # the path crosses the scene


def _dense_scene_field(field, y, batch, temb, nodes):
    """The scene field's formula over all (query, node) pairs at once, masked by the radii."""
    S, G = field.n_scales, field.n_geo
    d = y[:, None, :] - nodes.positions[None]  # [Q, N, 3]
    u = d / nodes.radius[None, :, None]
    norm = torch.linalg.vector_norm(u, dim=-1)
    inside = (torch.linalg.vector_norm(d, dim=-1) < nodes.radius[None]).to(y.dtype)
    rbf, cut = field.basis(norm.reshape(-1)), soft_cutoff(norm) * inside  # [Q*N, n], [Q, N]
    rbf = rbf.view(*norm.shape, -1)
    onehot = torch.nn.functional.one_hot(nodes.scale, S).to(y.dtype)  # [N, S]
    rad_att = torch.einsum("qnk,sk,ns->qn", rbf, field.rad_att, onehot)
    t_att = field.time_att(temb)[batch] @ onehot.T  # [Q, N]
    att = torch.sigmoid(nodes.keys[None] + rad_att + t_att) * cut
    x = torch.einsum("qn,ncm->qcm", att, nodes.features)
    rho = torch.einsum("qnk,ksg,ns->qng", rbf, field.rad_geo.view(-1, S, G), onehot)
    g = nodes.geo[None] * rho * cut[..., None]  # [Q, N, G]
    Y = spherical_harmonics9(u.reshape(-1, 3)).view(*norm.shape, 9)
    geo = torch.einsum("qng,qnm,ns->qsgm", g, Y, onehot).reshape(y.shape[0], S * G, 9)
    x = (x + field.geo_mix(geo)) * field.norm
    return channel_gate(x, field.time_gate(temb).view(-1, field.out_channels, 3)[batch])


def test_spherical_harmonics_equal_e3nn_in_both_layouts():
    """The written-out harmonics are e3nn's (component normalisation, unnormalised input)."""
    u = torch.randn(500, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 0.7
    ref = _e3nn_sh9(u)
    Y, rows = spherical_harmonics9(u), spherical_harmonics9(u, by_row=True)
    assert Y.shape == (500, 9) and rows.shape == (9, 500) and rows.is_contiguous()
    assert float(ref.abs().max()) > 1.0
    assert torch.allclose(Y, ref, rtol=0, atol=1e-13)
    assert torch.equal(rows.T, Y)


def test_scene_field_equals_its_formula_over_all_pairs(clouds, poses):
    """The sparse sums (CSR over sorted edges) equal a dense evaluation, values and gradients."""
    (scene, grasp), (X, t) = clouds, poses
    model = _model()
    field = model.scene_field
    enc = model.encode_scene(scene)
    points = model.encode_grasp(grasp).points
    y = (points[None] @ X[:, :3, :3].transpose(1, 2) + (X[:, :3, 3] - enc.centroid)[:, None]).reshape(-1, 3)
    batch = torch.arange(X.shape[0]).repeat_interleave(points.shape[0])
    temb = model.time_embedding(t)
    probe = torch.randn(y.shape[0], field.out_channels, 9, generator=torch.Generator().manual_seed(5),
                        dtype=torch.float64)
    outs, grads = [], []
    for f in (field, lambda *a: _dense_scene_field(field, *a)):
        model.zero_grad()
        out = f(y, batch, temb.detach(), enc.nodes)
        (out * probe).sum().backward(retain_graph=True)
        outs.append(out.detach())
        grads.append(torch.cat([p.grad.flatten() for p in field.parameters() if p.grad is not None]))
    assert float(outs[1].abs().max()) > 1e-2  # the queries meet the scene
    assert torch.allclose(outs[0], outs[1], rtol=1e-10, atol=1e-12)
    assert grads[0].shape == grads[1].shape and float(grads[1].abs().max()) > 1e-3
    assert torch.allclose(grads[0], grads[1], rtol=1e-9, atol=1e-12)


def test_single_point_and_coincident_points_are_finite(poses):
    model = _model()
    X, t = poses
    one = PointCloud(
        torch.tensor([[0.23, 0.35, 0.05]], dtype=torch.float64),
        torch.full((1, 3), 0.5, dtype=torch.float64),
    )
    same = PointCloud(
        torch.tensor([[0.23, 0.35, 0.1]], dtype=torch.float64).repeat(50, 1),
        torch.rand(50, 3, dtype=torch.float64),
    )
    grasp_same = PointCloud(
        torch.zeros(20, 3, dtype=torch.float64), torch.rand(20, 3, dtype=torch.float64)
    )
    with torch.no_grad():
        for scene in (one, same):
            for grasp in (one, grasp_same):
                s_omega, s_v = model.score(X, t, model.encode_scene(scene), grasp)
                assert torch.isfinite(s_omega).all() and torch.isfinite(s_v).all()
    # gradients too
    s_omega, s_v = model.score(X, t, model.encode_scene(same), grasp_same)
    (s_omega.sum() + s_v.sum()).backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_encode_from_prepared_graph_and_grasp_encoding(clouds, poses):
    model, (scene, grasp) = _model(), clouds
    with torch.no_grad():
        a = model.score(*poses, model.encode_scene(scene), grasp)
        b = model.score(
            *poses, model.encode_scene(model.prepare_scene(scene)), model.encode_grasp(grasp)
        )
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    with torch.no_grad():  # numpy clouds of manip_system.core are accepted as well
        c = model.score(*poses, model.encode_scene(scene.to_numpy("W")), grasp.to_numpy("G"))
    assert torch.equal(a[0], c[0]) and torch.equal(a[1], c[1])


def test_grasp_cache_follows_weight_updates(clouds, poses):
    model, (scene, grasp) = _model(), clouds
    with torch.no_grad():
        enc = model.encode_scene(scene)
        a = model.score(*poses, enc, grasp)
        assert torch.equal(model.score(*poses, enc, grasp)[1], a[1])
        for p in model.grasp_field.parameters():
            p.mul_(1.1)
        b = model.score(*poses, enc, grasp)
        fresh = model.score(*poses, enc, model.encode_grasp(grasp))
    assert not torch.equal(a[1], b[1])
    assert torch.equal(b[1], fresh[1])


def test_save_load_identical(tmp_path, trained, clouds, poses):
    model, _ = trained
    path = tmp_path / "m.safetensors"
    model.save(path)
    loaded = ScoreModel.load(path)
    assert loaded.config == model.config and loaded.dtype == torch.float64
    with torch.no_grad():
        a = model.score(*poses, model.encode_scene(clouds[0]), clouds[1])
        b = loaded.score(*poses, loaded.encode_scene(clouds[0]), clouds[1])
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    (tmp_path / "bad.safetensors").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        ScoreModel.load(tmp_path / "bad.safetensors")
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(ValueError, match="not a ScoreModel file"):
        ScoreModel.load(tmp_path / "other.safetensors")


TINY = ScoreModelConfig(
    channels=3,
    descriptor_channels=3,
    grasp_channels=3,
    head_channels=2,
    scale_points=(16, 8, 4),
    grasp_points=5,
    n_radial=4,
    radial_hidden=4,
    n_geo=2,
    time_dim=4,
    conv_radii=(0.2, 0.4, 0.6, 0.8),
    field_radii=(0.3, 0.5, 0.8),
    grasp_radii=(0.05, 0.1),
)


def _golden_inputs(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "scene_xyz": (torch.rand(40, 3, generator=g, dtype=torch.float64) * 0.5).tolist(),
        "scene_rgb": torch.rand(40, 3, generator=g, dtype=torch.float64).tolist(),
        "grasp_xyz": (torch.rand(20, 3, generator=g, dtype=torch.float64) * 0.08).tolist(),
        "grasp_rgb": torch.rand(20, 3, generator=g, dtype=torch.float64).tolist(),
        "X": diffusion.corrupt(
            X_DEMO,
            torch.rand(5, 3, dtype=torch.float64),
            torch.rand(5, 3, dtype=torch.float64) * 0.01,
            torch.tensor([0.05, 0.3, 1.0], dtype=torch.float64),
            generator=g,
        ).X.tolist(),
        "t": [0.05, 0.3, 1.0],
    }


def test_golden_output_of_tiny_seeded_model():
    json_path, model_path = DATA / "score_golden.json", DATA / "score_golden.safetensors"
    if os.environ.get("MANIP_SYSTEM_REGENERATE_GOLDEN"):
        torch.manual_seed(1234)
        model = ScoreModel(TINY, dtype=torch.float64)
        inputs = _golden_inputs()
        model.save(model_path)
    else:
        model = ScoreModel.load(model_path)
        inputs = json.loads(json_path.read_text())["inputs"]
    f64 = torch.float64
    scene = PointCloud(
        torch.tensor(inputs["scene_xyz"], dtype=f64), torch.tensor(inputs["scene_rgb"], dtype=f64)
    )
    grasp = PointCloud(
        torch.tensor(inputs["grasp_xyz"], dtype=f64), torch.tensor(inputs["grasp_rgb"], dtype=f64)
    )
    with torch.no_grad():
        s_omega, s_v = model.score(
            torch.tensor(inputs["X"], dtype=f64),
            torch.tensor(inputs["t"], dtype=f64),
            model.encode_scene(scene),
            grasp,
        )
    if os.environ.get("MANIP_SYSTEM_REGENERATE_GOLDEN"):
        json_path.write_text(
            json.dumps(
                {"inputs": inputs, "s_omega": s_omega.tolist(), "s_v": s_v.tolist()}, indent=1
            )
        )
    golden = json.loads(json_path.read_text())
    assert model.config == TINY
    for got, key in ((s_omega, "s_omega"), (s_v, "s_v")):
        ref = torch.tensor(golden[key], dtype=f64)
        assert float(ref.abs().max()) > 1e-3
        assert torch.allclose(got, ref, rtol=1e-9, atol=1e-12), (
            f"{key} differs from the golden output"
        )


def test_pointcloud_validation_and_conversion():
    z = torch.zeros(4, 3)
    with pytest.raises(ValueError, match=r"xyz must be \[N, 3\]"):
        PointCloud(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="rgb must be"):
        PointCloud(z, torch.zeros(3, 3))
    with pytest.raises(ValueError, match="NaN"):
        PointCloud(torch.tensor([[0.0, float("nan"), 0.0]]), torch.zeros(1, 3))
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        PointCloud(z, torch.full((4, 3), 1.5))
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        PointCloud(z, torch.full((4, 3), -0.1))
    with pytest.raises(ValueError, match="empty"):
        PointCloud(torch.zeros(0, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match="must hold numbers"):
        PointCloud(np.array([["a", "b", "c"]]), np.zeros((1, 3)))
    arr = PointCloud(np.zeros((4, 3)), np.full((4, 3), 0.5))  # arrays are converted
    assert arr.dtype == torch.float64 and torch.equal(
        arr.rgb, torch.full((4, 3), 0.5, dtype=torch.float64)
    )
    core = core_types.PointCloud(
        np.random.default_rng(0).random((6, 3)), np.full((6, 3), 0.25), "G"
    )
    pc = PointCloud.from_numpy(core, dtype=torch.float64)
    assert np.array_equal(pc.xyz.numpy(), core.xyz) and np.array_equal(
        pc.to_numpy("G").rgb, core.rgb
    )
    assert PointCloud.from_numpy(core.xyz, core.rgb).dtype == torch.float32


def test_bad_score_inputs_give_clear_errors(clouds, poses):
    model, (scene, grasp) = _model(), clouds
    X, t = poses
    enc = model.encode_scene(scene)
    assert isinstance(enc, SceneEncoding) and enc.n_points == len(scene)
    with pytest.raises(ValueError, match=r"\[B, 4, 4\]"):
        model.score(X[0], t, enc, grasp)
    bad = X.clone()
    bad[0, 0, 0] = 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        model.score(bad, t, enc, grasp)
    nan = X.clone()
    nan[1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        model.score(nan, t, enc, grasp)
    with pytest.raises(ValueError, match=r"t must be \[B\]"):
        model.score(X, t[:2], enc, grasp)
    with pytest.raises(ValueError, match="t must be finite and > 0"):
        model.score(X, torch.zeros_like(t), enc, grasp)
    with pytest.raises(ValueError, match="SceneEncoding"):
        model.score(X, t, scene, grasp)
    with pytest.raises(ValueError, match="PointCloud"):
        model.score(X, t, enc, grasp.xyz)
    with pytest.raises(ValueError, match="re-run encode_scene"):
        _model(torch.float32).score(X.float(), t.float(), enc, grasp)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="channels"):
        ScoreModelConfig(channels=0)
    with pytest.raises(ValueError, match="conv_radii must have 4 values"):
        ScoreModelConfig(conv_radii=(0.1, 0.2))
    with pytest.raises(ValueError, match="field_radii"):
        ScoreModelConfig(field_radii=(0.1, -0.2, 0.3))
    with pytest.raises(ValueError, match="non-increasing"):
        ScoreModelConfig(scale_points=(16, 64, 8))
    with pytest.raises(ConfigError, match="unknown key 'chanels'"):
        load_dataclass(ScoreModelConfig, {"chanels": 4})
    cfg = load_dataclass(
        ScoreModelConfig, {"scale_points": [64, 16, 4], "grasp_radii": [0.02, 0.05]}
    )
    assert cfg.scale_points == (64, 16, 4) and cfg.grasp_radii == (0.02, 0.05)


def test_bench_model_report():
    from manip_system.learning.bench_model import run

    report = run(TINY, repeats=1, compare_threads=False)
    assert report["sizes"]["scene_points"] == 2000 and report["sizes"]["grasp_points"] == 300
    assert report["sizes"]["scale_nodes"] == [16, 8, 4]
    for key in ("encode_scene", "score_16", "train_step_20"):
        assert 0 < report["times_s"][key] < 60
    assert report["parameters"] == ScoreModel(TINY).num_parameters()
    assert report["config"]["scale_points"] == [16, 8, 4]
    assert report["times_2_threads_s"] == {} and torch.get_num_threads() == 1  # restored
