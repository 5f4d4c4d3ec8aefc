"""Task objects from model files (``--object-file``): a mesh replaces the bottle at the sampled pose;
missing and unreadable files are one clear error naming the file, in the library and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from manip_system.sim.tasks import FILE_OBJECT_DROP, sample_task_scenario

HALF = (0.025, 0.025, 0.07)  # a 5 x 5 x 14 cm box, its frame at the centre (not on its bottom face)


def write_box_obj(path: Path, half=HALF) -> Path:
    """A closed box mesh (outward faces) centred on its frame's origin."""
    a, b, h = half
    v = [(-a, -b, -h), (a, -b, -h), (a, b, -h), (-a, b, -h), (-a, -b, h), (a, -b, h), (a, b, h), (-a, b, h)]
    faces = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7), (4, 1, 5, 8)]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + ["f " + " ".join(map(str, f)) for f in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def box_obj(tmp_path: Path) -> Path:
    return write_box_obj(tmp_path / "long_box.obj")


def test_obj_replaces_the_bottle_at_the_sampled_pose(box_obj: Path) -> None:
    from pydrake.geometry import Mesh, Role

    from manip_system.sim.objects import ModelFileObject
    from manip_system.sim.station import build_station

    seed = 11
    ref = sample_task_scenario("bottle_on_tray", seed, "default")
    scenario = sample_task_scenario("bottle_on_tray", seed, "default", object_file=box_obj)
    spec, ref_spec = scenario.object("bottle"), ref.object("bottle")
    assert spec.family == "file" and Path(spec.file) == box_obj.resolve()
    # Same draws as the bottle: x, y and yaw; lifted so that the box's bottom is on the table.
    assert spec.pose.xyz[:2] == ref_spec.pose.xyz[:2] and spec.pose.rpy == ref_spec.pose.rpy
    assert spec.pose.xyz[2] == pytest.approx(HALF[2] + FILE_OBJECT_DROP, abs=1e-9)
    # Everything else is the scenario the bottle would have had.
    assert [o for o in scenario.objects if o.name != "bottle"] == [o for o in ref.objects if o.name != "bottle"]

    station = build_station(scenario, cameras=False)
    assert isinstance(station.object_models["bottle"], ModelFileObject)
    plant = station.plant
    body = plant.get_body(plant.GetBodyIndices(station.objects["bottle"])[0])
    assert body.is_floating_base_body()
    context = plant.CreateDefaultContext()
    X_WB = plant.EvalBodyPoseInWorld(context, body).GetAsMatrix4()
    np.testing.assert_allclose(X_WB, spec.pose.matrix(), atol=1e-9)
    inspector = station.scene_graph.model_inspector()
    (gid,) = inspector.GetGeometries(plant.GetBodyFrameIdIfExists(body.index()), Role.kProximity)
    shape = inspector.GetShape(gid)
    assert isinstance(shape, Mesh) and Path(shape.source().path()) == box_obj.resolve()
    # Its lowest vertex is 1 mm above the table; the mesh's volume gave it a mass.
    corners = np.array([[sx * HALF[0], sy * HALF[1], sz * HALF[2], 1.0]
                        for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    assert (corners @ X_WB.T)[:, 2].min() == pytest.approx(FILE_OBJECT_DROP, abs=1e-6)
    assert body.default_mass() == pytest.approx(500.0 * 8 * np.prod(HALF), rel=1e-3)


def test_missing_and_unreadable_files_are_errors_naming_them(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_bottle.obj"
    with pytest.raises(FileNotFoundError, match="no_such_bottle.obj"):
        sample_task_scenario("bottle_on_tray", 0, object_file=missing)
    bad = tmp_path / "garbage.obj"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="garbage.obj"):
        sample_task_scenario("bottle_on_tray", 0, object_file=bad)
    wrong = tmp_path / "bottle.txt"
    wrong.write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match="bottle.txt"):
        sample_task_scenario("bottle_on_tray", 0, object_file=wrong)


@pytest.mark.parametrize("command", ["eval", "run"])
def test_cli_prints_one_line_naming_the_file(command: str, tmp_path: Path, capsys) -> None:
    from manip_system.cli import main

    missing = tmp_path / "no_such_mug.sdf"
    argv = [command, "--task", "mug_on_hanger", "--object-file", str(missing)]
    if command == "eval":
        argv += ["--episodes", "1", "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "no_such_mug.sdf" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out" / "episodes.jsonl").exists()  # failed before any episode
    assert main(argv + ["--scripted"]) == 2
    assert "learned policy" in capsys.readouterr().err


def test_results_record_the_object_file(box_obj: Path, tmp_path: Path, monkeypatch) -> None:
    from manip_system.eval import runner
    from manip_system.systems import full_stack

    calls = []

    def fake_episode(task, seed, *, split, checkpoints, object_file, refine_picks, refine_places):
        calls.append(object_file)
        return {"success": True, "pick_success": True, "place_success": True, "outcome": "SUCCESS",
                "reason": "success", "timings": {"total": 1.0}}

    monkeypatch.setattr(full_stack, "run_learned_episode", fake_episode)
    report = runner.evaluate("bottle_on_tray", "default", 2, tmp_path / "ev", object_file=box_obj, progress=False)
    assert calls == [str(box_obj.resolve())] * 2
    saved = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert saved["object_file"] == str(box_obj.resolve())
    assert [e["object_file"] for e in saved["episodes"]] == [str(box_obj.resolve())] * 2
    assert report["summary"]["success"]["success"]["successes"] == 2
    assert "long_box.obj" in (tmp_path / "ev" / "results.md").read_text()
    # Resuming the folder with the task's own object would mix two objects: refused.
    with pytest.raises(ValueError, match="object file"):
        runner.evaluate("bottle_on_tray", "default", 2, tmp_path / "ev", progress=False)


SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="ball"><link name="ball">
<inertial><mass>0.1</mass><inertia><ixx>4e-5</ixx><iyy>4e-5</iyy><izz>4e-5</izz>
<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>
<visual name="v"><pose>0 0 0.02 0 0 0</pose><geometry><sphere><radius>0.03</radius></sphere></geometry></visual>
<collision name="c"><pose>0 0 0.02 0 0 0</pose><geometry><sphere><radius>0.03</radius></sphere></geometry></collision>
</link>{joint}</model></sdf>
"""


def test_sdf_object_rests_on_the_table_and_a_welded_one_is_refused(tmp_path: Path) -> None:
    free = tmp_path / "ball.sdf"
    free.write_text(SDF.format(joint=""))
    spec = sample_task_scenario("mug_on_hanger", 3, "default", object_file=free).object("mug")
    # The sphere's centre is 2 cm above the link frame: its bottom is 1 cm below it.
    assert spec.pose.xyz[2] == pytest.approx(0.01 + FILE_OBJECT_DROP, abs=1e-9)
    welded = tmp_path / "welded_ball.sdf"
    welded.write_text(SDF.format(joint='<joint name="w" type="fixed"><parent>world</parent><child>ball</child></joint>'))
    with pytest.raises(ValueError, match="welded_ball.sdf.*welded"):
        sample_task_scenario("mug_on_hanger", 3, "default", object_file=welded)
