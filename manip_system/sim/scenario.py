"""The typed scenario a station is built from: table, robot, task objects, cameras, perception.

Scenarios live as YAML files in ``diagrams/`` and load with :func:`load_scenario`: defaults, then the
file, then overrides. Unknown keys and missing model files are errors that name them.

>>> s = load_scenario({"name": "empty", "objects": []})
>>> s.time_step
0.001
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from manip_system.core.config import ConfigError, load_dataclass
from manip_system.core.paths import REPO_ROOT

DIAGRAMS_DIR = REPO_ROOT / "diagrams"

#: The iiwa's default joint configuration: gripper above the table centre, pointing down.
DEFAULT_Q0 = (0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0)


def _rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class Pose:
    """A pose given as translation ``xyz`` [m] and roll-pitch-yaw ``rpy`` [rad] (Drake's RollPitchYaw)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix of this pose."""
        X = np.eye(4)
        X[:3, :3] = _rpy_matrix(self.rpy)
        X[:3, 3] = self.xyz
        return X

    @staticmethod
    def from_matrix(X: np.ndarray) -> Pose:
        R = np.asarray(X)[:3, :3]
        pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
        return Pose(tuple(float(v) for v in np.asarray(X)[:3, 3]), (roll, pitch, yaw))


@dataclass(frozen=True)
class ObjectSpec:
    """One task object or distractor.

    Attributes:
        name: model instance name in the plant (unique in the scenario).
        family: a procedural family of ``manip_system.sim.objects`` ("mug", "hanger", "bottle",
            "tray", "box", "can", "sphere") or "file" for a user model file.
        seed: fixes the instance's parameters within its split's range.
        split: "seen" or "unseen" parameter range.
        params: explicit parameter overrides (names of the family's parameter dataclass).
        file: path of an SDF/URDF/OBJ model when ``family == "file"`` (relative to the scenario file).
        pose: initial pose of the object frame in the world (free bodies) or its weld pose (fixed).
        fixed: weld to the world instead of a free body (hangers, trays).
    """

    name: str
    family: str
    seed: int = 0
    split: str = "seen"
    params: dict[str, float] = field(default_factory=dict)
    file: str | None = None
    pose: Pose = field(default_factory=Pose)
    fixed: bool = False

    def __post_init__(self) -> None:
        if self.split not in ("seen", "unseen"):
            raise ConfigError(f"object {self.name!r}: split must be 'seen' or 'unseen', got {self.split!r}")
        if self.family == "file" and not self.file:
            raise ConfigError(f"object {self.name!r}: family 'file' needs a 'file' path")


@dataclass(frozen=True)
class CameraSpec:
    """An RGB-D camera looking from ``position`` at ``target`` (world frame, metres)."""

    name: str
    position: tuple[float, float, float]
    target: tuple[float, float, float] = (0.55, 0.0, 0.05)
    width: int = 320
    height: int = 240
    fov_y: float = 0.75
    near: float = 0.1
    far: float = 2.5

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"camera {self.name!r}: width and height must be positive")
        if not 0.05 < self.fov_y < 3.0:
            raise ConfigError(f"camera {self.name!r}: fov_y must be in (0.05, 3.0) rad, got {self.fov_y}")
        if not 0 < self.near < self.far:
            raise ConfigError(f"camera {self.name!r}: need 0 < near < far")
        if np.linalg.norm(np.subtract(self.position, self.target)) < 1e-6:
            raise ConfigError(f"camera {self.name!r}: position and target coincide")


@dataclass(frozen=True)
class PerceptionConfig:
    """How camera images become the fused scene cloud.

    Attributes:
        crop_min, crop_max: world-frame workspace box kept [m].
        voxel_size: voxel downsampling edge [m].
        outlier_neighbors, outlier_std_ratio: Open3D statistical outlier removal (0 neighbours: off).
        robot_margin_px: robot pixels are grown by this many pixels before removal, so that edge
            pixels of the arm and gripper are dropped too.
    """

    crop_min: tuple[float, float, float] = (0.15, -0.55, 0.003)
    crop_max: tuple[float, float, float] = (0.95, 0.55, 0.6)
    voxel_size: float = 0.005
    outlier_neighbors: int = 16
    outlier_std_ratio: float = 2.5
    robot_margin_px: int = 2

    def __post_init__(self) -> None:
        if self.voxel_size < 0:
            raise ConfigError("perception.voxel_size must be >= 0")
        if any(a >= b for a, b in zip(self.crop_min, self.crop_max)):
            raise ConfigError("perception.crop_min must be below crop_max on every axis")


