"""Demonstration files: round trip, determinism, fingerprint, and rejection of bad files."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from manip_system.core.types import PointCloud
from manip_system.learning import dataset
from manip_system.learning.dataset import (
    Demo,
    StageDemo,
    dataset_fingerprint,
    load_demo,
    load_demos,
    save_demo,
    synthetic_demo,
)


@pytest.fixture(scope="module")
def demo() -> Demo:
    return synthetic_demo(3, n_scene=200, n_grasp=40)


def test_round_trip_is_exact(tmp_path: Path, demo: Demo) -> None:
    path = tmp_path / "demo_0000.npz"
    save_demo(path, demo)
    back = load_demo(path)
    assert back == demo
    assert back.task == demo.task and back.meta == demo.meta and back.meta["seed"] == 3
    for s in dataset.STAGES:
        a, b = demo.stage(s), back.stage(s)
        assert np.array_equal(a.scene.xyz, b.scene.xyz) and np.array_equal(a.grasp.rgb, b.grasp.rgb)
        assert np.array_equal(a.X_WG, b.X_WG) and b.X_WG.dtype == np.float64
        assert b.scene.frame == "W" and b.grasp.frame == "G"
    assert not (tmp_path / "demo_0000.npz.tmp").exists()


def test_synthetic_demo_is_consistent(demo: Demo) -> None:
    # pick: the gripper straddles the mug wall: scene points lie between the finger pads in G
    s = synthetic_demo(3, n_scene=1500, n_grasp=40).pick
    X_GW = np.linalg.inv(s.X_WG)
    p_G = s.scene.xyz @ X_GW[:3, :3].T + X_GW[:3, 3]
    between = (np.abs(p_G[:, 0]) < 0.02) & (np.abs(p_G[:, 1]) < 0.01) & (np.abs(p_G[:, 2]) < 0.02)
    assert between.sum() >= 5
    assert np.allclose(s.X_WG[:3, 2], [0, 0, -1])  # approach axis down
    assert synthetic_demo(3, n_scene=200, n_grasp=40) == demo  # seeded


def test_load_demos_sorted_and_fingerprint(tmp_path: Path) -> None:
    demos = [synthetic_demo(i, n_scene=50, n_grasp=12) for i in range(3)]
    for name, d in zip(["b.npz", "c.npz", "a.npz"], demos):
        save_demo(tmp_path / name, d)
    (tmp_path / "notes.txt").write_text("ignored")
    loaded = load_demos(tmp_path)
    assert [d.meta["seed"] for d in loaded] == [2, 0, 1]  # a, b, c
    fp = dataset_fingerprint(loaded)
    assert len(fp) == 64 and fp == dataset_fingerprint(load_demos(tmp_path))
    assert fp != dataset_fingerprint(loaded[::-1])
    moved = Demo(
        loaded[0].task,
        pick=StageDemo(
            loaded[0].pick.scene, loaded[0].pick.grasp, loaded[0].pick.X_WG @ _shift(1e-6)
        ),
        place=loaded[0].place,
        meta=loaded[0].meta,
    )
    assert dataset_fingerprint([moved, *loaded[1:]]) != fp
    # meta is not content
    relabelled = Demo(loaded[0].task, pick=loaded[0].pick, place=loaded[0].place, meta={"x": 1})
    assert dataset_fingerprint([relabelled, *loaded[1:]]) == fp


def _shift(dz: float) -> np.ndarray:
    X = np.eye(4)
    X[2, 3] = dz
    return X


def _rewrite(path: Path, edit) -> None:
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    edit(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _edit_header(arrays: dict, **changes) -> None:
    header = json.loads(arrays["header"].tobytes().decode())
    header.update(changes)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)


def test_rejects_wrong_version_and_format(tmp_path: Path, demo: Demo) -> None:
    path = tmp_path / "v2.npz"
    save_demo(path, demo)
    _rewrite(path, lambda a: _edit_header(a, version=2))
    with pytest.raises(ValueError, match=r"v2\.npz.*version 2 is not supported"):
        load_demo(path)
    save_demo(path, demo)
    _rewrite(path, lambda a: _edit_header(a, format="something.else"))
    with pytest.raises(ValueError, match=r"v2\.npz.*not a manip_system demonstration"):
        load_demo(path)


def test_rejects_truncated_and_corrupt_files(tmp_path: Path, demo: Demo) -> None:
    path = tmp_path / "demo.npz"
    save_demo(path, demo)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"truncated\.npz.*corrupt or truncated"):
        load_demo(truncated)
    # flip bytes inside the compressed payload: zlib or the zip CRC notices
    flipped = bytearray(data)
    for i in range(200, 260):
        flipped[i] ^= 0xFF
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"corrupt\.npz"):
        load_demo(corrupt)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match=r"garbage\.npz.*corrupt or truncated"):
        load_demo(garbage)


def test_rejects_modified_content_and_missing_arrays(tmp_path: Path, demo: Demo) -> None:
    path = tmp_path / "d.npz"
    save_demo(path, demo)

    def nudge(a: dict) -> None:
        a["pick/scene_xyz"] = a["pick/scene_xyz"] + 1e-9

    _rewrite(path, nudge)
    with pytest.raises(ValueError, match="content hash mismatch"):
        load_demo(path)
    save_demo(path, demo)
    _rewrite(path, lambda a: a.pop("place/X_WG"))
    with pytest.raises(ValueError, match=r"missing \['place/X_WG'\]"):
        load_demo(path)
    # a pickled object array is refused (allow_pickle=False), not executed
    buf = io.BytesIO()
    np.save(buf, np.array([object()], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("header.npy", buf.getvalue())
    with pytest.raises(ValueError, match=r"d\.npz"):
        load_demo(path)


def test_load_demos_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not found"):
        load_demos(tmp_path / "missing")
    with pytest.raises(ValueError, match="no demonstration files"):
        load_demos(tmp_path)


def test_demo_validation() -> None:
    cloud_W = PointCloud(np.zeros((2, 3)), np.zeros((2, 3)), "W")
    cloud_G = PointCloud(np.zeros((2, 3)), np.zeros((2, 3)), "G")
    with pytest.raises(ValueError, match="StageDemo.grasp must be in frame 'G'"):
        StageDemo(cloud_W, cloud_W, np.eye(4))
    with pytest.raises(ValueError, match="StageDemo.scene is empty"):
        StageDemo(PointCloud.empty("W"), cloud_G, np.eye(4))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="StageDemo.X_WG has no proper rotation"):
        StageDemo(cloud_W, cloud_G, bad)
    s = StageDemo(cloud_W, cloud_G, np.eye(4))
    with pytest.raises(ValueError, match="Demo.meta must be JSON-serialisable"):
        Demo("t", pick=s, place=s, meta={"a": np.zeros(2)})
    with pytest.raises(ValueError, match="Demo.task"):
        Demo("", pick=s, place=s)


def test_dataset_module_needs_neither_torch_nor_drake() -> None:
    # importing the package runs manip_system/learning/__init__.py (torch); load the module alone
    loader = (
        "import importlib.util, sys; "
        f"spec = importlib.util.spec_from_file_location('dataset_alone', {dataset.__file__!r}); "
        "m = importlib.util.module_from_spec(spec); sys.modules['dataset_alone'] = m; "
        "spec.loader.exec_module(m); "
        "bad = [k for k in ('torch', 'pydrake') if k in sys.modules]; print(','.join(bad) or 'ok')"
    )
    out = subprocess.run([sys.executable, "-c", loader], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"
