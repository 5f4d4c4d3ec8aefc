"""PoseProposer on its own: one propose call per request id, routing by stage, errors as results."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from _stubs import FixedProposer
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from manip_system.core.types import PointCloud, PoseProposals
from manip_system.systems import (
    PoseProposer,
    ProposalRequest,
    SupervisorConfig,
    candidate_pool,
    rank_approaches,
)
from manip_system.systems.approach import directions_around
from manip_system.systems.supervisor import Supervisor


def _clouds(n: int = 30):
    rng = np.random.default_rng(0)
    return (PointCloud(rng.uniform(size=(n, 3)), np.full((n, 3), 0.5), "W"),
            PointCloud(rng.uniform(size=(n // 2, 3)), np.full((n // 2, 3), 0.5), "G"))


def _poses(k: int, x0: float) -> np.ndarray:
    X = np.tile(np.eye(4), (k, 1, 1))
    X[:, 0, 3] = x0 + 0.01 * np.arange(k)
    return X


def test_proposer_answers_each_request_once_and_routes_by_stage():
    pick, place = FixedProposer(_poses(5, 0.5)), FixedProposer(_poses(3, 0.7), "place")
    system = PoseProposer(pick, place)
    scene, grasp = _clouds()
    request = ProposalRequest("pick", scene, grasp, seed=7, num_samples=4)
    builder = DiagramBuilder()
    prop = builder.AddNamedSystem("proposer", system)
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(request)))
    builder.Connect(src.get_output_port(), prop.GetInputPort("proposal_request"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    port = diagram.GetSubsystemByName("proposer").GetOutputPort("proposals")
    sub = prop.GetMyContextFromRoot(ctx)
    first = port.Eval(sub)
    again = port.Eval(sub)
    assert first.request_uid == request.uid and again is first
    assert system.num_calls == 1 and pick.calls == [(30, 15, 7)] and place.calls == []
    assert first.proposals.X_WG.shape == (4, 4, 4)
    np.testing.assert_allclose(first.proposals.X_WG[:, 0, 3], [0.5, 0.51, 0.52, 0.53])
    # A new request (new uid) is a new call; the place stage goes to the place proposer.
    out = system.propose(ProposalRequest("place", scene, grasp, seed=3, num_samples=10))
    assert system.num_calls == 2 and place.calls == [(30, 15, 3)] and len(out.proposals) == 3
    assert out.proposals.stage == "place"


def test_a_request_with_the_floor_passes_it_on():
    seen = []

    class Floored:
        def propose(self, scene, grasp, num_samples=10, seed=0, *, floor_z=None):
            seen.append(floor_z)
            return PoseProposals(_poses(num_samples, 0.5), -np.arange(num_samples, dtype=float), "place")

    system = PoseProposer(FixedProposer(_poses(2, 0.5)), Floored())
    scene, grasp = _clouds()
    system.propose(ProposalRequest("place", scene, grasp, num_samples=3, floor_z=0.02))
    system.propose(ProposalRequest("place", scene, grasp, num_samples=3))
    assert seen == [0.02, None]
    # a proposer without the keyword is still asked without it when no floor is given
    plain = PoseProposer(FixedProposer(_poses(2, 0.5)), FixedProposer(_poses(2, 0.7), "place"))
    assert plain.propose(ProposalRequest("place", scene, grasp, num_samples=2)).proposals is not None
    from manip_system.systems.full_stack import default_supervisor_config

    assert not any(default_supervisor_config(t).place_propose_floor for t in ("bottle_on_tray", "mug_on_hanger"))


def test_proposer_errors_become_results():
    class Broken:
        def propose(self, scene, grasp, num_samples=10, seed=0):
            raise ValueError("scene cloud is empty")

    system = PoseProposer(Broken(), FixedProposer(_poses(1, 0.5)))
    scene, grasp = _clouds()
    out = system.propose(ProposalRequest("pick", scene, grasp))
    assert out.proposals is None and "empty" in out.error
    with pytest.raises(ValueError, match="propose"):
        PoseProposer(object(), Broken())
    with pytest.raises(ValueError, match="stage"):
        ProposalRequest("lift", scene, grasp)
    with pytest.raises(ValueError, match="'W'"):
        ProposalRequest("pick", grasp, scene)


@pytest.mark.parametrize("field,value", [("period", 0.0), ("max_grasp_attempts", 0), ("closed_width", -1.0),
                                         ("num_candidates", 0), ("settle_time", -0.1), ("max_regrasps", -1),
                                         ("regrasp_angle", -0.1), ("place_energy_ratio", 0.5),
                                         ("proposal_pool", 0), ("floor_margin", -0.01)])
def test_supervisor_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        SupervisorConfig(**{field: value})


def test_approach_threads_along_the_peg_away_from_the_post():
    """A ring (a mug handle) around a horizontal peg whose root is at a post: the least blocked final
    motion is along the peg towards the post (+x), not from above or from the post's side."""
    rng = np.random.default_rng(1)
    t = rng.uniform(0, 2 * np.pi, 400)
    x = rng.uniform(0.0, 0.15, 400)
    peg = np.stack([x, 0.005 * np.cos(t), 0.3 + 0.005 * np.sin(t)], 1)
    zs = rng.uniform(0.0, 0.5, 400)
    post = np.stack([0.16 + 0.01 * np.cos(t), 0.01 * np.sin(t), zs], 1)
    a = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    ring_G = np.stack([np.zeros_like(a), 0.012 * np.cos(a), 0.012 * np.sin(a)], 1)  # hole radius 12 mm
    X_WG = np.eye(4)
    X_WG[:3, 3] = (0.10, 0.0, 0.3)
    ranked = rank_approaches(X_WG, ring_G, np.vstack([peg, post]))
    best, count = ranked[0]
    np.testing.assert_allclose(best, [1.0, 0.0, 0.0], atol=1e-9)
    assert count == 0
    counts = {tuple(np.round(d, 3)): c for d, c in ranked}
    assert counts[(0.0, 0.0, -1.0)] >= 5  # from above, the ring sweeps through the peg
    assert counts[(-1.0, 0.0, 0.0)] >= 10  # from the post's side it sweeps through the post


