"""Demonstrations on disk: one versioned ``.npz`` file per demonstration (numpy only).

This module imports neither torch nor Drake, so the Drake-side demonstrator writes demonstrations
with it and the learner reads them back.

Format ``manip_system.demo`` version 1
---------------------------------------
A demonstration is a NumPy ``.npz`` archive (a zip file, written with ``np.savez_compressed``,
read with ``allow_pickle=False``) holding exactly these arrays:

======================  ================  =====================================================
key                     dtype, shape      content
======================  ================  =====================================================
``header``              uint8 ``[B]``     UTF-8 JSON object (see below)
``{S}/scene_xyz``       float64 ``[N,3]`` scene cloud O_s of stage S, world frame W, metres
``{S}/scene_rgb``       float64 ``[N,3]`` its colours in [0, 1]
``{S}/grasp_xyz``       float64 ``[M,3]`` grasp cloud O_e of stage S, gripper frame G, metres
``{S}/grasp_rgb``       float64 ``[M,3]`` its colours in [0, 1]
``{S}/X_WG``            float64 ``[4,4]`` demonstrated target pose of G in W for stage S
======================  ================  =====================================================

for both stages ``S`` in ``("pick", "place")``. The header is
``{"format": "manip_system.demo", "version": 1, "task": str, "stages": ["pick", "place"],
"meta": {...}, "sha256": str}``: ``meta`` is free JSON (seeds, instance parameters, software
versions, ...) and ``sha256`` is :func:`content_hash` of the arrays, checked on load. One ``meta``
key is read by the learner when present: ``approach_W``, ``{S: [x, y, z]}``, the world direction of
the demonstrated final motion onto ``{S}/X_WG`` (:mod:`~manip_system.learning.templates`). The gripper
frame G is the one of :mod:`manip_system.core.frames`. Scene clouds are what the cameras saw
before that stage (fused, cropped, downsampled, robot removed); the place-stage grasp cloud is the
gripper with the held object, observed after the pick and expressed in G.

A loader meeting an unknown ``format``, another ``version``, a missing or misshapen array, a
content hash mismatch, or a truncated or corrupt archive raises ``ValueError`` naming the file
and the problem. A directory of demonstrations is every ``*.npz`` in it, in sorted file-name
order (:func:`load_demos`).

>>> import numpy as np, tempfile, os
>>> from manip_system.core.types import PointCloud
>>> s = StageDemo(PointCloud(np.zeros((2, 3)), np.ones((2, 3))),
...               PointCloud(np.zeros((1, 3)), np.ones((1, 3)), "G"), np.eye(4))
>>> demo = Demo("mug_on_hanger", pick=s, place=s, meta={"seed": 0})
>>> path = os.path.join(tempfile.mkdtemp(), "demo_0000.npz")
>>> save_demo(path, demo)
>>> load_demo(path) == demo
True
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manip_system.core.types import PointCloud

FORMAT = "manip_system.demo"
VERSION = 1
STAGES = ("pick", "place")
_ARRAYS = ("scene_xyz", "scene_rgb", "grasp_xyz", "grasp_rgb", "X_WG")


def _check_pose(X: np.ndarray, where: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.shape != (4, 4):
        raise ValueError(f"{where} must be [4, 4], got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{where} contains NaN or infinite values")
    R = X[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6:
        raise ValueError(f"{where} has no proper rotation block (|RᵀR − I| or |det R − 1| > 1e-6)")
    if np.abs(X[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise ValueError(f"{where} must have last row [0, 0, 0, 1]")
    return X


@dataclass(frozen=True)
class StageDemo:
    """What one stage (pick or place) of a demonstration holds.

    Attributes:
        scene: scene cloud O_s in the world frame W (``frame == "W"``), N >= 1 points.
        grasp: grasp cloud O_e in the gripper frame G (``frame == "G"``), M >= 1 points.
        X_WG: ``[4, 4]`` float64 demonstrated pose of G in W (metres).
    """

    scene: PointCloud
    grasp: PointCloud
    X_WG: np.ndarray

    def __post_init__(self) -> None:
        for name, frame in (("scene", "W"), ("grasp", "G")):
            cloud = getattr(self, name)
            if not isinstance(cloud, PointCloud):
                raise ValueError(
                    f"StageDemo.{name} must be a core PointCloud, got {type(cloud).__name__}"
                )
            if cloud.frame != frame:
                raise ValueError(
                    f"StageDemo.{name} must be in frame {frame!r}, got {cloud.frame!r}"
                )
            if len(cloud) == 0:
                raise ValueError(f"StageDemo.{name} is empty (need at least 1 point)")
        object.__setattr__(self, "X_WG", _check_pose(self.X_WG, "StageDemo.X_WG"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StageDemo):
            return NotImplemented
        return all(np.array_equal(a, b) for a, b in zip(_stage_arrays(self), _stage_arrays(other)))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Demo:
    """One demonstration of a pick-and-place task.

    Attributes:
        task: task name, e.g. "mug_on_hanger".
        pick: the pick stage.
        place: the place stage.
        meta: JSON-ready dict (seeds, instance parameters, software versions, ...).
    """

    task: str
    pick: StageDemo
    place: StageDemo
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"Demo.task must be a non-empty string, got {self.task!r}")
        for s in STAGES:
            if not isinstance(getattr(self, s), StageDemo):
                raise ValueError(
                    f"Demo.{s} must be a StageDemo, got {type(getattr(self, s)).__name__}"
                )
        if not isinstance(self.meta, dict):
            raise ValueError(f"Demo.meta must be a dict, got {type(self.meta).__name__}")
        try:
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"Demo.meta must be JSON-serialisable: {e}") from e

    def stage(self, name: str) -> StageDemo:
        """The :class:`StageDemo` of ``name`` ("pick" or "place")."""
        if name not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {name!r}")
        return getattr(self, name)


def _stage_arrays(s: StageDemo) -> tuple[np.ndarray, ...]:
    return (s.scene.xyz, s.scene.rgb, s.grasp.xyz, s.grasp.rgb, s.X_WG)


def _arrays(demo: Demo) -> dict[str, np.ndarray]:
    out = {}
    for s in STAGES:
        for key, a in zip(_ARRAYS, _stage_arrays(demo.stage(s))):
            out[f"{s}/{key}"] = np.ascontiguousarray(a, dtype=np.float64)
    return out


def content_hash(task: str, arrays: dict[str, np.ndarray]) -> str:
    """sha256 (hex) of the task name and the named float64 arrays (names, shapes and bytes)."""
    h = hashlib.sha256()
    h.update(task.encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key], dtype=np.float64)
        h.update(f"|{key}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_demo(path: str | Path, demo: Demo) -> None:
    """Write ``demo`` to ``path`` (an ``.npz`` file, format version :data:`VERSION`).

    The file is written to a temporary name and renamed, so a crash never leaves half a file.

    Args:
        path: destination; its suffix must be ``.npz``.
        demo: the demonstration.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: demonstration files must end in .npz")
    if not isinstance(demo, Demo):
        raise ValueError(f"demo must be a Demo, got {type(demo).__name__}")
    arrays = _arrays(demo)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "task": demo.task,
        "stages": list(STAGES),
        "meta": demo.meta,
        "sha256": content_hash(demo.task, arrays),
    }
    arrays["header"] = np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read demonstration file ({e})") from e
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error) as e:
        raise ValueError(
            f"{path}: corrupt or truncated demonstration file ({type(e).__name__}: {e})"
        ) from e


