"""IK accuracy, typed failures and their speed, bad input."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydrake.solvers import SnoptSolver

from manip_system.planning.benchmark import grasp_at as grasp
from manip_system.planning.config import PlannerConfig
from manip_system.planning.ik import RejectReason
from manip_system.planning.planner import Planner


def _tilted(x: float, y: float, z: float, angle: float) -> np.ndarray:
    X = grasp(x, y, z)
    c, s = np.cos(angle), np.sin(angle)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    X[:3, :3] = Ry @ X[:3, :3]
    return X


@pytest.mark.parametrize(
    "X",
    [grasp(0.55, -0.10, 0.10, 0.3), grasp(0.45, 0.15, 0.25, -1.0), grasp(0.70, 0.0, 0.05, 1.2),
     _tilted(0.5, -0.2, 0.3, 0.6)],
)
def test_ik_reaches_target_within_1mm_and_half_degree(fresh_planner, q_start, X):
    res = fresh_planner.ik.solve(X, q_start)
    assert res.success, res.detail
    X_got = fresh_planner.model.X_WG(res.q)
    assert np.linalg.norm(X_got[:3, 3] - X[:3, 3]) < 1e-3
    angle = np.arccos(np.clip((np.trace(X_got[:3, :3].T @ X[:3, :3]) - 1) / 2, -1, 1))
    assert np.degrees(angle) < 0.5
    assert res.position_error < 1e-3 and np.degrees(res.angle_error) < 0.5
    m = fresh_planner.model
    assert np.all(res.q >= m.q_lower - 1e-9) and np.all(res.q <= m.q_upper + 1e-9)
    assert m.check(res.q) is None


@pytest.mark.parametrize("X", [grasp(1.6, 0.3, 0.2), grasp(0.0, 0.0, 1.45), grasp(0.05, 0.05, 0.25)])
def test_unreachable_target_fails_typed_and_fast(fresh_planner, q_start, X):
    t0 = time.perf_counter()
    res = fresh_planner.ik.solve(X, q_start)
    elapsed = time.perf_counter() - t0
    assert not res.success and res.q is None
    assert res.reason in (RejectReason.UNREACHABLE, RejectReason.JOINT_LIMIT, RejectReason.COLLISION)
    assert res.detail
    assert elapsed < 1.0


def test_far_target_is_unreachable(fresh_planner, q_start):
    res = fresh_planner.ik.solve(grasp(1.6, 0.3, 0.2), q_start)
    assert res.reason is RejectReason.UNREACHABLE and "reach" in res.detail


def test_ik_stays_near_the_nominal_configuration(fresh_planner, q_start):
    X = fresh_planner.model.X_WG(q_start)
    res = fresh_planner.ik.solve(X, q_start)
    assert res.success
    assert np.abs(res.q - q_start).max() < 0.02


@pytest.mark.parametrize(
    "bad, match",
    [(np.full((4, 4), np.nan), "NaN"), (np.diag([2.0, 1.0, 1.0, 1.0]), "rigid"),
     (np.diag([1.0, 1.0, -1.0, 1.0]), "rigid"), (np.eye(3), "4x4")],
)
def test_bad_poses_raise_clear_errors(fresh_planner, q_start, bad, match):
    with pytest.raises(ValueError, match=match):
        fresh_planner.ik.solve(bad, q_start)


def test_bad_nominal_configuration_raises(fresh_planner):
    with pytest.raises(ValueError, match="q_nominal"):
        fresh_planner.ik.solve(grasp(0.5, 0.0, 0.1), np.full(7, np.nan))


def test_ik_major_iteration_limit_is_applied(world, q_start):
    """One SNOPT major iteration cannot carry the arm to a pose far from every seed; the default
    limit does, and the same solver is then within 1 mm."""
    X = grasp(0.45, 0.15, 0.25, -1.0)
    capped = Planner(world.collision_model(PlannerConfig(ik_major_iterations=1)))
    assert not capped.ik.solve(X, q_start).success
    res = Planner(world.collision_model(PlannerConfig())).ik.solve(X, q_start)
    assert res.success and res.position_error < 1e-3


@pytest.mark.parametrize("bad", [0, -5, 2.5, True])
@pytest.mark.parametrize("name", ["ik_major_iterations", "ik_distance_major_iterations"])
def test_ik_major_iterations_must_be_a_positive_integer(name, bad):
    with pytest.raises(ValueError, match=name):
        PlannerConfig(**{name: bad})


def test_minimum_distance_resolves_use_their_own_iteration_limit(world, q_start):
    """A grasp whose plain IK answers put the gripper into a fixture is solved again with the
    minimum-distance constraint, under ``ik_distance_major_iterations``, not the plain limit."""
    planner = Planner(world.collision_model(PlannerConfig(ik_major_iterations=100, ik_distance_major_iterations=7)))
    solver = planner.ik
    limits = {id(solver._options): 100, id(solver._distance_options): 7}
    for options, limit in ((solver._options, 100), (solver._distance_options, 7)):
        assert options.options[SnoptSolver.id().name()]["Major iterations limit"] == limit
    used = []
    plain_solve = solver._solve

    def spy(ik, seed, options=None):
        used.append(limits[id(options if options is not None else solver._options)])
        return plain_solve(ik, seed, options)

    solver._solve = spy
    res = solver.solve(grasp(0.55, 0.50, 0.15), q_start)  # the plain answers put link 5 into the post
    assert res.reason is RejectReason.COLLISION
    assert 100 in used and 7 in used
    assert used.index(7) > len(used) - used[::-1].index(100) - 1  # every re-solve after the plain ones


def test_wrist_centre_is_fixed_in_G_and_within_reach(fresh_planner):
    """The reach test's premise: link 6's origin does not move in G, and no configuration within
    the joint limits takes it farther from the shoulder than ``max_reach``."""
    solver, m = fresh_planner.ik, fresh_planner.model
    shoulder = m.plant.GetFrameByName("iiwa_link_2", m.iiwa)
    wrist = m.plant.GetFrameByName("iiwa_link_6", m.iiwa)
    for q in np.random.default_rng(3).uniform(m.q_lower, m.q_upper, size=(200, 7)):
        X = m.X_WG(q)
        p_W = wrist.CalcPoseInWorld(m.plant_context).translation()
        assert np.allclose(X[:3, :3] @ solver.p_G_wrist + X[:3, 3], p_W, atol=1e-9)
        assert np.linalg.norm(p_W - shoulder.CalcPoseInWorld(m.plant_context).translation()) <= solver.max_reach + 1e-9


def _full_search(solver, X, q, **kw):
    """``solver.solve`` without its shortcuts (no reach test, no pose-fixed collisions)."""
    reach, fixed = solver.max_reach, solver.model.fixed_by_pose
    solver.max_reach, solver.model.fixed_by_pose = np.inf, lambda hit, slack, **k: False
    try:
        return solver.solve(X, q, **kw)
    finally:
        solver.max_reach, solver.model.fixed_by_pose = reach, fixed


@pytest.mark.parametrize(
    "X, kind",
    [(grasp(0.55, 0.35, 0.30), "fixture"),  # the gripper body 3 cm into the post
     (grasp(0.55, 0.31, 0.25, 1.57), "fixture"),  # a finger in the post's side
     (_tilted(0.2, 0.0, 1.05, 1.2), "reach"),  # G within 1.2 m of the shoulder, the wrist beyond 0.82 m
     (grasp(0.55, 0.50, 0.15), None)],  # link 5 in the post: no shortcut
)
def test_shortcuts_agree_with_the_full_search(fresh_planner, q_start, X, kind):
    """A target the wrist cannot reach, or at which the gripper itself is in a fixture, fails at
    once, with the result the full search over seeds and re-solves gives."""
    solver = fresh_planner.ik
    solves = []
    plain = solver._solve
    solver._solve = lambda *a, **k: solves.append(1) or plain(*a, **k)
    try:
        fast = solver.solve(X, q_start)
    finally:
        solver._solve = plain
    full = _full_search(solver, X, q_start)
    assert (fast.success, fast.reason) == (full.success, full.reason)
    if kind == "reach":  # G itself within reach of the shoulder: only the wrist rules it out
        assert np.linalg.norm(X[:3, 3] - solver._p_W_shoulder) < solver.max_reach + np.linalg.norm(solver.p_G_wrist)
        assert fast.reason is RejectReason.UNREACHABLE and "wrist" in fast.detail and not solves
    elif kind == "fixture":
        assert fast.detail == full.detail and fast.collision.kind == "fixture" and len(solves) == 1
        assert fast.seconds < 0.5 * full.seconds
    else:
        assert fast.detail == full.detail and len(solves) > solver.config.num_seeds
