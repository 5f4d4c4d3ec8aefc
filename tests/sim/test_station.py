"""Station diagram tests: scenarios build, ports exist with sizes, nothing is left unconnected,
the arm holds a commanded configuration, and scenario errors name their cause."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from manip_system.core.config import ConfigError
from manip_system.sim.scenario import list_scenarios, load_scenario
from manip_system.sim.station import build_station, camera_pose

VECTOR_PORTS = {
    "iiwa.position": 7,
    "wsg.position": 1,
    "wsg.force_limit": 1,
}
VECTOR_OUTPUTS = {
    "iiwa.position_commanded": 7,
    "iiwa.position_measured": 7,
    "iiwa.velocity_estimated": 7,
    "iiwa.state_estimated": 14,
    "wsg.state_measured": 2,
    "wsg.force_measured": 1,
}
ABSTRACT_OUTPUTS = ["body_poses", "query_object", "contact_results", "scene_point_cloud"]


def fix_inputs(station, context, q=None, wsg=0.1):
    d = station.diagram
    d.GetInputPort("iiwa.position").FixValue(context, np.asarray(station.scenario.q0 if q is None else q))
    d.GetInputPort("wsg.position").FixValue(context, [wsg])
    d.GetInputPort("wsg.force_limit").FixValue(context, [40.0])


def _optional_plant_port(plant, name: str) -> bool:
    """MultibodyPlant inputs that Drake treats as zero when unconnected and that we do not use:
    applied forces, the whole-plant actuation, PD desired states, and the actuation of model
    instances without actuators."""
    if name in ("actuation", "applied_generalized_force", "applied_spatial_force") or name.endswith(
        "_desired_state"
    ):
        return True
    if name.endswith("_actuation"):
        instance = plant.GetModelInstanceByName(name[: -len("_actuation")])
        return plant.num_actuated_dofs(instance) == 0
    return False


def unconnected_inputs(diagram, plant) -> list[str]:
    """Required input ports of the diagram's subsystems that are neither connected nor exported."""
    connected = set(diagram.connection_map().keys())
    exported = set()
    for i in range(diagram.num_input_ports()):
        for system, port_index in diagram.GetInputPortLocators(diagram.get_input_port(i).get_index()):
            exported.add((system, port_index))
    missing = []
    for system in diagram.GetSystems():
        for k in range(system.num_input_ports()):
            port = system.get_input_port(k)
            key = (system, port.get_index())
            if key in connected or key in exported:
                continue
            if system is plant and _optional_plant_port(plant, port.get_name()):
                continue
            missing.append(f"{system.get_name()}.{port.get_name()}")
    return missing


@pytest.mark.parametrize("path", list_scenarios(), ids=lambda p: p.stem)
def test_every_scenario_builds_with_named_ports(path: Path) -> None:
    station = build_station(load_scenario(path))
    d = station.diagram
    for name, size in VECTOR_PORTS.items():
        assert d.GetInputPort(name).size() == size, name
    for name, size in VECTOR_OUTPUTS.items():
        assert d.GetOutputPort(name).size() == size, name
    for name in ABSTRACT_OUTPUTS:
        assert d.HasOutputPort(name), name
    assert len(station.cameras) >= 3
    for cam in station.cameras:
        for kind in ("rgb_image", "depth_image", "label_image", "point_cloud"):
            assert d.HasOutputPort(f"{cam.name}.{kind}")
    assert unconnected_inputs(d, station.plant) == []
    assert station.plant.time_step() <= 0.002
    for spec in station.scenario.objects:
        assert station.plant.HasModelInstanceNamed(spec.name)


def test_arm_holds_commanded_configuration() -> None:
    station = build_station(load_scenario("empty"), cameras=False)
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    q_cmd = np.array([0.3, 0.5, -0.2, -1.4, 0.3, 1.0, -0.4])
    station.plant.SetPositions(
        station.plant.GetMyMutableContextFromRoot(ctx), station.robot.iiwa, q_cmd
    )
    fix_inputs(station, ctx, q=q_cmd)
    out = station.diagram.GetOutputPort("iiwa.position_measured")
    worst = 0.0
    for t in np.linspace(0.1, 2.0, 20):
        sim.AdvanceTo(t)
        worst = max(worst, float(np.abs(out.Eval(ctx) - q_cmd).max()))
    assert worst < 1e-3, f"arm drifted {worst:.2e} rad from its command"