def load_demo(path: str | Path) -> Demo:
    """Read one demonstration written by :func:`save_demo`.

    Args:
        path: the ``.npz`` file.

    Returns:
        The :class:`Demo`.

    Raises:
        ValueError: naming the file, for a missing, truncated or corrupt file, another format or
            version, missing or misshapen arrays, or a content hash mismatch.
    """
    path = Path(path)
    arrays = _read_archive(path)
    if "header" not in arrays:
        raise ValueError(f"{path}: not a manip_system demonstration (no 'header' array)")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: corrupt header ({e})") from e
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        fmt = header.get("format") if isinstance(header, dict) else None
        raise ValueError(f"{path}: not a manip_system demonstration (format {fmt!r})")
    if header.get("version") != VERSION:
        raise ValueError(
            f"{path}: demonstration format version {header.get('version')!r} is not supported "
            f"(this loader reads version {VERSION})"
        )
    expected = {f"{s}/{k}" for s in STAGES for k in _ARRAYS}
    missing, extra = sorted(expected - set(arrays)), sorted(set(arrays) - expected)
    if missing or extra:
        raise ValueError(f"{path}: arrays missing {missing} or unexpected {extra}")
    for key, a in arrays.items():
        if a.dtype != np.float64:
            raise ValueError(f"{path}: array {key!r} must be float64, got {a.dtype}")
    task = header.get("task")
    if not isinstance(task, str):
        raise ValueError(f"{path}: header has no task name")
    if content_hash(task, arrays) != header.get("sha256"):
        raise ValueError(f"{path}: content hash mismatch (the arrays were modified or corrupted)")
    try:
        stages = {
            s: StageDemo(
                PointCloud(arrays[f"{s}/scene_xyz"], arrays[f"{s}/scene_rgb"], "W"),
                PointCloud(arrays[f"{s}/grasp_xyz"], arrays[f"{s}/grasp_rgb"], "G"),
                arrays[f"{s}/X_WG"],
            )
            for s in STAGES
        }
        return Demo(task, meta=header.get("meta", {}), **stages)
    except ValueError as e:
        raise ValueError(f"{path}: invalid content: {e}") from e


