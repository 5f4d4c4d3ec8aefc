"""Robot model resolution (env folder, Drake fetch, primitive fallback) and the robot plants."""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from _worlds import table_world
from pydrake.geometry import Role, Sphere
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from manip_system.core import frames
from manip_system.sim import models

FACT_LIMITS = {  # joint: (limit, velocity, effort) from the facts file
    "iiwa_joint_1": (2.96706, 1.48353, 320),
    "iiwa_joint_2": (2.09440, 1.48353, 320),
    "iiwa_joint_3": (2.96706, 1.74533, 176),
    "iiwa_joint_4": (2.09440, 1.30900, 176),
    "iiwa_joint_5": (2.96706, 2.26893, 110),
    "iiwa_joint_6": (2.09440, 2.35619, 40),
    "iiwa_joint_7": (3.05433, 2.35619, 40),
}
IIWA_MASS = 5.0 + 5.76 + 6.35 + 3.5 * 3 + 1.8 + 1.2
WSG_MASS = 0.988882 + 2 * 0.05


@pytest.fixture(autouse=True)
def _fresh_resolution():
    models.reset_resolution_cache()
    yield
    models.reset_resolution_cache()


@pytest.fixture
def primitive_env(monkeypatch):
    monkeypatch.delenv(models.ENV_VAR, raising=False)
    monkeypatch.setenv(models.FETCH_TIMEOUT_ENV_VAR, "0")


@pytest.fixture
def fake_drake_models(tmp_path: Path) -> Path:
    """A drake_models-shaped folder holding copies of the project's primitive models."""
    root = tmp_path / "drake_models"
    (root / "iiwa_description/urdf").mkdir(parents=True)
    (root / "wsg_50_description/sdf").mkdir(parents=True)
    shutil.copy(models.MODELS_DIR / "robots/iiwa14_primitive.urdf", root / models.IIWA_REL)
    shutil.copy(models.MODELS_DIR / "robots/wsg_50_primitive.sdf", root / models.WSG_REL)
    return root


def _build(X_7B=None):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    robot = models.add_iiwa_and_wsg(plant, X_7B=X_7B)
    plant.Finalize()
    return plant, scene_graph, robot


def _check_robot(plant: MultibodyPlant, robot: models.RobotModels) -> None:
    assert plant.num_positions() == 9 and plant.num_velocities() == 9
    assert plant.num_actuators() == 9
    for name, (lim, vel, eff) in FACT_LIMITS.items():
        j = plant.GetJointByName(name, robot.iiwa)
        assert j.position_upper_limits()[0] == pytest.approx(lim, abs=1e-4)
        assert j.position_lower_limits()[0] == pytest.approx(-lim, abs=1e-4)
        assert j.velocity_upper_limits()[0] == pytest.approx(vel, abs=1e-4)
        motor = plant.GetJointActuatorByName(name.replace("joint", "motor"), robot.iiwa)
        assert motor.joint().name() == name
        assert motor.effort_limit() == pytest.approx(eff)
        k = int(name[-1])
        assert motor.default_gear_ratio() == pytest.approx(100.0 if k == 5 else 160.0)
        assert motor.default_rotor_inertia() == pytest.approx(4.54e-5 if k >= 6 else 1.321e-4)
    left = plant.GetJointByName("left_finger_sliding_joint", robot.wsg)
    right = plant.GetJointByName("right_finger_sliding_joint", robot.wsg)
    assert (left.position_lower_limits()[0], left.position_upper_limits()[0]) == pytest.approx(
        (-0.055, 0)
    )
    assert (right.position_lower_limits()[0], right.position_upper_limits()[0]) == pytest.approx(
        (0, 0.055)
    )
    assert np.allclose(left.translation_axis(), [-1, 0, 0])
    assert np.allclose(right.translation_axis(), [1, 0, 0])
    for j in models.WSG_JOINTS:
        assert plant.GetJointActuatorByName(j).effort_limit() == pytest.approx(80)
    for frame in ("iiwa_link_0", "iiwa_link_7", "iiwa_link_ee", "iiwa_frame_ee"):
        assert plant.HasFrameNamed(frame, robot.iiwa), frame
    for frame in ("body", "body_frame", "left_finger", "right_finger"):
        assert plant.HasFrameNamed(frame, robot.wsg), frame
    ctx = plant.CreateDefaultContext()
    assert plant.CalcTotalMass(ctx) == pytest.approx(IIWA_MASS + WSG_MASS, rel=1e-6)
    X_7E = plant.CalcRelativeTransform(
        ctx, plant.GetFrameByName("iiwa_link_7"), plant.GetFrameByName("iiwa_link_ee")
    )
    assert np.allclose(X_7E.translation(), [0, 0, 0.045])
    X_7B = plant.CalcRelativeTransform(
        ctx, plant.GetFrameByName("iiwa_link_7"), plant.GetFrameByName("body", robot.wsg)
    )
    assert np.allclose(X_7B.GetAsMatrix4(), robot.X_7B, atol=1e-12)
    assert np.allclose(X_7B.translation(), [0, 0, 0.09])
    X_BG = plant.CalcRelativeTransform(
        ctx,
        plant.GetFrameByName("body", robot.wsg),
        plant.GetFrameByName(robot.gripper_frame, robot.wsg),
    )
    assert np.allclose(X_BG.GetAsMatrix4(), frames.X_BG)
    # Fingertips point along +y_B and B's y axis is link 7's z axis (straight out of the flange).
    assert np.allclose(X_7B.rotation().matrix()[:, 1], [0, 0, 1], atol=1e-12)
    # The arm at q = 0 stands straight up: the joint offsets along the chain sum to 1.261 m.
    X_W7 = plant.GetFrameByName("iiwa_link_7").CalcPoseInWorld(ctx)
    assert np.allclose(X_W7.translation(), [0, 0, 1.261], atol=1e-6)


