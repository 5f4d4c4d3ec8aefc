"""Pedestals under the raised and tilted supports of the unseen-pose split: built geometry touches the
support's underside and the table, the cameras see it, and the planner knows it as a fixture."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.sim.scenario import Pose
from manip_system.sim.tasks import (
    PEDESTAL_RGBA,
    pedestal_geometry,
    sample_task_scenario,
)

TOL = 0.002  # the brief's 2 mm
SEEDS = {"mug_on_hanger": (700, 703), "bottle_on_tray": (701, 703)}  # 703: lifted clear of the table
SUPPORT = {"mug_on_hanger": ("hanger", "base"), "bottle_on_tray": ("tray", "plate")}
TABLE_RGBA = np.array([0.62, 0.52, 0.42])


def _boxes(station):
    """name -> (X_WS [4, 4], half sizes [3]) of every proximity Box in the built station."""
    from pydrake.geometry import Box, Role

    context = station.diagram.CreateDefaultContext()
    query = station.diagram.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    out = {}
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        shape = inspector.GetShape(gid)
        if isinstance(shape, Box):
            half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
            out[inspector.GetName(gid)] = (query.GetPoseInWorld(gid).GetAsMatrix4(), half)
    return out, context


def _face(X: np.ndarray, half: np.ndarray, sign: float) -> np.ndarray:
    """``[4, 3]`` world corners of a box's +z (sign 1) or -z (sign -1) face."""
    local = np.array([[sx * half[0], sy * half[1], sign * half[2]] for sx in (-1, 1) for sy in (-1, 1)])
    return local @ X[:3, :3].T + X[:3, 3]