@dataclass(frozen=True)
class TableSpec:
    """A fixed box whose top face is the plane z = ``top_z``."""

    center_xy: tuple[float, float] = (0.45, 0.0)
    size: tuple[float, float, float] = (1.3, 1.4, 0.1)
    top_z: float = 0.0


@dataclass(frozen=True)
class ContactConfig:
    """Contact model settings; the finger pads' compliant hydroelastic properties live in sim/models.py."""

    model: str = "hydroelastic_with_fallback"
    approximation: str = "sap"
    friction: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in ("point", "hydroelastic", "hydroelastic_with_fallback"):
            raise ConfigError(f"contact.model {self.model!r} is not a Drake contact model")
        if self.approximation not in ("sap", "similar", "lagged", "tamsi"):
            raise ConfigError(f"contact.approximation {self.approximation!r} is not known")


@dataclass(frozen=True)
class Scenario:
    """Everything a station is built from.

    Attributes:
        name: a label for reports.
        task: "mug_on_hanger", "bottle_on_tray" or "none".
        time_step: MultibodyPlant discrete step [s], at most 0.002.
        q0: initial iiwa joint positions [rad].
        wsg_opening: initial WSG finger separation [m].
        table, objects, cameras, perception, contact: see their classes.
        source: the YAML file this came from (None for mappings); file paths resolve against it.
    """

    name: str = "scenario"
    task: str = "none"
    time_step: float = 0.001
    q0: tuple[float, float, float, float, float, float, float] = DEFAULT_Q0
    wsg_opening: float = 0.1
    table: TableSpec = field(default_factory=TableSpec)
    objects: tuple[ObjectSpec, ...] = ()
    cameras: tuple[CameraSpec, ...] = (
        CameraSpec("camera0", position=(1.35, 0.0, 0.75)),
        CameraSpec("camera1", position=(0.25, 0.85, 0.8)),
        CameraSpec("camera2", position=(0.25, -0.85, 0.8)),
    )
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    source: str | None = None

    def __post_init__(self) -> None:
        if not 0 < self.time_step <= 0.002:
            raise ConfigError(f"time_step must be in (0, 0.002] s, got {self.time_step}")
        if self.task not in ("none", "mug_on_hanger", "bottle_on_tray"):
            raise ConfigError(f"task {self.task!r} is not one of none, mug_on_hanger, bottle_on_tray")
        names = [o.name for o in self.objects]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"object names must be unique, repeated: {sorted(dup)}")
        cams = [c.name for c in self.cameras]
        if len(set(cams)) != len(cams):
            raise ConfigError("camera names must be unique")

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"scenario {self.name!r} has no object {name!r}")

    def with_objects(self, objects: tuple[ObjectSpec, ...]) -> Scenario:
        return replace(self, objects=tuple(objects))

    def resolve_file(self, path: str) -> Path:
        """Resolve a model path from this scenario; a missing file is an error naming it."""
        p = Path(path).expanduser()
        if not p.is_absolute():
            base = Path(self.source).parent if self.source else Path.cwd()
            p = base / p
        if not p.is_file():
            raise ConfigError(f"model file not found: {p}")
        return p


def load_scenario(source: str | Path | dict | None = None, **overrides: Any) -> Scenario:
    """Load a :class:`Scenario` from a YAML file (or a name in diagrams/), a mapping, or defaults.

    Raises:
        ConfigError: naming an unknown key, a bad value, or a missing model file.
    """
    if isinstance(source, str) and not source.endswith((".yaml", ".yml")) and "/" not in source:
        source = DIAGRAMS_DIR / f"{source}.yaml"
    if isinstance(source, (str, Path)):
        overrides.setdefault("source", str(Path(source).resolve()))
    scenario = load_dataclass(Scenario, source, **overrides)
    for obj in scenario.objects:
        if obj.file:
            scenario.resolve_file(obj.file)
    return scenario


def list_scenarios() -> list[Path]:
    """The scenario YAML files shipped in diagrams/."""
    return sorted(DIAGRAMS_DIR.glob("*.yaml"))