def _check_pads(plant: MultibodyPlant, scene_graph) -> None:
    inspector = scene_graph.model_inspector()
    for finger in ("left_finger", "right_finger"):
        ids = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(finger))
        names = [inspector.GetName(g) for g in ids]
        assert any(n.endswith(f"{finger}_pad") for n in names), names
        assert len(ids) == 2, names  # finger box + pad; the point-contact spheres are gone
        for g in ids:
            assert not isinstance(inspector.GetShape(g), Sphere)
            props = inspector.GetProximityProperties(g)
            assert props.HasProperty("hydroelastic", "compliance_type")
            modulus = props.GetProperty("hydroelastic", "hydroelastic_modulus")
            assert 1e5 <= modulus <= 1e6
            assert 1.0 <= props.GetProperty("material", "hunt_crossley_dissipation") <= 3.0
            friction = props.GetProperty("material", "coulomb_friction")
            assert friction.static_friction() == friction.dynamic_friction() == 1.0


def _check_wrist_filter(plant: MultibodyPlant, scene_graph) -> None:
    inspector = scene_graph.model_inspector()
    g5 = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("iiwa_link_5"))[0]
    g7 = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("iiwa_link_7"))[0]
    g3 = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("iiwa_link_3"))[0]
    assert inspector.CollisionFiltered(g5, g7)
    assert not inspector.CollisionFiltered(g3, g7)


def test_env_folder_is_used(monkeypatch, fake_drake_models):
    monkeypatch.setenv(models.ENV_VAR, str(fake_drake_models))
    assert models.drake_models_source() == "env"
    res = models.resolve_drake_models()
    assert res.drake_models_dir == fake_drake_models.resolve()
    plant, scene_graph, robot = _build()
    assert robot.source == "env"
    _check_robot(plant, robot)
    _check_pads(plant, scene_graph)


def test_shared_drake_models_build_the_robot(monkeypatch, fake_drake_models):
    """Drake's own models via tests/conftest.py's MANIP_SYSTEM_DRAKE_MODELS (set when
    ../shared/drake_models exists); on a machine without that folder, the fake copy stands in."""
    if not os.environ.get(models.ENV_VAR):
        monkeypatch.setenv(models.ENV_VAR, str(fake_drake_models))
    res = models.resolve_drake_models()
    assert res.source == "env"
    assert (res.drake_models_dir / models.IIWA_REL).is_file()
    plant, scene_graph, robot = _build()
    _check_robot(plant, robot)
    _check_pads(plant, scene_graph)
    _check_wrist_filter(plant, scene_graph)


def test_primitive_fallback_warns_once(primitive_env, caplog):
    with caplog.at_level(logging.WARNING, logger="manip_system.sim.models"):
        assert models.drake_models_source() == "primitive"
        plant, scene_graph, robot = _build()
        _build()  # a second robot in the same process: still one warning
        models.drake_models_source()
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    assert models.ENV_VAR in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    assert robot.source == "primitive"
    _check_robot(plant, robot)
    _check_pads(plant, scene_graph)
    _check_wrist_filter(plant, scene_graph)
    # The primitive models use primitives only.
    inspector = scene_graph.model_inspector()
    for g in inspector.GetAllGeometryIds(Role.kIllustration):
        assert type(inspector.GetShape(g)).__name__ in ("Box", "Cylinder", "Sphere")


