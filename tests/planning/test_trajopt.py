"""KinematicTrajectoryOptimization fallback: a curved path around a fixture wall, checked and timed."""

from __future__ import annotations

import numpy as np
import pytest

import manip_system.planning.planner as planner_module
from manip_system.planning.benchmark import Q_START, build_planning_world
from manip_system.planning.benchmark import grasp_at as grasp
from manip_system.planning.limits import iiwa14_limits
from manip_system.planning.paths import check_path, densify, optimize_path
from manip_system.planning.planner import Planner
from manip_system.planning.plans import Plan

WALL = ((0.5, 0.0, 0.2), (0.3, 0.02, 0.4))


@pytest.fixture(scope="module")
def wall_planner() -> Planner:
    return Planner(build_planning_world([WALL]).collision_model())


def test_optimized_path_goes_around_the_wall(wall_planner):
    p, m = wall_planner, wall_planner.model
    qa = p.ik.solve(grasp(0.5, -0.25, 0.15), Q_START).q
    qb = p.ik.solve(grasp(0.5, 0.25, 0.15), qa).q
    assert not check_path(m, np.stack([qa, qb]), cloud=None, resolution=0.01).free
    wp = optimize_path(m, qa, qb)
    assert wp is not None and wp.shape == (30, 7)
    np.testing.assert_allclose(wp[0], qa)
    np.testing.assert_allclose(wp[-1], qb)
    chk = check_path(m, wp, cloud=None, resolution=0.01)
    assert chk.free and chk.max_ee_step <= 0.01


def test_place_uses_trajopt_when_detours_are_off(wall_planner, monkeypatch):
    p = wall_planner
    monkeypatch.setattr(planner_module, "DETOUR_HEIGHTS", ())
    qa = p.ik.solve(grasp(0.5, -0.25, 0.15), Q_START).q
    plan = p.plan_place(grasp(0.5, 0.25, 0.15), qa)
    assert isinstance(plan, Plan), plan
    transport = plan.segments[0]
    assert transport.name == "transport" and len(transport.path.waypoints) > 2
    # The timed trajectory follows the checked spline and keeps the limits at 1 kHz.
    ts = np.arange(0.0, transport.path.duration, 1e-3)
    q, qd, qdd = transport.path.sample(ts)
    lim = iiwa14_limits().scaled(p.config.speed_fraction)
    assert np.max(np.abs(qd) / lim.velocity) <= 1.01 and np.max(np.abs(qdd) / lim.acceleration) <= 1.01
    checked, _ = densify(p.model, transport.path.waypoints, 0.01)
    for qi in q[::50]:
        assert np.abs(checked - qi).sum(axis=1).min() < 0.05  # samples lie on the checked path
    for qi in checked:
        assert p.model.check(qi) is None


def test_optimized_path_with_a_free_body_in_the_plant():
    # A loose object gives the plant 7 positions but 6 velocities per free body: the velocity
    # bounds must still be sized by positions (Drake aborted here on an all_combined scene).
    world = build_planning_world([WALL], free_boxes=[((0.3, -0.5, 0.05), (0.04, 0.04, 0.1))])
    plant = world.plant
    assert plant.num_positions() == plant.num_velocities() + 1
    p = Planner(world.collision_model())
    qa = p.ik.solve(grasp(0.5, -0.25, 0.15), Q_START).q
    qb = p.ik.solve(grasp(0.5, 0.25, 0.15), qa).q
    wp = optimize_path(p.model, qa, qb)
    assert wp is not None and wp.shape == (30, 7)
    np.testing.assert_allclose(wp[0], qa)
    np.testing.assert_allclose(wp[-1], qb)
    assert check_path(p.model, wp, cloud=None, resolution=0.01).free
