"""PoseModel: checkpoint round trip, the propose contract, input checks, proposals follow the scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny import TINY

from manip_system.core.config import to_dict
from manip_system.core.types import PointCloud as CorePointCloud
from manip_system.core.types import PoseProposals
from manip_system.learning import se3
from manip_system.learning.checkpoint import Checkpoint, save_checkpoint, strip_checkpoint
from manip_system.learning.dataset import synthetic_demo
from manip_system.learning.diffusion import KernelConfig
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.pose_model import PoseModel
from manip_system.learning.sampler import AnalyticScore, SamplerConfig, accuracy
from manip_system.learning.schedules import SamplerStage
from manip_system.learning.score_model import ScoreModel
from manip_system.learning.train import TrainConfig, train

torch.set_num_threads(1)

QUICK = SamplerConfig(stages=(SamplerStage(1.0, 0.01, 8),), final_steps=2, num_particles=12)


@pytest.fixture(scope="module")
def demo():
    return synthetic_demo(1, n_scene=300, n_grasp=60)


def _checkpoint(path: Path, model: ScoreModel, cfg: TrainConfig, stage: str = "pick") -> None:
    save_checkpoint(
        path,
        Checkpoint(
            task="synthetic_mug",
            stage=stage,
            fingerprint="f" * 64,
            step=0,
            config=to_dict(cfg),
            model=model.state_dict(),
        ),
    )


def test_checkpoint_round_trip_gives_identical_scores(tmp_path: Path, demo) -> None:
    cfg = TrainConfig(model=TINY, diffusion=TrainConfig().diffusion)
    torch.manual_seed(3)
    model = ScoreModel(TINY)
    path = tmp_path / "m.pt"
    _checkpoint(path, model, cfg, stage="place")
    pm = PoseModel.load(path)
    assert (pm.stage, pm.task, pm.sampler) == ("place", "synthetic_mug", SamplerConfig())
    assert pm.kernel == KernelConfig() and pm.device == torch.device("cpu")
    scene = PointCloud.from_numpy(demo.place.scene)
    grasp = PointCloud.from_numpy(demo.place.grasp)
    X = torch.as_tensor(demo.place.X_WG, dtype=torch.float32).expand(3, 4, 4)
    t = torch.tensor([0.9, 0.1, 0.01])
    with torch.no_grad():
        a = model.score(X, t, model.encode_scene(scene), model.encode_grasp(grasp))
        b = pm.model.score(X, t, pm.model.encode_scene(scene), pm.model.encode_grasp(grasp))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_propose_contract_on_a_trained_checkpoint(tmp_path: Path, demo) -> None:
    path = tmp_path / "pick.pt"
    train([demo], "pick", path, TrainConfig(steps=3, model=TINY, threads=1), progress=False)
    pm = PoseModel.load(path, sampler=QUICK)
    assert pm.info["step"] == 3
    props = pm.propose(demo.pick.scene, demo.pick.grasp, num_samples=5, seed=7)
    assert isinstance(props, PoseProposals) and props.stage == "pick"
    assert props.X_WG.shape == (5, 4, 4) and props.X_WG.dtype == np.float64
    assert props.scores.shape == (5,) and np.all(np.diff(props.scores) <= 0)
    se3.check_pose(torch.as_tensor(props.X_WG), atol=1e-9)
    assert props.info["num_particles"] == 12 and props.info["seconds"] > 0
    again = pm.propose(demo.pick.scene, demo.pick.grasp, num_samples=5, seed=7)
    assert np.array_equal(props.X_WG, again.X_WG) and np.array_equal(props.scores, again.scores)
    other = pm.propose(demo.pick.scene, demo.pick.grasp, num_samples=5, seed=8)
    assert not np.allclose(props.X_WG, other.X_WG)
    more = pm.propose(demo.pick.scene, demo.pick.grasp, num_samples=20, seed=7)
    assert more.X_WG.shape == (20, 4, 4) and more.info["num_particles"] == 20
    stripped = tmp_path / "shipped.pt"
    strip_checkpoint(path, stripped)
    same = PoseModel.load(stripped, sampler=QUICK).propose(
        demo.pick.scene, demo.pick.grasp, 5, seed=7
    )
    assert np.array_equal(props.X_WG, same.X_WG)


def test_propose_validates_inputs(demo) -> None:
    scene_xyz = demo.pick.scene.xyz
    model = AnalyticScore(torch.as_tensor(scene_xyz), torch.as_tensor(demo.pick.X_WG)[None])
    pm = PoseModel(model, stage="pick", task="t", sampler=QUICK)
    grasp = demo.pick.grasp
    with pytest.raises(ValueError, match="scene cloud is empty"):
        pm.propose(CorePointCloud.empty("W"), grasp)
    with pytest.raises(ValueError, match="grasp cloud must be in frame 'G'"):
        pm.propose(demo.pick.scene, demo.pick.scene)
    with pytest.raises(ValueError, match="must be a manip_system.core.types.PointCloud"):
        pm.propose(scene_xyz, grasp)
    nan_scene = CorePointCloud(scene_xyz.copy(), demo.pick.scene.rgb, "W")
    nan_scene.xyz[4, 1] = np.nan  # arrays are mutable after construction
    with pytest.raises(ValueError, match="scene.xyz contains NaN"):
        pm.propose(nan_scene, grasp)
    with pytest.raises(ValueError, match="num_samples must be an integer >= 1"):
        pm.propose(demo.pick.scene, grasp, num_samples=0)
    with pytest.raises(ValueError, match="seed must be an integer"):
        pm.propose(demo.pick.scene, grasp, seed=-1)
    with pytest.raises(ValueError, match="stage must be one of"):
        PoseModel(model, stage="lift", task="t")
    with pytest.raises(ValueError, match="checkpoint file not found"):
        PoseModel.load("/nonexistent/model.pt")


def _random_motion(g: torch.Generator) -> torch.Tensor:
    R = se3.random_rotation(1, g, torch.float64)[0]
    p = torch.randn(3, generator=g, dtype=torch.float64)
    return se3.make_pose(R, 0.5 * p / torch.linalg.vector_norm(p))  # 0.5 m away


def test_proposals_follow_the_scene(demo) -> None:
    """With an exact bi-equivariant stand-in, moving the scene by ΔX moves the proposals by ΔX."""
    X0 = torch.as_tensor(demo.pick.X_WG)
    flip = torch.eye(4, dtype=torch.float64)
    flip[:3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))
    modes = torch.stack([X0, X0 @ flip])
    model = AnalyticScore(torch.as_tensor(demo.pick.scene.xyz), modes)
    pm = PoseModel(model, stage="pick", task="t")  # the default (fast) sampler
    base = pm.propose(demo.pick.scene, demo.pick.grasp, num_samples=4, seed=0)
    assert accuracy(base.X_WG[:1], modes.numpy())[0]
    g = torch.Generator().manual_seed(11)
    for _ in range(2):
        dX = _random_motion(g)
        moved = pm.propose(demo.pick.scene.transformed(dX.numpy(), "W"), demo.pick.grasp, 4, seed=0)
        moved_modes = (dX @ modes).numpy()
        assert accuracy(moved.X_WG[:1], moved_modes)[0]  # top-1 within 1 cm / 5° of a moved target
        # both modes are found before and after, so the top-2 sets agree up to ΔX
        assert accuracy(moved.X_WG[:2], (dX.numpy() @ base.X_WG[:2])).all()