def test_arm_tracks_a_step_command() -> None:
    station = build_station(load_scenario("empty"), cameras=False)
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    q_goal = np.asarray(station.scenario.q0) + np.array([0.2, -0.1, 0.1, 0.15, -0.1, 0.1, 0.2])
    fix_inputs(station, ctx, q=q_goal)
    sim.AdvanceTo(2.0)
    q = station.diagram.GetOutputPort("iiwa.position_measured").Eval(ctx)
    assert np.abs(q - q_goal).max() < 2e-3


def test_gripper_follows_position_command() -> None:
    station = build_station(load_scenario("empty"), cameras=False)
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    fix_inputs(station, ctx, wsg=0.04)
    sim.AdvanceTo(1.0)
    width, _ = station.diagram.GetOutputPort("wsg.state_measured").Eval(ctx)
    assert width == pytest.approx(0.04, abs=2e-3)


def test_camera_pose_looks_at_target() -> None:
    scenario = load_scenario("empty")
    for spec in scenario.cameras:
        X = camera_pose(spec)
        assert np.allclose(X[:3, :3].T @ X[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(X[:3, :3]) == pytest.approx(1.0)
        to_target = np.subtract(spec.target, spec.position)
        assert np.allclose(X[:3, 2], to_target / np.linalg.norm(to_target))
        assert X[2, 1] < 0  # image +y (down) points downwards in the world


def test_unknown_scenario_key_is_named(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\ncameras: []\nobjects:\n  - name: a\n    family: box\n    colour: red\n")
    with pytest.raises(ConfigError, match="'colour'"):
        load_scenario(f)
    with pytest.raises(ConfigError, match="'tiem_step'"):
        load_scenario({"tiem_step": 0.001})


def test_missing_model_file_is_named(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\nobjects:\n  - name: a\n    family: file\n    file: no_such_mug.sdf\n")
    with pytest.raises(ConfigError, match="no_such_mug.sdf"):
        load_scenario(f)


def test_bad_values_are_rejected() -> None:
    with pytest.raises(ConfigError, match="time_step"):
        load_scenario({"time_step": 0.01})
    with pytest.raises(ConfigError, match="expected a number"):
        load_scenario({"time_step": "fast"})
    with pytest.raises(ConfigError, match="unique"):
        load_scenario({"objects": [{"name": "a", "family": "box"}, {"name": "a", "family": "box"}]})


def test_object_from_a_model_file(tmp_path: Path) -> None:
    from manip_system.sim.objects import Mug

    sdf = Mug().write_sdf(tmp_path / "my_mug.sdf", "my_mug")
    scenario = load_scenario(
        {
            "name": "file_object",
            "objects": [{"name": "thing", "family": "file", "file": str(sdf), "pose": {"xyz": [0.55, 0.0, 0.05]}}],
        }
    )
    station = build_station(scenario, cameras=False)
    assert station.plant.HasModelInstanceNamed("thing")
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    fix_inputs(station, ctx)
    sim.AdvanceTo(0.6)
    plant = station.plant
    body = plant.get_body(plant.GetBodyIndices(station.objects["thing"])[0])
    p = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(ctx), body).translation()
    # Dropped from 5 cm, it rests on the table where it was put.
    assert p[2] == pytest.approx(0.0, abs=3e-3)
    assert np.allclose(p[:2], [0.55, 0.0], atol=0.01)


def test_meshcat_recording_is_written(tmp_path: Path) -> None:
    from manip_system.viz.meshcat_draw import save_recording, start_meshcat

    meshcat = start_meshcat()
    station = build_station(load_scenario("empty"), meshcat=meshcat, cameras=False)
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    fix_inputs(station, ctx)
    meshcat.StartRecording()
    sim.AdvanceTo(0.3)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = save_recording(meshcat, tmp_path / "episode.html").read_text()
    assert meshcat.web_url().startswith("http://localhost")
    assert len(html) > 100_000 and "<html" in html.lower()
    assert "iiwa" in html  # the robot's geometry paths are in the recording


def test_unconnected_input_detection_reports_a_dangling_port() -> None:
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Adder, ConstantVectorSource

    builder = DiagramBuilder()
    adder = builder.AddNamedSystem("adder", Adder(2, 1))
    src = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(src.get_output_port(), adder.get_input_port(0))
    builder.ExportOutput(adder.get_output_port(), "sum")
    assert unconnected_inputs(builder.Build(), MultibodyPlant(0.0)) == ["adder.u1"]
