"""Robot models: where the iiwa14 and WSG-50 come from, and how they are added to a plant.

Resolution order for the ``drake_models`` package (Drake's iiwa14 and WSG-50):

1. ``"env"``: the folder named by the environment variable ``MANIP_SYSTEM_DRAKE_MODELS``. If the
   variable is set but the folder is missing or lacks the two model files, that is an error naming
   the path (never a silent fallback).
2. ``"drake"``: Drake's own remote ``drake_models`` package (downloaded once into Drake's cache).
   The fetch runs in a child process bounded by ``MANIP_SYSTEM_DRAKE_FETCH_TIMEOUT`` seconds
   (default 30; ``0`` skips the attempt), so a closed or stalled network fails quickly and cleanly.
3. ``"primitive"``: the project's own primitive-geometry iiwa14 and WSG-like gripper in ``models/``
   (same link, joint and frame names as Drake's), announced by exactly one warning per process.

Whatever the source, the finger collision geometry gets compliant hydroelastic pads (the
drake_models SDF has none): each finger's box becomes compliant hydroelastic, its four point-contact
spheres are dropped and a 3 x 20 x 20 mm pad is added on the inner face of the fingertip.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, ModelInstanceIndex, SpatialInertia

from manip_system.core.frames import X_BG
from manip_system.core.paths import MODELS_DIR

_log = logging.getLogger(__name__)

#: Environment variable naming a local copy of Drake's ``drake_models`` package.
ENV_VAR = "MANIP_SYSTEM_DRAKE_MODELS"
#: Environment variable bounding Drake's remote fetch in seconds (0 disables the attempt).
FETCH_TIMEOUT_ENV_VAR = "MANIP_SYSTEM_DRAKE_FETCH_TIMEOUT"
DEFAULT_FETCH_TIMEOUT_S = 30.0

#: ``models/`` (:data:`~manip_system.core.paths.MODELS_DIR`) is a ROS package of this name.
PACKAGE_NAME = "manip_system"

IIWA_REL = "iiwa_description/urdf/iiwa14_primitive_collision.urdf"
WSG_REL = "wsg_50_description/sdf/schunk_wsg_50_with_tip.sdf"
IIWA_URL = f"package://drake_models/{IIWA_REL}"
WSG_URL = f"package://drake_models/{WSG_REL}"
PRIMITIVE_IIWA_URL = f"package://{PACKAGE_NAME}/robots/iiwa14_primitive.urdf"
PRIMITIVE_WSG_URL = f"package://{PACKAGE_NAME}/robots/wsg_50_primitive.sdf"

#: Name of the gripper frame G (``core.frames.X_BG`` in the WSG body frame) added to the plants.
GRIPPER_FRAME = "gripper_G"

IIWA_JOINTS = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
WSG_JOINTS = ("left_finger_sliding_joint", "right_finger_sliding_joint")

#: Finger pad contact settings (see the facts file: these held a grasp in Drake 1.51).
PAD_HYDROELASTIC_MODULUS = 1.0e6  # Pa
PAD_DISSIPATION = 2.0  # s/m, Hunt-Crossley
PAD_FRICTION = 1.0
#: Pad box (x, y, z) and centre in each finger's frame, on the fingertip's inner face. The pads are
#: 5 mm thick so that their faces nearly meet (1 mm apart) when the fingers are closed: a thin mug
#: wall is then squeezed before the fingers reach their closed position.
PAD_SIZE = (0.005, 0.02, 0.02)
PAD_CENTRE_F = (-0.0085, 0.031, 0.0)

_DRAKE_NS = "http://drake.mit.edu"
ET.register_namespace("drake", _DRAKE_NS)


def default_X_7B() -> RigidTransform:
    """Pose of the WSG ``body`` frame B in ``iiwa_link_7``: (0, 0, 0.09), rpy (90°, 0, 90°)."""
    return RigidTransform(RollPitchYaw(np.pi / 2, 0.0, np.pi / 2), [0.0, 0.0, 0.09])


@dataclasses.dataclass(frozen=True)
class ModelsResolution:
    """Where the robot models come from.

    Attributes:
        source: ``"env"``, ``"drake"`` or ``"primitive"``.
        drake_models_dir: the ``drake_models`` folder (None for ``"primitive"``).
    """

    source: str
    drake_models_dir: Path | None

    @property
    def iiwa_url(self) -> str:
        """``package://`` URL of the iiwa14 model for this source."""
        return PRIMITIVE_IIWA_URL if self.source == "primitive" else IIWA_URL

    @property
    def wsg_url(self) -> str:
        """``package://`` URL of the WSG model for this source."""
        return PRIMITIVE_WSG_URL if self.source == "primitive" else WSG_URL

    def wsg_file(self) -> Path:
        """Filesystem path of the WSG model for this source."""
        if self.drake_models_dir is None:
            return MODELS_DIR / "robots" / "wsg_50_primitive.sdf"
        return self.drake_models_dir / WSG_REL


