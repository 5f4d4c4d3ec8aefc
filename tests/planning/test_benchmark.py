"""The planner benchmark runs on one scene and reports the required keys with sane values."""

from __future__ import annotations

from manip_system.planning.benchmark import run


def test_benchmark_one_scene_reports_timing_and_success():
    r = run(num_scenes=1, station=False)
    assert r["success_rate"] == 1.0
    assert 0.0 < r["plan_seconds_per_stage"] < 5.0
    assert len(r["synthetic"]["stage_seconds"]) == 2 and r["candidates_per_stage"] == 10
    assert r["synthetic"]["rejections"].get("unreachable", 0) >= 2
