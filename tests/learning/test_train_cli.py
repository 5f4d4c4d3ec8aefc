"""`manip-system train`: options reach TrainConfig, bad values give one line and exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from manip_system.cli import main
from manip_system.learning.checkpoint import load_checkpoint, save_checkpoint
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


def test_templates_cli_restores_and_checks(tmp_path: Path, capsys) -> None:
    demos = _demos(tmp_path / "demos")
    out = tmp_path / "place.pt"
    argv = ["train", "--task", "mug_on_hanger", "--stage", "place", "--demos", str(demos), "--out", str(out)]
    assert main([*argv, "--steps", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["templates"] == 2
    stored = load_checkpoint(out).templates
    ckpt = load_checkpoint(out)
    ckpt.templates = None
    save_checkpoint(out, ckpt)
    assert main(["templates", "--checkpoint", str(out), "--demos", str(demos)]) == 0
    assert "2 demonstration templates stored" in capsys.readouterr().out
    again = load_checkpoint(out).templates
    assert all(torch.equal(stored[k], again[k]) for k in stored)
    # other demonstrations, a missing file, an empty folder: one line each, exit code 2
    other = tmp_path / "other"
    other.mkdir()
    save_demo(other / "demo_0000.npz", synthetic_demo(7, task="mug_on_hanger", n_scene=200, n_grasp=40))
    for bad, message in (
        (["--checkpoint", str(out), "--demos", str(other)], "not the ones the model was trained on"),
        (["--checkpoint", str(tmp_path / "none.pt"), "--demos", str(demos)], "is not a file"),
        (["--checkpoint", str(out), "--demos", str(tmp_path)], "no demonstration files"),
    ):
        assert main(["templates", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
