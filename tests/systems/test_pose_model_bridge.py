"""The PoseProposer with the real PoseModel class (a tiny untrained score model, a quick sampler):
the interface between the learned world and the diagram, not the quality of the proposals."""

from __future__ import annotations

import numpy as np
import torch

from manip_system.core.types import PointCloud
from manip_system.learning.pose_model import PoseModel
from manip_system.learning.sampler import SamplerConfig
from manip_system.learning.schedules import SamplerStage
from manip_system.learning.score_model import ScoreModel, ScoreModelConfig
from manip_system.systems import PoseProposer, ProposalRequest

TINY = ScoreModelConfig(channels=4, descriptor_channels=4, grasp_channels=4, head_channels=4,
                        scale_points=(48, 16, 8), grasp_points=8)
QUICK = SamplerConfig(stages=(SamplerStage(1.0, 0.01, 6),), final_steps=2, num_particles=10)


def test_pose_model_through_the_proposer():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        models = {s: PoseModel(ScoreModel(TINY), stage=s, task="mug_on_hanger", sampler=QUICK)
                  for s in ("pick", "place")}
        system = PoseProposer(models["pick"], models["place"])
        rng = np.random.default_rng(0)
        scene = PointCloud(rng.uniform((0.3, -0.3, 0.0), (0.7, 0.3, 0.2), (300, 3)), rng.uniform(size=(300, 3)), "W")
        grasp = PointCloud(rng.uniform(-0.05, 0.05, (60, 3)), np.full((60, 3), 0.3), "G")
        req = ProposalRequest("place", scene, grasp, seed=5, num_samples=4)
        out = system.propose(req)
        assert out.error == "" and out.request_uid == req.uid and out.seconds > 0
        p = out.proposals
        assert p.X_WG.shape == (4, 4, 4) and p.stage == "place" and np.all(np.diff(p.scores) <= 0)
        R = p.X_WG[:, :3, :3]
        np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-5)
        # The same request again is the cached answer; the same seed in a new request gives the same poses.
        assert system.propose(req) is out and system.num_calls == 1
        again = system.propose(ProposalRequest("place", scene, grasp, seed=5, num_samples=4))
        np.testing.assert_allclose(again.proposals.X_WG, p.X_WG, atol=1e-9)
        # An empty cloud is the model's ValueError, passed on as an error result.
        bad = system.propose(ProposalRequest("pick", PointCloud.empty("W"), grasp))
        assert bad.proposals is None and "empty" in bad.error
    finally:
        torch.set_num_threads(threads)