_cache: dict[tuple[str | None, str | None], ModelsResolution] = {}
_warned_primitive = False


def reset_resolution_cache() -> None:
    """Forget the cached resolution and the once-per-process warning (for tests)."""
    global _warned_primitive
    _cache.clear()
    _warned_primitive = False


def _check_drake_models_dir(path: Path) -> list[str]:
    return [rel for rel in (IIWA_REL, WSG_REL) if not (path / rel).is_file()]


def _fetch_timeout_s() -> float:
    raw = os.environ.get(FETCH_TIMEOUT_ENV_VAR)
    if raw is None or raw.strip() == "":
        return DEFAULT_FETCH_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError as e:
        raise ValueError(f"{FETCH_TIMEOUT_ENV_VAR}={raw!r} is not a number of seconds") from e
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"{FETCH_TIMEOUT_ENV_VAR}={raw!r} must be a finite number >= 0")
    return value


def _try_drake_fetch(timeout_s: float) -> Path | None:
    """Ask Drake for ``drake_models`` in a child process, killed after ``timeout_s`` seconds."""
    if timeout_s <= 0:
        return None
    code = (
        "from pydrake.multibody.parsing import PackageMap\n"
        "print(PackageMap().GetPath('drake_models'))\n"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except (subprocess.TimeoutExpired, OSError) as e:
        _log.debug("drake_models fetch did not finish: %s", e)
        return None
    lines = out.stdout.strip().splitlines()
    if out.returncode != 0 or not lines:
        _log.debug("drake_models fetch failed: %s", out.stderr.strip()[-500:])
        return None
    path = Path(lines[-1].strip())
    return path if path.is_dir() and not _check_drake_models_dir(path) else None


def resolve_drake_models() -> ModelsResolution:
    """Resolve the robot model source (cached per process and per environment setting).

    Returns:
        The resolution; see the module docstring for the order.

    Raises:
        FileNotFoundError: ``MANIP_SYSTEM_DRAKE_MODELS`` is set but names a missing folder or one
            without the iiwa14 and WSG-50 model files; the message names the path.
    """
    global _warned_primitive
    env = os.environ.get(ENV_VAR)
    key = (env, os.environ.get(FETCH_TIMEOUT_ENV_VAR))
    if key in _cache:
        return _cache[key]
    if env is not None and env.strip() != "":
        path = Path(env).expanduser()
        if not path.is_dir():
            raise FileNotFoundError(f"{ENV_VAR}={env!r}: folder {str(path)!r} does not exist")
        missing = _check_drake_models_dir(path)
        if missing:
            raise FileNotFoundError(
                f"{ENV_VAR}={env!r}: folder {str(path)!r} is not a drake_models copy "
                f"(missing {', '.join(missing)})"
            )
        res = ModelsResolution("env", path.resolve())
    else:
        fetched = _try_drake_fetch(_fetch_timeout_s())
        if fetched is not None:
            res = ModelsResolution("drake", fetched)
        else:
            res = ModelsResolution("primitive", None)
            if not _warned_primitive:
                _warned_primitive = True
                _log.warning(
                    "drake_models unavailable (set %s to a local copy); using the primitive "
                    "iiwa14 and WSG models in %s",
                    ENV_VAR,
                    MODELS_DIR,
                )
    _cache[key] = res
    return res


def drake_models_source() -> str:
    """Return where the robot models come from: ``"env"``, ``"drake"`` or ``"primitive"``."""
    return resolve_drake_models().source


def configure_package_map(package_map: PackageMap) -> ModelsResolution:
    """Point ``drake_models`` at the resolved folder and add the ``manip_system`` package.

    Idempotent. In the primitive case ``drake_models`` is removed from the map, so that a stray
    ``package://drake_models`` URL fails at once instead of trying the network.

    Args:
        package_map: a parser's package map (modified in place).

    Returns:
        The resolution used.
    """
    res = resolve_drake_models()
    want = None if res.drake_models_dir is None else str(res.drake_models_dir)
    if package_map.Contains("drake_models"):
        package_map.Remove("drake_models")
    if want is not None:
        package_map.Add("drake_models", want)
    if package_map.Contains(PACKAGE_NAME):
        if Path(package_map.GetPath(PACKAGE_NAME)).resolve() == MODELS_DIR:
            return res
        package_map.Remove(PACKAGE_NAME)
    package_map.Add(PACKAGE_NAME, str(MODELS_DIR))
    return res


def make_parser(plant: MultibodyPlant) -> Parser:
    """Return a Parser for ``plant`` whose package map resolves ``drake_models`` and ``manip_system``.

    Args:
        plant: the plant to parse into (registered with a SceneGraph if geometry is wanted).

    Returns:
        The parser.
    """
    parser = Parser(plant)
    configure_package_map(parser.package_map())
    return parser


@dataclasses.dataclass(frozen=True)
class RobotModels:
    """The iiwa and WSG model instances added by :func:`add_iiwa_and_wsg`.

    Attributes:
        iiwa: iiwa14 model instance (7 revolute joints ``iiwa_joint_1..7``).
        wsg: WSG model instance (prismatic ``left_finger_sliding_joint``, ``right_finger_sliding_joint``).
        source: model source, see :func:`drake_models_source`.
        base_frame: iiwa base frame name (welded to the world at the origin).
        flange_frame: iiwa last link, where the gripper is welded.
        ee_frame: iiwa flange frame (``iiwa_link_ee``, z = 0.045 on link 7).
        wsg_body_frame: WSG body frame B.
        gripper_frame: the gripper frame G (``core.frames.X_BG`` in B), a frame of the WSG instance.
        X_7B: pose of B in ``iiwa_link_7``, 4x4.
    """

    iiwa: ModelInstanceIndex
    wsg: ModelInstanceIndex
    source: str
    base_frame: str = "iiwa_link_0"
    flange_frame: str = "iiwa_link_7"
    ee_frame: str = "iiwa_link_ee"
    wsg_body_frame: str = "body"
    gripper_frame: str = GRIPPER_FRAME
    X_7B: np.ndarray = dataclasses.field(
        default_factory=lambda: default_X_7B().GetAsMatrix4(), compare=False
    )


def _tag(name: str) -> str:
    return f"{{{_DRAKE_NS}}}{name}"


def _compliant_props(parent: ET.Element) -> None:
    props = ET.SubElement(parent, _tag("proximity_properties"))
    ET.SubElement(props, _tag("compliant_hydroelastic"))
    for name, value in (
        ("hydroelastic_modulus", PAD_HYDROELASTIC_MODULUS),
        ("hunt_crossley_dissipation", PAD_DISSIPATION),
        ("mu_static", PAD_FRICTION),
        ("mu_dynamic", PAD_FRICTION),
    ):
        ET.SubElement(props, _tag(name)).text = repr(float(value))


def wsg_sdf_with_pads(sdf_path: Path) -> str:
    """Return the WSG SDF text with compliant hydroelastic fingers and tip pads.

    Each finger's box collision becomes compliant hydroelastic, sphere collisions (point-contact
    probes) are removed and a ``pad`` box of :data:`PAD_SIZE` at :data:`PAD_CENTRE_F` is added.

    Args:
        sdf_path: a WSG SDF with links ``left_finger`` and ``right_finger``.

    Returns:
        SDF text (mesh URIs must be ``package://`` ones, as they are in both sources).
    """
    if not sdf_path.is_file():
        raise FileNotFoundError(f"WSG model file {str(sdf_path)!r} does not exist")
    root = ET.parse(sdf_path).getroot()
    found = set()
    for link in root.iter("link"):
        name = link.get("name")
        if name not in ("left_finger", "right_finger"):
            continue
        found.add(name)
        for col in list(link.findall("collision")):
            geom = col.find("geometry")
            if geom is not None and geom.find("sphere") is not None:
                link.remove(col)
            elif geom is not None and geom.find("box") is not None:
                for old in col.findall("surface") + col.findall(_tag("proximity_properties")):
                    col.remove(old)
                _compliant_props(col)
        pad = ET.SubElement(link, "collision", name=f"{name}_pad")
        ET.SubElement(pad, "pose").text = " ".join(repr(v) for v in (*PAD_CENTRE_F, 0, 0, 0))
        box = ET.SubElement(ET.SubElement(pad, "geometry"), "box")
        ET.SubElement(box, "size").text = " ".join(repr(v) for v in PAD_SIZE)
        _compliant_props(pad)
    if found != {"left_finger", "right_finger"}:
        raise ValueError(f"{str(sdf_path)!r} lacks finger links (found {sorted(found)})")
    return ET.tostring(root, encoding="unicode")


def _as_rigid_transform(X: RigidTransform | np.ndarray | None) -> RigidTransform:
    if X is None:
        return default_X_7B()
    if isinstance(X, RigidTransform):
        return X
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4):
        raise ValueError(f"X_7B must be a RigidTransform or a 4x4 matrix, got shape {X.shape}")
    return RigidTransform(X)