def test_fetch_timeout_falls_back_quickly(monkeypatch):
    monkeypatch.delenv(models.ENV_VAR, raising=False)
    monkeypatch.setenv(models.FETCH_TIMEOUT_ENV_VAR, "0.05")
    t0 = time.monotonic()
    assert models.drake_models_source() == "primitive"
    assert time.monotonic() - t0 < 5.0


def test_bad_env_path_names_it(monkeypatch, tmp_path):
    missing = tmp_path / "no_such_models"
    monkeypatch.setenv(models.ENV_VAR, str(missing))
    with pytest.raises(FileNotFoundError, match="no_such_models"):
        models.drake_models_source()
    empty = tmp_path / "empty_models"
    empty.mkdir()
    monkeypatch.setenv(models.ENV_VAR, str(empty))
    with pytest.raises(FileNotFoundError, match="empty_models.*iiwa14_primitive_collision"):
        _build()


def test_bad_fetch_timeout(monkeypatch):
    monkeypatch.delenv(models.ENV_VAR, raising=False)
    monkeypatch.setenv(models.FETCH_TIMEOUT_ENV_VAR, "soon")
    with pytest.raises(ValueError, match=models.FETCH_TIMEOUT_ENV_VAR):
        models.drake_models_source()


def test_parser_resolves_both_packages(primitive_env):
    plant = MultibodyPlant(0.0)
    parser = models.make_parser(plant)
    pm = parser.package_map()
    assert Path(pm.GetPath("manip_system")) == models.MODELS_DIR
    assert not pm.Contains("drake_models")  # no network attempt in the primitive case
    (wsg,) = parser.AddModels(url=models.PRIMITIVE_WSG_URL)
    assert plant.HasBodyNamed("left_finger", wsg)


def test_custom_X_7B():
    X = np.eye(4)
    X[:3, 3] = (0.0, 0.0, 0.12)
    plant, _, robot = _build(X_7B=X)
    ctx = plant.CreateDefaultContext()
    X_7B = plant.CalcRelativeTransform(
        ctx, plant.GetFrameByName("iiwa_link_7"), plant.GetFrameByName("body", robot.wsg)
    )
    assert np.allclose(X_7B.GetAsMatrix4(), X)
    with pytest.raises(ValueError, match="X_7B"):
        models.add_iiwa_and_wsg(MultibodyPlant(0.0), X_7B=np.eye(3))


def test_controller_plant_matches_full_plant_dynamics():
    plant, _, robot = _build()
    ctrl = models.make_controller_plant()
    assert ctrl.num_positions() == 7 and ctrl.num_actuators() == 7
    c_ctx = ctrl.CreateDefaultContext()
    assert ctrl.CalcTotalMass(c_ctx) == pytest.approx(IIWA_MASS + WSG_MASS, rel=1e-9)
    q = np.array([0.3, 0.6, -0.2, -1.4, 0.4, 0.9, -0.5])
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, robot.iiwa, q)
    ctrl.SetPositions(c_ctx, q)
    M_full = plant.CalcMassMatrix(ctx)
    iiwa_v = [plant.GetJointByName(j).velocity_start() for j in models.IIWA_JOINTS]
    M_arm = M_full[np.ix_(iiwa_v, iiwa_v)]
    assert np.allclose(ctrl.CalcMassMatrix(c_ctx), M_arm, rtol=1e-9, atol=1e-9)
    g_full = plant.CalcGravityGeneralizedForces(ctx)[iiwa_v]
    assert np.allclose(ctrl.CalcGravityGeneralizedForces(c_ctx), g_full, atol=1e-9)
    X_W7 = ctrl.GetFrameByName("iiwa_link_7").CalcPoseInWorld(c_ctx)
    X_WB = ctrl.GetFrameByName("wsg_body").CalcPoseInWorld(c_ctx)
    X_WG_full = plant.GetFrameByName(robot.gripper_frame).CalcPoseInWorld(ctx)
    X_WG_ctrl = ctrl.GetFrameByName(models.GRIPPER_FRAME).CalcPoseInWorld(c_ctx)
    assert np.allclose(X_WG_full.GetAsMatrix4(), X_WG_ctrl.GetAsMatrix4(), atol=1e-12)
    assert np.allclose((X_W7.inverse() @ X_WB).GetAsMatrix4(), models.default_X_7B().GetAsMatrix4())
    with pytest.raises(ValueError, match="opening"):
        models.wsg_spatial_inertia(0.5)


