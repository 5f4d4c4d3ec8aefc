"""viz.notebook_tools: settings and short mode, work folders, Meshcat drawing, the observed pick scene
and its ground-truth grasps, evaluation over splits (stub episodes), readable summaries."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from manip_system.core.types import PoseProposals
from manip_system.learning.dataset import synthetic_demo
from manip_system.learning.introspect import Denoising, EquivarianceCheck, rigid_motion
from manip_system.viz import notebook_tools as nt


def test_short_mode_and_config(monkeypatch) -> None:
    monkeypatch.setenv(nt.SHORT_ENV, "1")
    assert nt.short_mode()
    short = nt.notebook_config()
    assert short.short and short.num_demos == 1 and short.train_steps == 20 and short.eval_episodes == 1
    assert short.model == nt.TINY_MODEL and short.eval_splits == ("default",) and short.eval_scripted
    monkeypatch.setenv(nt.SHORT_ENV, "no")
    assert not nt.short_mode()
    full = nt.notebook_config()
    assert not full.short and full.num_demos == 10 and full.train_steps == 1200 and not full.eval_scripted
    assert len(full.eval_splits) == 5
    assert nt.notebook_config(short=True, seed=4).seed == 4
    with pytest.raises(ValueError, match="num_demos"):
        nt.notebook_config(short=True, num_demos=0)
    with pytest.raises(ValueError, match="eval_splits"):
        nt.notebook_config(short=True, eval_splits=("nope",))
    with pytest.raises(ValueError, match="task"):
        nt.notebook_config(short=True, task="juggle")


def test_work_dir_separates_short_runs(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(nt.DIR_ENV, str(tmp_path))
    assert nt.work_dir("demos", short=False) == tmp_path / "demos"
    assert nt.work_dir("demos", short=True) == tmp_path / "short" / "demos"
    assert (tmp_path / "short" / "demos").is_dir()


def test_value_colors_and_error_rows() -> None:
    c = nt.value_colors(np.array([0.0, 0.5, 1.0]), "Greys")
    assert c.shape == (3, 3) and np.all(c[0] > c[2])  # Greys: low is light
    np.testing.assert_allclose(nt.value_colors(np.array([2.0, 2.0])), nt.value_colors(np.array([0.0, 0.0])))
    rows = nt.error_rows(np.array([0.01234, 0.5]), np.radians([5.0, 90.0]))
    assert rows == [{"rank": 0, "position_cm": 1.23, "angle_deg": 5.0}, {"rank": 1, "position_cm": 50.0, "angle_deg": 90.0}]
    with pytest.raises(ValueError, match="alike"):
        nt.error_rows(np.zeros(2), np.zeros(3))


def test_describe_and_format() -> None:
    demos = [synthetic_demo(0, n_scene=120, n_grasp=30), synthetic_demo(1, n_scene=120, n_grasp=30)]
    rows = nt.describe_demos(demos)
    assert [r["seed"] for r in rows] == [0, 1] and rows[0]["pick_scene_points"] == 120
    assert rows[1]["pick_p_WG"] == np.round(demos[1].pick.X_WG[:3, 3], 3).tolist()
    text = nt.format_outcome({"task": "bottle_on_tray", "seed": 3, "success": False, "pick_success": True,
                              "place_success": False, "outcome": "success", "reason": "place failed: tilted",
                              "timings": {"proposal": 1.25}, "sim_seconds": 12.0})
    assert "FAILURE" in text and "pick ok, place failed" in text and "proposal 1.2" in text and "12.0 s" in text


def test_evaluate_splits_and_load_results(tmp_path: Path, monkeypatch) -> None:
    from manip_system.eval import runner

    def fake(job):
        ok = job["split"] == "default"
        return {"seed": job["seed"], "split": job["split"], "task": job["task"], "success": ok,
                "pick_success": True, "place_success": ok, "reason": "r", "timings": {"total": 1.0}}

    monkeypatch.setattr(runner, "_episode", fake)
    reports = nt.evaluate_splits("bottle_on_tray", ("unseen_poses", "default"), 2, tmp_path, scripted=True,
                                 progress=False)
    assert [r["split"] for r in reports] == ["unseen_poses", "default"]
    loaded = nt.load_results(tmp_path)
    assert [r["split"] for r in loaded] == ["default", "unseen_poses"]  # SPLITS order
    assert loaded[0]["summary"]["success"]["success"]["successes"] == 2
    assert loaded[1]["summary"]["success"]["success"]["successes"] == 0
    assert json.loads((tmp_path / "default" / "results.json").read_text())["policy"] == "scripted"
    with pytest.raises(FileNotFoundError, match="results.json"):
        nt.load_results(tmp_path / "nothing")


def test_show_diagram_reads_the_rendered_picture() -> None:
    svg = nt.show_diagram("bottle_on_tray")
    assert svg.data.lstrip().startswith("<svg") and "supervisor" in svg.data
    with pytest.raises(FileNotFoundError, match="manip-system diagram"):
        nt.show_diagram("no_such_task")


@pytest.fixture(scope="module")
def meshcat():
    from manip_system.viz.meshcat_draw import start_meshcat

    return start_meshcat()


def test_drawing_in_meshcat(meshcat) -> None:
    demo = synthetic_demo(0, n_scene=120, n_grasp=30)
    nt.draw_demo(meshcat, demo)
    for p in ("demo/pick/scene", "demo/pick/X_WG", "demo/place/grasp"):
        assert meshcat.HasPath(p), p
    path = np.tile(np.eye(4), (4, 3, 1, 1))
    path[:, :, 0, 3] = np.linspace(0.1, 0.0, 4)[:, None]
    den = Denoising(PoseProposals(path[-1, :2], np.array([1.0, 0.5])), path, np.array([2, 0]))
    nt.draw_denoising(meshcat, "den", den, every=2)
    for p in ("den/paths/000", "den/paths/002", "den/start/001", "den/proposals/000", "den/proposals/001",
              "den/particles/002/z"):
        assert meshcat.HasPath(p), p
    nt.draw_points(meshcat, "pts", np.zeros((3, 3)), np.ones((3, 3)), X_WF=np.eye(4))
    assert meshcat.HasPath("pts")


@pytest.mark.slow
def test_observed_scene_and_ground_truth_grasp_errors() -> None:
    scene = nt.observe_pick_scene("bottle_on_tray", 0)
    assert scene.scene.frame == "W" and scene.grasp.frame == "G" and len(scene.scene) > 1000
    lo, hi = scene.scene.xyz.min(0), scene.scene.xyz.max(0)
    assert np.all(scene.X_WO[:3, 3] > lo - 0.05) and np.all(scene.X_WO[:3, 3] < hi + 0.05)
    V = scene.valid_grasps(4)
    assert V.shape == (8, 4, 4)
    np.testing.assert_allclose(nt.pick_errors(scene, V), 0.0, atol=1e-7)
    off = V[:1].copy()
    off[0, 2, 3] += 0.02  # 2 cm above a valid cap grasp
    assert nt.pick_errors(scene, off)[0, 0] == pytest.approx(0.02, abs=1e-6)
    np.testing.assert_allclose(scene.nearest_valid_grasp(off[0]), V[0])
    D = rigid_motion(30.0, (0, 0, 1), (0.02, 0.0, 0.0))
    ref = PoseProposals(V[:3], np.array([3.0, 2.0, 1.0]))
    moved = PoseProposals(D @ V[:3], ref.scores)
    rows = nt.equivariance_target_errors(scene, EquivarianceCheck(D, ref, moved, moved))
    assert [r["proposals"] for r in rows] == ["original scene", "moved, matched start", "moved, plain propose"]
    assert all(max(r["position_cm"]) < 1e-4 and max(r["angle_deg"]) < 1e-3 for r in rows), rows