def add_iiwa_and_wsg(
    plant: MultibodyPlant,
    parser: Parser | None = None,
    *,
    X_7B: RigidTransform | np.ndarray | None = None,
    iiwa_name: str = "iiwa",
    wsg_name: str = "wsg",
) -> RobotModels:
    """Add the iiwa14 (welded to the world at the origin) and the WSG welded to ``iiwa_link_7``.

    Args:
        plant: an unfinalized plant (registered with a SceneGraph for geometry and contact).
        parser: a parser for ``plant``; None makes one with :func:`make_parser`. A given parser's
            package map is configured with :func:`configure_package_map`.
        X_7B: pose of the WSG body in ``iiwa_link_7``; None is :func:`default_X_7B`.
        iiwa_name: model instance name of the arm.
        wsg_name: model instance name of the gripper.

    Returns:
        The two model instances and frame names.
    """
    if parser is None:
        parser = make_parser(plant)
    res = configure_package_map(parser.package_map())
    X_7B_rt = _as_rigid_transform(X_7B)
    (iiwa,) = parser.AddModels(url=res.iiwa_url)
    plant.RenameModelInstance(iiwa, iiwa_name)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))
    (wsg,) = parser.AddModelsFromString(wsg_sdf_with_pads(res.wsg_file()), "sdf")
    plant.RenameModelInstance(wsg, wsg_name)
    body_frame = plant.GetFrameByName("body", wsg)
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa), body_frame, X_7B_rt)
    plant.AddFrame(FixedOffsetFrame(GRIPPER_FRAME, body_frame, RigidTransform(X_BG)))
    return RobotModels(iiwa=iiwa, wsg=wsg, source=res.source, X_7B=X_7B_rt.GetAsMatrix4())