def test_sweep_counts_every_scene_point_within_radius_of_the_swept_points():
    """The sweep's blocking counts (computed on the points near the swept box only) equal a
    brute-force count over all scene and swept points."""
    rng = np.random.default_rng(3)
    moving = rng.uniform(-0.04, 0.04, (150, 3))
    scene = np.vstack([rng.uniform(-0.2, 0.2, (1500, 3)), rng.uniform(-0.06, 0.06, (500, 3))])
    X_WG = np.eye(4)
    X_WG[:3, 3] = (0.01, -0.02, 0.03)
    offset, contact, radius, steps = 0.1, 0.015, 0.004, 12
    ranked = rank_approaches(X_WG, moving, scene, offset=offset, contact=contact, radius=radius, steps=steps)
    p_W = moving + X_WG[:3, 3]
    for d, count in ranked:
        swept = (p_W[None] - np.linspace(contact, offset, steps)[:, None, None] * d).reshape(-1, 3)
        gaps = np.linalg.norm(scene[:, None] - swept[None], axis=2).min(axis=1)
        assert count == int((gaps < radius).sum()), d
    assert max(c for _, c in ranked) > 0 and [c for _, c in ranked] == sorted(c for _, c in ranked)


def test_directions_around_a_hint_and_the_sweep_over_them():
    u = np.array([0.3, -0.8, -0.2])
    dirs = directions_around(u, angles_deg=(20.0, 40.0), num_azimuths=6)
    assert dirs.shape == (13, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(dirs[0], u / np.linalg.norm(u), atol=1e-12)
    angles = np.degrees(np.arccos(np.clip(dirs @ dirs[0], -1.0, 1.0)))
    np.testing.assert_allclose(angles[1:7], 20.0, atol=1e-9)
    np.testing.assert_allclose(angles[7:], 40.0, atol=1e-9)
    ring = dirs[1:7] - np.cos(np.radians(20.0)) * dirs[0]  # six evenly spaced azimuths
    gaps = np.degrees(np.arccos(np.clip(np.sum(ring * np.roll(ring, 1, 0), 1) / np.sum(ring * ring, 1), -1, 1)))
    np.testing.assert_allclose(gaps, 60.0, atol=1e-6)
    np.testing.assert_allclose(directions_around([0.0, 0.0, -1.0])[0], [0.0, 0.0, -1.0])  # vertical hint
    with pytest.raises(ValueError, match="finite non-zero"):
        directions_around([0.0, 0.0, 0.0])
    # the sweep over a cone keeps the hint on ties and leaves it when it is blocked
    X_WG = np.eye(4)
    moving = np.zeros((1, 3))
    ranked = rank_approaches(X_WG, moving, np.array([[5.0, 5.0, 5.0]]), directions=dirs)
    np.testing.assert_allclose(ranked[0][0], dirs[0])
    blocker = -0.05 * dirs[0][None]  # a scene point on the hint's path, 5 cm back from the release
    ranked = rank_approaches(X_WG, moving, blocker, directions=dirs)
    assert ranked[0][1] == 0 and np.degrees(np.arccos(ranked[0][0] @ dirs[0])) == pytest.approx(20.0)
    assert dict((tuple(d), c) for d, c in ranked)[tuple(dirs[0])] == 1


def test_pick_candidates_near_a_tried_grasp_are_skipped():
    """After a put-back, candidates within 2 cm and 0.5 rad of the grasp tried are dropped; one as
    close but turned 90 degrees about z_G, or 3 cm away, stays; per-candidate info follows."""
    def pose(x, yaw):
        X = np.eye(4)
        X[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        X[0, 3] = x
        return X

    X = np.stack([pose(0.005, 0.1), pose(0.03, 0.0), pose(0.0, np.pi / 2), pose(0.015, 0.4), pose(0.0, 0.0)])
    props = PoseProposals(X, np.linspace(1.0, 0.6, 5), "pick", {"template_energy": [1, 2, 3, 4, 5], "seed": 7})
    fake = SimpleNamespace(config=SupervisorConfig())
    kept = Supervisor._away_from_tried(fake, props, (pose(0.0, 0.0),))
    np.testing.assert_array_equal(kept.X_WG, X[[1, 2]])
    np.testing.assert_allclose(kept.scores, props.scores[[1, 2]])
    assert kept.info == {"template_energy": [2, 3], "seed": 7}
    assert Supervisor._away_from_tried(fake, props, ()) is props


def test_candidates_that_put_the_grasp_cloud_below_the_floor_are_skipped():
    """With a floor at z = 0 (1 cm margin) and a grasp cloud reaching 5 cm along +z_G, a top-down
    pose needs its origin 4 cm up; the first ``num_candidates`` above are kept in order with their
    info, and the count says how many were skipped before them. Without a floor: the first K."""
    top_down, upright = np.diag([1.0, -1.0, -1.0]), np.eye(3)
    grasp = np.stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 0.05, 20)], axis=1)
    rows = [(top_down, 0.3), (top_down, 0.0), (upright, -0.13), (top_down, 0.045), (upright, 0.3),
            (top_down, 0.0399), (top_down, 0.2)]
    X = np.tile(np.eye(4), (len(rows), 1, 1))
    for k, (R, z) in enumerate(rows):
        X[k, :3, :3], X[k, 2, 3] = R, z
    props = PoseProposals(X, np.linspace(1.0, 0.4, len(rows)), "place",
                          {"template_energy": list(range(len(rows))), "distinct": 5})
    fake = SimpleNamespace(config=SupervisorConfig(num_candidates=3), floor_z=0.0)
    kept, below = Supervisor._above_floor(fake, props, grasp)
    np.testing.assert_array_equal(kept.X_WG, X[[0, 3, 4]])
    np.testing.assert_allclose(kept.scores, props.scores[[0, 3, 4]])
    assert kept.info == {"template_energy": [0, 3, 4], "distinct": 5} and below == 2
    fake.config = SupervisorConfig(num_candidates=10)
    kept, below = Supervisor._above_floor(fake, props, grasp)
    assert len(kept) == 4 and below == 3  # index 5 reaches 1.01 cm under the floor
    fake.floor_z = 0.5  # everything is under it
    kept, below = Supervisor._above_floor(fake, props, grasp)
    assert len(kept) == 0 and below == len(rows)
    fake.floor_z, fake.config = None, SupervisorConfig(num_candidates=3)
    kept, below = Supervisor._above_floor(fake, props, grasp)
    np.testing.assert_array_equal(kept.X_WG, X[:3])
    assert kept.info["template_energy"] == [0, 1, 2] and below == 0