def demo_paths(directory: str | Path) -> list[Path]:
    """The ``*.npz`` files of ``directory`` in sorted name order (the loading order)."""
    d = Path(directory)
    if not d.is_dir():
        raise ValueError(f"{d}: demonstration directory not found")
    return sorted(p for p in d.iterdir() if p.suffix == ".npz" and p.is_file())


def load_demos(directory: str | Path) -> list[Demo]:
    """Load every demonstration of ``directory`` in sorted file-name order.

    Raises:
        ValueError: the directory is missing or holds no ``*.npz`` file, or a file is invalid
            (see :func:`load_demo`).
    """
    paths = demo_paths(directory)
    if not paths:
        raise ValueError(f"{directory}: no demonstration files (*.npz)")
    return [load_demo(p) for p in paths]


def dataset_fingerprint(demos: list[Demo]) -> str:
    """sha256 (hex) of the content the learner sees: the task and arrays of every demo, in order.

    ``meta`` is not part of it (the same data with other version strings trains the same model).
    """
    h = hashlib.sha256(f"{FORMAT}/{VERSION}|{len(demos)}|".encode())
    for demo in demos:
        h.update(content_hash(demo.task, _arrays(demo)).encode())
    return h.hexdigest()


def _ring(
    rng: np.random.Generator, n: int, center: np.ndarray, r: float, z0: float, z1: float
) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(z0, z1, n)
    return np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a), z], axis=1)


def _gripper_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """Two finger pads (±x, opening 6 cm) and a palm above them, approach axis +z, in G [m]."""
    k = n // 3
    pad = np.array([0.008, 0.02, 0.04])
    left = rng.uniform(0, 1, (k, 3)) * pad + [-0.038, -0.01, -0.02]
    right = rng.uniform(0, 1, (k, 3)) * pad + [0.030, -0.01, -0.02]
    palm = rng.uniform(0, 1, (n - 2 * k, 3)) * [0.08, 0.03, 0.01] + [-0.04, -0.015, -0.035]
    return np.concatenate([left, right, palm])