@dataclasses.dataclass(frozen=True)
class ControllerRobot:
    """The 7-DoF controller plant's content added by :func:`add_controller_robot`.

    Attributes:
        iiwa: the iiwa model instance.
        gripper_body: name of the rigid body standing in for the welded WSG (its frame is B).
        gripper_frame: the gripper frame G (``core.frames.X_BG`` in B), in the iiwa instance.
        X_7B: pose of B in ``iiwa_link_7``, 4x4.
    """

    iiwa: ModelInstanceIndex
    gripper_body: str
    gripper_frame: str
    X_7B: np.ndarray = dataclasses.field(compare=False)


def wsg_spatial_inertia(opening: float = 0.0) -> SpatialInertia:
    """Composite spatial inertia of the WSG (body and fingers) about B's origin, expressed in B.

    Args:
        opening: finger separation beyond closed, in [0, 0.11] m (each finger moves half).

    Returns:
        The spatial inertia M_BBo_B.
    """
    if not 0.0 <= opening <= 0.11:
        raise ValueError(f"opening must be in [0, 0.11] m, got {opening}")
    tmp = MultibodyPlant(0.0)
    parser = make_parser(tmp)
    res = configure_package_map(parser.package_map())
    (wsg,) = parser.AddModels(url=res.wsg_url)
    tmp.WeldFrames(tmp.world_frame(), tmp.GetFrameByName("body", wsg))
    tmp.Finalize()
    ctx = tmp.CreateDefaultContext()
    tmp.GetJointByName("left_finger_sliding_joint").set_translation(ctx, -opening / 2)
    tmp.GetJointByName("right_finger_sliding_joint").set_translation(ctx, opening / 2)
    body = tmp.GetBodyByName("body", wsg)
    bodies = [tmp.get_body(i) for i in tmp.GetBodyIndices(wsg)]
    return tmp.CalcSpatialInertia(ctx, body.body_frame(), [b.index() for b in bodies])


