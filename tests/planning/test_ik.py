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
    res = solver.solve(grasp(0.55, 0.35, 0.30), q_start)  # the gripper body 3 cm into the post
    assert res.reason is RejectReason.COLLISION
    assert 100 in used and 7 in used
    assert used.index(7) > len(used) - used[::-1].index(100) - 1  # every re-solve after the plain ones