def test_releases_from_above_are_preferred_when_the_cone_is_set():
    """With ``place_down_cone_deg=60``: a candidate whose z_G lies 50 degrees from straight down
    counts as from above, one 70 or 180 degrees off does not; the first ``num_candidates`` above the
    floor are taken from above first, kept in rank order and marked in ``info["from_above"]``."""
    def tilted(deg: float) -> np.ndarray:  # z_G ``deg`` degrees from straight down, 30 cm up
        a = np.radians(deg)
        X = np.eye(4)
        X[:3, :3] = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]) @ np.diag(
            [1.0, -1.0, -1.0])
        X[2, 3] = 0.3
        return X

    degs = [180.0, 10.0, 70.0, 50.0, 20.0, 60.5]
    X = np.stack([tilted(d) for d in degs])
    np.testing.assert_allclose(np.degrees(np.arccos(-X[:, 2, 2])), degs, atol=1e-9)
    props = PoseProposals(X, np.linspace(1.0, 0.5, len(X)), "place", {"template_energy": list(range(len(X)))})
    fake = SimpleNamespace(config=SupervisorConfig(num_candidates=3, place_down_cone_deg=60.0), floor_z=None)
    prefer = Supervisor._from_above(fake, props)
    np.testing.assert_array_equal(prefer, [False, True, False, True, True, False])
    kept, below = Supervisor._above_floor(fake, props, np.zeros((5, 3)), prefer=prefer)
    np.testing.assert_array_equal(kept.X_WG, X[[1, 3, 4]])
    assert kept.info["from_above"] == [True, True, True] and kept.info["template_energy"] == [1, 3, 4]
    assert below == 0
    fake.config = SupervisorConfig(num_candidates=4, place_down_cone_deg=60.0)
    kept, _ = Supervisor._above_floor(fake, props, np.zeros((5, 3)), prefer=prefer)
    np.testing.assert_array_equal(kept.X_WG, X[[0, 1, 3, 4]])  # filled up with the best other, in rank order
    assert kept.info["from_above"] == [False, True, True, True]
    assert candidate_pool.search_order(kept) == [1, 2, 3, 0]  # from above first, each group in rank order
    assert candidate_pool.search_order(props) == list(range(len(X)))  # unmarked: rank order
    fake.config = SupervisorConfig(num_candidates=3)
    assert Supervisor._from_above(fake, props) is None
    with pytest.raises(ValueError, match="place_down_cone_deg"):
        SupervisorConfig(place_down_cone_deg=0.0)


def test_place_candidates_unlike_the_demonstrations_are_not_tried():
    """Energies above 3x the lowest of the call are rejected with their values; without energies, or
    with ``place_energy_ratio=None``, nothing is."""
    props = PoseProposals(_poses(4, 0.5), np.linspace(1.0, 0.7, 4), "place",
                          {"template_energy": [0.4, 0.2, 0.61, 0.59]})
    unlike = Supervisor._unlike_demos(SimpleNamespace(config=SupervisorConfig()), props)
    assert sorted(unlike) == [2]
    r = unlike[2]
    assert r.index == 2 and r.reason.value == "unlike_demonstrations"
    assert r.describe() == "candidate 2: unlike_demonstrations at proposal: template energy 0.61 > 3 x the lowest, 0.2"
    assert Supervisor._unlike_demos(SimpleNamespace(config=SupervisorConfig(place_energy_ratio=None)), props) == {}
    bare = PoseProposals(props.X_WG, props.scores, "place", {})
    assert Supervisor._unlike_demos(SimpleNamespace(config=SupervisorConfig()), bare) == {}