def add_controller_robot(
    plant: MultibodyPlant,
    parser: Parser | None = None,
    *,
    X_7B: RigidTransform | np.ndarray | None = None,
    wsg_opening: float = 0.0,
) -> ControllerRobot:
    """Add the 7-DoF iiwa with a rigid stand-in for the WSG welded to link 7 (for control and IK).

    The stand-in body ``wsg_body`` carries the WSG's composite inertia (at ``wsg_opening``) and its
    body frame is the WSG body frame B; the frame ``gripper_G`` on it is G. It has no geometry.

    Args:
        plant: an unfinalized plant (with or without SceneGraph).
        parser: a parser for ``plant``; None makes one.
        X_7B: pose of B in ``iiwa_link_7``; None is :func:`default_X_7B`.
        wsg_opening: finger separation used for the inertia, metres.

    Returns:
        The iiwa instance and the stand-in body name.
    """
    if parser is None:
        parser = make_parser(plant)
    res = configure_package_map(parser.package_map())
    X_7B_rt = _as_rigid_transform(X_7B)
    (iiwa,) = parser.AddModels(url=res.iiwa_url)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))
    body = plant.AddRigidBody("wsg_body", iiwa, wsg_spatial_inertia(wsg_opening))
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa), body.body_frame(), X_7B_rt)
    plant.AddFrame(FixedOffsetFrame(GRIPPER_FRAME, body.body_frame(), RigidTransform(X_BG)))
    return ControllerRobot(
        iiwa=iiwa, gripper_body="wsg_body", gripper_frame=GRIPPER_FRAME, X_7B=X_7B_rt.GetAsMatrix4()
    )


def make_controller_plant(
    *, X_7B: RigidTransform | np.ndarray | None = None, wsg_opening: float = 0.0
) -> MultibodyPlant:
    """Return a finalized continuous-time 7-DoF plant from :func:`add_controller_robot`.

    Args:
        X_7B: pose of the WSG body in ``iiwa_link_7``; None is :func:`default_X_7B`.
        wsg_opening: finger separation used for the gripper inertia, metres.

    Returns:
        The finalized plant (7 positions, 7 velocities, 7 actuators).
    """
    plant = MultibodyPlant(0.0)
    add_controller_robot(plant, X_7B=X_7B, wsg_opening=wsg_opening)
    plant.Finalize()
    return plant
