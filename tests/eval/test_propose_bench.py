"""`manip-system bench propose` on given checkpoints and stages, and its errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from manip_system.cli import main
from manip_system.eval import propose_bench
from manip_system.learning.pose_model import checkpoint_path

torch.set_num_threads(1)
DATA = Path(__file__).parent / "data"


def _cache_of_the_stored_scene(tmp_path: Path) -> Path:
    """A held-out cache holding only the stored bottle scene (so nothing is collected)."""
    folder = tmp_path / "heldout" / "bottle_on_tray" / "default"
    folder.mkdir(parents=True)
    shutil.copy(DATA / "heldout_bottle_on_tray.npz", folder / "demo_0000.npz")
    return tmp_path / "heldout"


def test_bench_runs_given_checkpoints_on_one_stage(tmp_path: Path) -> None:
    ckpts = tmp_path / "ckpts"
    ckpts.mkdir()
    for stage in ("pick", "place"):
        shutil.copy(checkpoint_path("bottle_on_tray", stage), ckpts)
    report = propose_bench.run(
        "bottle_on_tray", scenes=1, splits=("default",), stages=("pick",), checkpoints=ckpts,
        cache=_cache_of_the_stored_scene(tmp_path), seed=0, threads=1, progress=False,
    )
    pick = report["splits"]["default"]["pick"]
    assert set(report["splits"]["default"]) == {"pick"}
    # the shipped pick model's top-1 on this scene, seed 0, is a valid grasp (test_shipped_models)
    assert pick["scenes"] == 1 and pick["top1"] == 1.0 and pick["top1_per_scene"] == [True]
    assert pick["top1_position_error_median_m"] < 0.01 and pick["top1_angle_error_median_deg"] < 5.0
    assert report["checkpoints"]["pick"]["checkpoint"] == str(ckpts / "bottle_on_tray_pick.pt")
    assert 0.0 < report["propose_seconds"] <= report["propose_seconds_max"] < 60.0
    assert pick["sampling_rounds_per_scene"] == [1]  # its grasps fit: not sampled again
    assert report["machine"]["torch_threads"] == 1


@pytest.mark.parametrize("task, raw_ok, raw_deg, stack_deg, stack_m", [
    # place: the model's best bottle release, refined on the demonstrations' arrangements, is 0.5
    # degrees off (3.9 as sampled); the stack's, from the unrefined pool seated on the tray's floor, 0.9
    ("bottle_on_tray", True, 0.47, 1.5, 0.005),
    # the model's best mug release, refined and threaded on the peg, 0.6 degrees off the nearest
    # release that hangs (1.2 before its handle and the peg were fitted) and a hit against the
    # exact ones too (as sampled it missed by 1.0 cm and 5.7 degrees); the stack's, from the
    # unrefined pool threaded on the peg, a hit as well
    ("mug_on_hanger", True, 0.59, 4.0, 0.008),
])
def test_as_stack_scores_the_release_the_stack_would_try_first(tmp_path: Path, task: str, raw_ok: bool,
                                                                raw_deg: float, stack_deg: float,
                                                                stack_m: float) -> None:
    folder = tmp_path / "heldout" / task / "default"
    folder.mkdir(parents=True)
    shutil.copy(DATA / f"heldout_{task}.npz", folder / "demo_0000.npz")
    report = propose_bench.run(task, scenes=1, splits=("default",), cache=tmp_path / "heldout", seed=0, threads=1,
                               as_stack=True, progress=False)
    pick, place = report["splits"]["default"]["pick"], report["splits"]["default"]["place"]
    # the grasp tried first, centred on the pads by the planner's geometry, stays a valid one
    assert pick["top1"] == 1.0 and pick["stack_top1"] == 1.0 and pick["stack_top1_position_error_median_m"] < 0.003
    assert place["top1_per_scene"] == [raw_ok] and place["stack_top1_per_scene"] == [True]
    assert place["top1_angle_error_median_deg"] == pytest.approx(raw_deg, abs=0.5)
    table = propose_bench.summary_table(report).splitlines()
    row = next(line for line in table if line.startswith("| default | place |"))
    assert row.split(" | ")[3:5] == [f"{place['top1']:.2f}", f"{place['top10_coverage']:.2f}"]
    assert row.split(" | ")[6] == "1.00"  # as the stack tries it
    if task == "mug_on_hanger":  # also judged against the exact releases alone, and the family recorded
        assert place["top1_exact_release"] == 1.0 and place["stack_top1_exact_release"] == 1.0
        assert report["mug_releases"] == {"slide_m": [-0.005, 0.02], "swing_deg": pytest.approx(20.0)}
        assert row.endswith("| 1.00 / 1.00 |") and "slid -0.5 to +2.0 cm along the peg" in table[-1]
    else:
        assert "top1_exact_release" not in place and "mug_releases" not in report
    assert place["stack_top1_angle_error_median_deg"] < stack_deg
    assert place["stack_top1_position_error_median_m"] < stack_m
    config = report["stack"]["config"]
    assert report["stack"]["proposal_pool"] == 30 and report["stack"]["floor_z"] == 0.0
    assert report["stack"]["pick_refinement"] == {"mug_on_hanger": "alternate", "bottle_on_tray": "alternate"}[task]
    assert report["stack"]["place_refinement"] == "off"
    assert config["place_seat"] is (task == "bottle_on_tray") and config["place_thread_hole"] is (task != "bottle_on_tray")
    assert config["place_propose_floor"] is False and report["floor_z"] is None
    assert report["floor"] == "found in the scene cloud"
    assert pick["support_found"] == 1.0 and place["support_found"] == 1.0  # the stored scene shows its table


def test_bench_rejects_bad_stages_and_missing_checkpoints(tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="stages must be a non-empty subset"):
        propose_bench.run("bottle_on_tray", stages=("grasp",), cache=tmp_path, progress=False)
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        propose_bench.run("bottle_on_tray", threads=0, cache=tmp_path, progress=False)
    only_pick = tmp_path / "only_pick"
    only_pick.mkdir()
    shutil.copy(checkpoint_path("bottle_on_tray", "pick"), only_pick)
    for argv, message in (
        (["--checkpoints", str(tmp_path / "none")], "is not a folder"),
        (["--checkpoints", str(only_pick)], "bottle_on_tray_place.pt; train one with"),
        (["--threads", "0"], "--threads must be >= 1, got 0"),
        (["--floor", "--no-support"], "--floor and --no-support exclude each other"),
    ):
        assert main(["bench", "propose", "--task", "bottle_on_tray", *argv, "--json"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    for other in (["--checkpoints", str(only_pick)], ["--stage", "pick"], ["--threads", "1"], ["--as-stack"],
                  ["--floor"], ["--no-support"]):
        assert main(["bench", "sim", *other]) == 2
        assert "apply to `bench propose` only" in capsys.readouterr().err


def test_bench_cli_stage_and_checkpoints_reach_the_report(tmp_path: Path, monkeypatch, capsys) -> None:
    seen = {}

    def fake_run(**kwargs):
        seen.update(kwargs)
        return {"task": kwargs["task"]}

    monkeypatch.setattr(propose_bench, "run", fake_run)
    argv = ["bench", "propose", "--task", "bottle_on_tray", "--stage", "place", "--split", "default",
            "--scenes", "3", "--checkpoints", str(tmp_path), "--threads", "1", "--as-stack", "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out) == {"task": "bottle_on_tray"}
    assert seen == {"task": "bottle_on_tray", "scenes": 3, "progress": False, "splits": ("default",),
                    "stages": ("place",), "checkpoints": str(tmp_path), "threads": 1, "as_stack": True}
    seen.clear()
    assert main(argv + ["--floor"]) == 0 and seen["floor"] is True and "support" not in seen
    seen.clear()
    assert main(argv + ["--no-support"]) == 0 and seen["support"] is False and "floor" not in seen
    capsys.readouterr()
    # without --json: a table, one row per split and stage
    report = {"task": "bottle_on_tray", "scenes_per_split": 3, "num_candidates": 10, "propose_seconds": 1.25,
              "splits": {"default": {"place": {"scenes": 3, "top1": 2 / 3, "top10_coverage": 0.5,
                                               "top1_position_error_median_m": 0.004,
                                               "top1_angle_error_median_deg": 2.5}}}}
    monkeypatch.setattr(propose_bench, "run", lambda **kwargs: report)
    assert main(argv[:-1]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "bottle_on_tray: 3 held-out scenes a split, 10 candidates a call, median propose call 1.25 s"
    assert "| default | place | 3 | 0.67 | 0.50 | 0.40 cm, 2.5 deg |" in out
    report["propose_seconds_max"] = 3.5
    report["splits"]["default"]["place"]["sampling_rounds_per_scene"] = [1, 3, 2]
    assert main(argv[:-1]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("median propose call 1.25 s (slowest 3.50 s)")
    assert "| default | place | 3 (2 sampled again) | 0.67 | 0.50 | 0.40 cm, 2.5 deg |" in out
