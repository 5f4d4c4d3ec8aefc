"""The evaluation runner: intervals, summaries, the markdown table and resume (on a stub episode)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from manip_system.eval import runner


def test_wilson_interval_matches_known_values() -> None:
    lo, hi = runner.wilson_interval(45, 50)
    assert lo == pytest.approx(0.7864, abs=1e-3) and hi == pytest.approx(0.9565, abs=1e-3)
    assert runner.wilson_interval(0, 10)[0] == 0.0
    assert runner.wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert runner.wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_and_table() -> None:
    eps = [
        {"success": True, "pick_success": True, "place_success": True, "reason": "success",
         "timings": {"total": 10.0}, "wall_seconds": 11.0},
        {"success": False, "pick_success": True, "place_success": False, "reason": "place failed: x",
         "timings": {"total": 20.0}, "wall_seconds": 21.0},
    ]
    s = runner.summarize(eps)
    assert s["success"]["pick_success"]["rate"] == 1.0
    assert s["success"]["success"]["successes"] == 1
    assert s["failure_reasons"] == {"place failed: x": 1}
    assert s["timings"]["total"]["p50"] == pytest.approx(15.0)
    md = runner.markdown("mug_on_hanger", "default", "scripted", s)
    assert "| mug_on_hanger | default | 1.00 [" in md and "(1/2)" in md
    assert s["place_error"] == {} and "nearest valid" not in md  # no releases judged


def test_summary_splits_place_errors_by_outcome() -> None:
    def ep(placed: bool, pos: float, ang: float) -> dict:
        return {"success": placed, "pick_success": True, "place_success": placed, "reason": "r", "timings": {},
                "place_error": {"position_m": pos, "angle_deg": ang, "mode": 0,
                                "within_tolerance": pos <= 0.01 and ang <= 5.0}}
    eps = [ep(True, 0.004, 3.0), ep(True, 0.02, 9.0), ep(True, 0.012, 4.0), ep(False, 0.05, 20.0),
           {"success": False, "pick_success": False, "place_success": False, "reason": "lost", "timings": {},
            "place_error": None}]
    s = runner.summarize(eps)["place_error"]
    assert s["placed"] == {"episodes": 3, "position_m_p50": pytest.approx(0.012), "angle_deg_p50": pytest.approx(4.0),
                           "within_tolerance": 1}
    assert s["not_placed"]["episodes"] == 1 and s["not_placed"]["position_m_p50"] == pytest.approx(0.05)
    md = runner.markdown("mug_on_hanger", "default", "learned", runner.summarize(eps))
    assert "| placed | 3 | 1.2 cm | 4.0 deg | 1 |" in md and "| not placed | 1 | 5.0 cm | 20.0 deg | 0 |" in md
    assert "as executed" not in md  # no executed releases given


def test_summary_keeps_executed_release_errors_apart() -> None:
    def ep(placed: bool, proposed: float, executed: float) -> dict:
        def err(pos: float) -> dict:
            return {"position_m": pos, "angle_deg": 2.0, "mode": 0, "within_tolerance": pos <= 0.01}
        return {"success": placed, "pick_success": True, "place_success": placed, "reason": "r", "timings": {},
                "place_error": err(proposed), "executed_place_error": err(executed)}
    eps = [ep(True, 0.03, 0.002), ep(True, 0.05, 0.004), ep(False, 0.04, 0.006)]
    s = runner.summarize(eps)
    assert s["place_error"]["placed"]["position_m_p50"] == pytest.approx(0.04)
    assert s["executed_place_error"]["placed"] == {"episodes": 2, "position_m_p50": pytest.approx(0.003),
                                                   "angle_deg_p50": pytest.approx(2.0), "within_tolerance": 2}
    assert s["executed_place_error"]["not_placed"]["within_tolerance"] == 1
    md = runner.markdown("mug_on_hanger", "default", "learned", s)
    proposed, executed = md.split("## Release as executed")
    assert "| placed | 2 | 4.0 cm | 2.0 deg | 0 |" in proposed
    assert "| placed | 2 | 0.3 cm | 2.0 deg | 2 |" in executed and "| not placed | 1 | 0.6 cm | 2.0 deg | 1 |" in executed


def test_evaluate_resumes_without_rerunning(tmp_path: Path, monkeypatch) -> None:
    calls = []

    def fake(job):
        calls.append(job["seed"])
        return {"seed": job["seed"], "split": job["split"], "task": job["task"], "success": job["seed"] % 2 == 0,
                "pick_success": True, "place_success": job["seed"] % 2 == 0, "reason": "r", "timings": {"total": 1.0}}

    monkeypatch.setattr(runner, "_episode", fake)
    runner.evaluate("bottle_on_tray", "default", 3, tmp_path, seed=0, scripted=True, progress=False)
    assert calls == [0, 1, 2]
    report = runner.evaluate("bottle_on_tray", "default", 5, tmp_path, seed=0, scripted=True, progress=False)
    assert calls == [0, 1, 2, 3, 4]  # the first three were read back, not rerun
    assert report["summary"]["success"]["success"]["successes"] == 3
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 5
    assert json.loads((tmp_path / "results.json").read_text())["summary"]["episodes"] == 5
    with pytest.raises(ValueError, match="split"):
        runner.evaluate("bottle_on_tray", "nope", 1, tmp_path)


def test_resuming_with_another_pick_refinement_is_refused(tmp_path: Path, monkeypatch) -> None:
    jobs = []

    def fake(job):
        jobs.append(job)
        return {"seed": job["seed"], "split": job["split"], "task": job["task"], "success": True,
                "pick_success": True, "place_success": True, "reason": "r", "timings": {"total": 1.0},
                "refine_picks": job["refine_picks"], "refine_picks_requested": job["refine_picks"],
                "refine_places_requested": job["refine_places"]}

    monkeypatch.setattr(runner, "_episode", fake)
    runner.evaluate("mug_on_hanger", "default", 2, tmp_path / "a", progress=False)
    assert [j["refine_picks"] for j in jobs] == ["alternate", "alternate"]  # the mug's default, resolved
    runner.evaluate("mug_on_hanger", "default", 3, tmp_path / "a", refine_picks="alternate", progress=False)
    assert len(jobs) == 3  # the same mode resumes
    with pytest.raises(ValueError, match="refined 'alternate', not 'off'"):
        runner.evaluate("mug_on_hanger", "default", 4, tmp_path / "a", refine_picks=False, progress=False)
    assert len(jobs) == 3
    # A folder written before episodes recorded the request: the mode that ran decides.
    old = tmp_path / "b"
    old.mkdir()
    (old / "episodes.jsonl").write_text(json.dumps({"seed": 0, "success": True, "refine_picks": "off"}) + "\n")
    with pytest.raises(ValueError, match="--refine-picks off"):
        runner.evaluate("mug_on_hanger", "default", 2, old, progress=False)
    runner.evaluate("bottle_on_tray", "default", 1, tmp_path / "c", refine_picks=True, progress=False)
    assert jobs[-1]["refine_picks"] == "ranked" and jobs[-1]["refine_places"] == "off"  # the default
    # The place refinement likewise; episodes that recorded none ran before it existed: off.
    runner.evaluate("bottle_on_tray", "default", 1, tmp_path / "d", refine_places=True, progress=False)
    assert jobs[-1]["refine_places"] == "ranked"
    with pytest.raises(ValueError, match="places were refined 'ranked', not 'off': use another --out folder, "
                                         "or --refine-places ranked"):
        runner.evaluate("bottle_on_tray", "default", 2, tmp_path / "d", progress=False)
    with pytest.raises(ValueError, match="places were refined 'off', not 'ranked'"):
        runner.evaluate("mug_on_hanger", "default", 2, old, refine_picks="off", refine_places=True, progress=False)
