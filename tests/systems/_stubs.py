"""Test proposers: fixed poses, and ground-truth poses computed as the scripted episodes do.

Ground truth is allowed here (a stub stands in for the learned model); the supervisor never sees it.
"""

from __future__ import annotations

import numpy as np

from manip_system.core.types import PointCloud, PoseProposals
from manip_system.demos.scripted import grasp_candidates, place_reachable_first, place_target
from manip_system.sim.tasks import TASK_OBJECTS, sample_task_scenario
from manip_system.systems.proposer import ranked


class FixedProposer:
    """Returns the same poses for every request and records what it was asked."""

    def __init__(self, X_WG: np.ndarray, stage: str = "pick", info: dict | None = None) -> None:
        self.X_WG = np.asarray(X_WG, dtype=float)
        self.stage = stage
        self.info = info or {}
        self.calls: list[tuple[int, int, int]] = []

    def propose(self, scene: PointCloud, grasp: PointCloud, num_samples: int = 10, seed: int = 0) -> PoseProposals:
        self.calls.append((len(scene), len(grasp), seed))
        p = ranked(self.X_WG[:num_samples], self.stage)
        return PoseProposals(p.X_WG, p.scores, self.stage, dict(self.info))


class _Adapter:
    """What the scripted helpers read of a StationRunner (X_WO), from a full stack."""

    def __init__(self, stack) -> None:
        self.stack = stack

    def X_WO(self, name: str) -> np.ndarray:
        return self.stack.X_WO(name)


class GroundTruthPick:
    """The scripted episode's grasps (rim / cap), ranked by place reachability. Set ``.stack`` first."""

    stack = None

    def propose(self, scene: PointCloud, grasp: PointCloud, num_samples: int = 10, seed: int = 0) -> PoseProposals:
        st = self.stack
        obj_name, _ = TASK_OBJECTS[st.task]
        X = grasp_candidates(st.station, _Adapter(st), st.task)
        q = st.station.plant.GetPositions(st.plant_context, st.station.robot.iiwa)
        X = place_reachable_first(st.planner, X[:12], place_target(st.station, _Adapter(st), st.task)[0],
                                  st.X_WO(obj_name), q)
        return ranked(X[:num_samples], "pick")


class GroundTruthPlace:
    """The scripted place pose for the grasp as it is now; with ``hint``, the scripted approach direction
    goes along in ``info["approach_W"]`` (else the supervisor derives it). With ``cone_hint_deg``, it
    goes instead, tilted by that angle, as ``info["approach_hint_W"]`` (what a learned proposer gives).
    ``true_approach`` keeps the scripted direction, ``given_hint`` the tilted one. With ``decoy_height``,
    a release that far above the true one is ranked first, with ten times its template energy."""

    stack = None

    def __init__(self, hint: bool = True, cone_hint_deg: float | None = None,
                 decoy_height: float | None = None) -> None:
        self.hint = hint
        self.cone_hint_deg = cone_hint_deg
        self.decoy_height = decoy_height
        self.true_approach: np.ndarray | None = None
        self.given_hint: np.ndarray | None = None

    def propose(self, scene: PointCloud, grasp: PointCloud, num_samples: int = 10, seed: int = 0) -> PoseProposals:
        st = self.stack
        obj_name, _ = TASK_OBJECTS[st.task]
        X_WO_target, approach = place_target(st.station, _Adapter(st), st.task)
        X_GO = np.linalg.inv(st.X_WG()) @ st.X_WO(obj_name)
        X_WG = (X_WO_target @ np.linalg.inv(X_GO))[None]
        u = np.array([0.0, 0.0, -1.0]) if approach is None else np.asarray(approach, dtype=float)
        self.true_approach = u
        if self.cone_hint_deg is not None:
            side = np.cross(u, [0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.cross(u, [1.0, 0.0, 0.0])
            a = np.radians(self.cone_hint_deg)
            self.given_hint = np.cos(a) * u + np.sin(a) * side / np.linalg.norm(side)
            return PoseProposals(X_WG, np.zeros(1), "place", {"approach_hint_W": self.given_hint[None]})
        info = {"approach_W": u[None]} if self.hint else {}
        if self.decoy_height is not None:
            decoy = X_WG.copy()
            decoy[0, 2, 3] += self.decoy_height
            X_WG = np.concatenate([decoy, X_WG])
            info = {k: np.repeat(v, 2, axis=0) for k, v in info.items()} | {"template_energy": [10.0, 1.0]}
        return PoseProposals(X_WG, np.zeros(len(X_WG)), "place", info)


def idle_mug_stack():
    """A mug full stack whose stub proposers return only two poses out of reach (2.5 m away): for
    tests that call its supervisor's methods directly."""
    from manip_system.systems import build_full_stack

    far = np.tile(np.diag([1.0, -1.0, -1.0, 1.0]), (2, 1, 1))
    far[:, :3, 3] = (2.5, 0.0, 0.1)
    return build_full_stack(sample_task_scenario("mug_on_hanger", 0), pick_proposer=FixedProposer(far),
                            place_proposer=FixedProposer(far, "place"), num_candidates=2)