def synthetic_demo(
    seed: int, *, task: str = "synthetic_mug", n_scene: int = 2000, n_grasp: int = 300
) -> Demo:
    """A synthetic demonstration for tests and benchmarks (no simulator): a mug on a table.

    Pick: the scene is a 0.5 m table top (z = 0) with a mug (radius 4 cm, height 10 cm) at a seeded
    place; X_WG grasps the rim at a seeded angle with the approach axis (+z of G) pointing down and
    the fingers (±x of G) straddling the wall. Place: the scene is the table with a small box (a
    "tray"), the grasp cloud is the gripper plus the held rim, and X_WG holds the mug above the box.

    Args:
        seed: seeds the mug position, the rim angle and the points (``meta`` records
            ``mug_center``, ``rim_angle`` and ``box_center``; every rim angle is a valid pick).
        task: the task name stored in the demo.
        n_scene: scene points per stage; n_grasp: gripper points.
    """
    rng = np.random.default_rng(seed)
    c = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.0])
    n_mug = n_scene // 3
    table = np.concatenate(
        [rng.uniform(-0.25, 0.25, (n_scene - n_mug, 2)), np.zeros((n_scene - n_mug, 1))], 1
    )
    mug = _ring(rng, n_mug, c, 0.04, 0.0, 0.10)
    scene_xyz = np.concatenate([table, mug])
    scene_rgb = np.concatenate(
        [np.full((len(table), 3), 0.6), np.tile([0.8, 0.2, 0.1], (n_mug, 1))]
    )
    scene_rgb = np.clip(scene_rgb + rng.normal(0, 0.02, scene_rgb.shape), 0, 1)
    phi = rng.uniform(0, 2 * np.pi)
    x_G = np.array([np.cos(phi), np.sin(phi), 0.0])
    z_G = np.array([0.0, 0.0, -1.0])
    X_pick = np.eye(4)
    X_pick[:3, :3] = np.stack([x_G, np.cross(z_G, x_G), z_G], axis=1)
    X_pick[:3, 3] = c + 0.04 * x_G + [0, 0, 0.09]
    grip = _gripper_cloud(rng, n_grasp)
    grip_rgb = np.full((n_grasp, 3), 0.25)
    pick = StageDemo(PointCloud(scene_xyz, scene_rgb, "W"), PointCloud(grip, grip_rgb, "G"), X_pick)
    # place: a box on the table, the mug's rim held in the fingers (rim along -z of W = +z of G)
    b = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)])
    n_box = n_scene // 4
    box = rng.uniform(0, 1, (n_box, 3)) * [0.12, 0.12, 0.03] + [b[0] - 0.06, b[1] - 0.06, 0.0]
    table2 = np.concatenate(
        [rng.uniform(-0.25, 0.25, (n_scene - n_box, 2)), np.zeros((n_scene - n_box, 1))], 1
    )
    place_scene = np.concatenate([table2, box])
    place_rgb = np.concatenate(
        [np.full((n_scene - n_box, 3), 0.6), np.tile([0.2, 0.3, 0.8], (n_box, 1))]
    )
    held = _ring(rng, n_grasp // 2, np.array([-0.04, 0.0]), 0.04, -0.01, 0.09)  # in G, mug below
    place_grasp = np.concatenate([grip, held])
    place_grasp_rgb = np.concatenate([grip_rgb, np.tile([0.8, 0.2, 0.1], (len(held), 1))])
    X_place = np.eye(4)
    X_place[:3, :3] = X_pick[:3, :3]
    X_place[:3, 3] = [b[0] + 0.04 * x_G[0], b[1] + 0.04 * x_G[1], 0.13]
    place = StageDemo(
        PointCloud(place_scene, place_rgb, "W"),
        PointCloud(place_grasp, place_grasp_rgb, "G"),
        X_place,
    )
    meta = {
        "synthetic": True,
        "seed": int(seed),
        "mug_center": c.tolist(),
        "rim_angle": float(phi),
        "box_center": b.tolist(),
    }
    return Demo(task, pick=pick, place=place, meta=meta)
