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