def _in_box(p_W: np.ndarray, X: np.ndarray, half: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    p = (p_W - X[:3, 3]) @ X[:3, :3]
    return np.all(np.abs(p) <= half + tol, axis=1)


def _find(boxes: dict, name: str) -> tuple[np.ndarray, np.ndarray]:
    return boxes[name]


@pytest.mark.parametrize("task", sorted(SEEDS))
def test_pedestal_reaches_from_table_to_support_underside(task: str) -> None:
    from manip_system.sim.station import build_station

    support, part = SUPPORT[task]
    for seed in SEEDS[task]:
        scenario = sample_task_scenario(task, seed, "unseen_poses")
        names = [o.name for o in scenario.objects]
        assert f"{support}_pedestal" in names and f"{support}_pedestal_cap" in names, names
        station = build_station(scenario, cameras=False)
        boxes, _ = _boxes(station)
        X_S, h_S = _find(boxes, f"{support}::{part}")  # the hanger's base, the tray's plate
        X_col, h_col = _find(boxes, f"{support}_pedestal::box")
        X_cap, h_cap = _find(boxes, f"{support}_pedestal_cap::box")
        # The support really is raised or tilted (else there would be no pedestal to test).
        assert np.degrees(np.arccos(X_S[2, 2])) > 1.0 or X_S[2, 3] - h_S[2] > 0.005
        # Column: upright, bottom face on the table.
        assert X_col[2, 2] == pytest.approx(1.0, abs=1e-9)
        assert np.all(np.abs(_face(X_col, h_col, -1)[:, 2] - scenario.table.top_z) < TOL)
        # Cap: its top face lies on the support's underside (distance to that plane, and inside it).
        top = _face(X_cap, h_cap, +1)
        under = _face(X_S, h_S, -1)
        n = X_S[:3, 2]
        assert np.all(np.abs((top - under[0]) @ n) < TOL), (task, seed, (top - under[0]) @ n)
        p_S = (top - X_S[:3, 3]) @ X_S[:3, :3]
        assert np.all(np.abs(p_S[:, :2]) <= h_S[:2] + 1e-9)
        # No gap between column and cap: the column's top face lies inside the cap.
        assert np.all(_in_box(_face(X_col, h_col, +1), X_cap, h_cap))
        # Nothing of the pedestal pokes out above the support's underside.
        for X, h in ((X_col, h_col), (X_cap, h_cap)):
            corners = np.vstack([_face(X, h, 1), _face(X, h, -1)])
            assert np.all((corners - under[0]) @ n <= 1e-6)
        # The support itself is above the table, and the part of the cap below the table top stays
        # inside the 10 cm table (hidden, static against static).
        assert under[:, 2].min() > scenario.table.top_z
        assert _face(X_cap, h_cap, -1)[:, 2].min() > scenario.table.top_z - 0.05
        # Welded to the world, coloured unlike the table.
        plant = station.plant
        for model in (f"{support}_pedestal", f"{support}_pedestal_cap"):
            body = plant.get_body(plant.GetBodyIndices(plant.GetModelInstanceByName(model))[0])
            assert not body.is_floating_base_body()
            assert station.object_models[model].rgba == PEDESTAL_RGBA
        assert np.abs(np.array(PEDESTAL_RGBA[:3]) - TABLE_RGBA).max() > 0.1


def test_pedestal_is_seen_by_the_cameras_and_known_to_the_planner() -> None:
    from manip_system.planning.collision import CollisionModel
    from manip_system.sim.conversions import drake_to_cloud
    from manip_system.sim.station import build_station

    scenario = sample_task_scenario("mug_on_hanger", 704, "unseen_poses")  # a 6 cm column
    station = build_station(scenario)
    boxes, context = _boxes(station)
    X_col, h_col = _find(boxes, "hanger_pedestal::box")
    assert 2 * h_col[2] > 0.05
    cloud = drake_to_cloud(station.diagram.GetOutputPort("scene_point_cloud").Eval(context))
    # Scene points on the column's faces, away from the table and the hanger above it.
    p = (cloud.xyz - X_col[:3, 3]) @ X_col[:3, :3]  # in the column's frame (origin at its centre)
    q = np.abs(p) - h_col
    dist = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    on_column = (np.abs(dist) < 0.004) & (np.abs(p[:, 2]) < h_col[2] - 0.01)
    assert on_column.sum() >= 30, on_column.sum()
    # Their colour is the pedestal's, not the table's.
    rgb = cloud.rgb[on_column].mean(0)
    assert np.linalg.norm(rgb - np.array(PEDESTAL_RGBA[:3])) < np.linalg.norm(rgb - TABLE_RGBA)
    # The planner's collision model counts the welded pedestal among its fixtures: a point 2 mm off
    # the column's side, at mid-height, is 2 mm from the nearest fixture, and its cloud points are
    # dropped as known geometry.
    model = CollisionModel(station.diagram, station.plant, station.scene_graph,
                           iiwa=station.robot.iiwa, wsg=station.robot.wsg)
    side = X_col[:3, :3] @ np.array([h_col[0] + 0.002, 0.0, 0.0]) + X_col[:3, 3]
    assert model.fixture_distance(side[None])[0] == pytest.approx(0.002, abs=2e-4)
    assert model.fixture_points_mask(cloud.xyz[on_column], 0.005).all()


@pytest.mark.parametrize("task", sorted(SEEDS))
def test_every_unseen_pose_support_has_a_pedestal_touching_it_and_the_table(task: str) -> None:
    """Scenario level (no station build), over more seeds: pedestal boxes from the object specs."""
    from manip_system.sim.station import make_object

    support, part = SUPPORT[task]
    for seed in range(710, 720):
        scenario = sample_task_scenario(task, seed, "unseen_poses")
        obj = make_object(scenario.object(support), scenario)
        half_S = 0.5 * np.array((obj.base_length, obj.base_width) if task == "mug_on_hanger" else (obj.length, obj.width))
        X_WO = scenario.object(support).pose.matrix()
        under = _face(X_WO @ _shift(0.0), np.array([*half_S, 0.0]), 1)
        assert under[:, 2].min() > scenario.table.top_z + 0.009  # clear of the table
        col, cap = scenario.object(f"{support}_pedestal"), scenario.object(f"{support}_pedestal_cap")
        assert col.fixed and cap.fixed and col.family == cap.family == "box"
        h_col, h_cap = 0.5 * np.array(col.params["dims"]), 0.5 * np.array(cap.params["dims"])
        X_col, X_cap = col.pose.matrix() @ _shift(h_col[2]), cap.pose.matrix() @ _shift(h_cap[2])
        assert np.all(np.abs(_face(X_col, h_col, -1)[:, 2] - scenario.table.top_z) < TOL)
        assert np.all(np.abs((_face(X_cap, h_cap, 1) - X_WO[:3, 3]) @ X_WO[:3, 2]) < TOL)
        assert np.all(_in_box(_face(X_col, h_col, 1), X_cap, h_cap))


def _shift(z: float) -> np.ndarray:
    """From a box's bottom-face frame (a clutter box's object frame) to its centre."""
    X = np.eye(4)
    X[2, 3] = z
    return X


def test_level_supports_stand_on_the_table_without_pedestal() -> None:
    for task in sorted(SEEDS):
        for seed in (0, 1):
            scenario = sample_task_scenario(task, seed, "default")
            assert not [o for o in scenario.objects if "pedestal" in o.name]
    X = np.eye(4)
    assert pedestal_geometry(X, (0.1, 0.08)) is None
    X[2, 3] = 0.05  # raised, level: one column up to the underside
    g = pedestal_geometry(X, (0.1, 0.08))
    assert g.X_W_cap is None and g.column_size[2] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="into the table"):
        pedestal_geometry(Pose((0.5, 0.2, 0.0), (0.1, 0.0, 0.0)).matrix(), (0.1, 0.08))


def test_same_seed_same_scenario_and_poses_unchanged_where_no_lift_is_needed() -> None:
    a = sample_task_scenario("bottle_on_tray", 704, "unseen_poses")
    b = sample_task_scenario("bottle_on_tray", 704, "unseen_poses")
    assert a == b
    # Seed 704's tray sits 7.5 cm up, far above the table: it keeps its sampled pose exactly.
    assert a.object("tray").pose.xyz[2] == pytest.approx(0.0752, abs=1e-3)
