"""Shared planning fixtures: one small world (table, iiwa + WSG, a fixture post) per test session."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.planning.benchmark import (
    Q_START,
    PlanningWorld,
    build_planning_world,
)
from manip_system.planning.config import PlannerConfig
from manip_system.planning.planner import Planner

#: A fixture box (a post) standing on the table, (centre, size) in metres.
POST = ((0.55, 0.35, 0.2), (0.08, 0.08, 0.4))


@pytest.fixture(scope="session")
def world() -> PlanningWorld:
    return build_planning_world([POST])


@pytest.fixture(scope="session")
def planner(world: PlanningWorld) -> Planner:
    return Planner(world.collision_model(PlannerConfig()))


@pytest.fixture
def fresh_planner(planner: Planner) -> Planner:
    """The session planner, guaranteed to hold no object before and after the test."""
    planner.model.detach_object()
    yield planner
    planner.model.detach_object()


@pytest.fixture
def q_start() -> np.ndarray:
    return Q_START.copy()


@pytest.fixture
def post() -> tuple:
    """(centre, size) [m] of the fixture post in the session world."""
    return POST