def test_drake_fetch_branch(monkeypatch, fake_drake_models):
    monkeypatch.delenv(models.ENV_VAR, raising=False)
    monkeypatch.setenv(models.FETCH_TIMEOUT_ENV_VAR, "5")
    seen = []

    def fake_fetch(timeout_s):
        seen.append(timeout_s)
        return fake_drake_models

    monkeypatch.setattr(models, "_try_drake_fetch", fake_fetch)
    res = models.resolve_drake_models()
    assert (res.source, res.drake_models_dir, seen) == ("drake", fake_drake_models, [5.0])
    plant, _, robot = _build()
    assert robot.source == "drake" and plant.num_positions() == 9


def _lift_sim(obj, X_OG, opening: float):
    """WSG on a vertical PD slider: close on the object (resting on a table), lift 15 cm, hold.

    Returns the object's height after the lift and its slip relative to the gripper over the hold.
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import PdControllerGains, PrismaticJoint, SpatialInertia
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from manip_system.core.frames import X_GB

    builder = DiagramBuilder()
    plant, _ = table_world(builder)
    parser = models.make_parser(plant)
    res = models.configure_package_map(parser.package_map())
    (wsg,) = parser.AddModelsFromString(models.wsg_sdf_with_pads(res.wsg_file()), "sdf")
    lifter = plant.AddRigidBody("lifter", wsg, SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    slider = plant.AddJoint(
        PrismaticJoint("lift", plant.world_frame(), lifter.body_frame(), [0, 0, 1])
    )
    plant.AddJointActuator("lift", slider, 1000.0).set_controller_gains(
        PdControllerGains(p=2e4, d=2e3)
    )
    plant.WeldFrames(
        lifter.body_frame(), plant.GetFrameByName("body", wsg), RigidTransform(X_OG @ X_GB)
    )
    obj.add_to_plant(plant, "obj")
    for j in models.WSG_JOINTS:  # ~25 N squeeze at the closing error of the grasp
        plant.GetJointActuatorByName(j).set_controller_gains(PdControllerGains(p=5000, d=50))
    plant.Finalize()
    # Desired [left, right, lift] in actuator order: close by 0.4 s, lift 0.5 -> 1.3 s, hold.
    ts = [0.0, 0.4, 0.5, 1.3, 3.5]
    Q = np.array([[-opening, 0, 0, 0, 0], [opening, 0, 0, 0, 0], [0, 0, 0, 0.15, 0.15]])
    src = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.FirstOrderHold(ts, Q), output_derivative_order=1)
    )
    builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(wsg))
    diagram = builder.Build()
    sim = Simulator(diagram)
    pc = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    plant.get_actuation_input_port(wsg).FixValue(pc, np.zeros(3))
    plant.GetJointByName("left_finger_sliding_joint").set_translation(pc, -opening)
    plant.GetJointByName("right_finger_sliding_joint").set_translation(pc, opening)
    body, gripper = plant.GetBodyByName(obj.LINK), plant.GetBodyByName("body", wsg)

    def X_GO():
        return plant.EvalBodyPoseInWorld(pc, gripper).inverse() @ plant.EvalBodyPoseInWorld(
            pc, body
        )

    sim.AdvanceTo(1.5)
    X0 = X_GO()
    sim.AdvanceTo(3.5)
    slip = np.linalg.norm(X_GO().translation() - X0.translation())
    return plant.EvalBodyPoseInWorld(pc, body).translation()[2], slip


@pytest.mark.slow
def test_compliant_pads_lift_and_hold_mug_and_bottle(primitive_env):
    """The pads hold a mug by its rim and a bottle by its cap through a 15 cm lift and 2 s hold."""
    from manip_system.sim.objects import Bottle, Mug

    mug, bottle = Mug.sample(0), Bottle.sample(0)
    z_mug, slip_mug = _lift_sim(mug, mug.rim_grasp(np.pi), mug.rim_grasp_opening / 2)
    z_bottle, slip_bottle = _lift_sim(bottle, bottle.cap_grasp(0.4), 0.04)
    assert z_mug > 0.13 and slip_mug < 0.005, (z_mug, slip_mug)
    assert z_bottle > 0.14 and slip_bottle < 0.002, (z_bottle, slip_bottle)
