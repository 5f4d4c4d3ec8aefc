"""`manip-system train`: options reach TrainConfig, bad values give one line and exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

from manip_system.cli import main
from manip_system.learning.checkpoint import load_checkpoint
from manip_system.learning.dataset import save_demo, synthetic_demo


def _demos(folder: Path) -> Path:
    folder.mkdir()
    for i in range(2):
        save_demo(folder / f"demo_{i:04d}.npz", synthetic_demo(i, task="mug_on_hanger", n_scene=200, n_grasp=40))
    return folder


def test_train_cli_scene_variants(tmp_path: Path, capsys) -> None:
    demos = _demos(tmp_path / "demos")
    out = tmp_path / "pick.pt"
    argv = ["train", "--task", "mug_on_hanger", "--stage", "pick", "--demos", str(demos), "--out", str(out)]
    assert main([*argv, "--steps", "2", "--scene-variants", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["steps"] == 2 and report["config"]["scene_variants"] == 3
    assert load_checkpoint(out).config["scene_variants"] == 3
    assert main([*argv, "--steps", "2", "--scene-variants", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "TrainConfig.scene_variants must be an integer >= 1" in err[0]
