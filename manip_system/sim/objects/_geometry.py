"""Primitive parts, rigid-body mass properties and SDF text for the procedural object families."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from xml.sax.saxutils import escape

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import CalcSpatialInertia, SpatialInertia

_KINDS = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
_NDIMS = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2, "ellipsoid": 3}


@dataclasses.dataclass(frozen=True)
class Part:
    """One primitive of an object's geometry, posed in the object frame O.

    Attributes:
        name: unique name inside the object (used for the SDF visual/collision names).
        kind: ``box`` (dims = x, y, z sizes), ``cylinder`` (radius, length along z),
            ``sphere`` (radius), ``capsule`` (radius, length of the cylindrical part along z) or
            ``ellipsoid`` (semi-axes a, b, c).
        dims: sizes in metres, see ``kind``.
        X_OP: pose of the part frame P in O, 4x4 (a read-only copy is stored).
        rgba: colour in [0, 1].
    """

    name: str
    kind: str
    dims: tuple[float, ...]
    X_OP: np.ndarray
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"Part.kind must be one of {_KINDS}, got {self.kind!r}")
        if len(self.dims) != _NDIMS[self.kind] or not all(
            np.isfinite(d) and d > 0 for d in self.dims
        ):
            raise ValueError(
                f"Part {self.name!r}: dims for {self.kind} must be {_NDIMS[self.kind]} positive "
                f"numbers, got {self.dims}"
            )
        X = np.array(self.X_OP, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"Part {self.name!r}: X_OP must be 4x4, got {X.shape}")
        X.setflags(write=False)
        object.__setattr__(self, "X_OP", X)

    def shape(self) -> Shape:
        """The Drake shape in its canonical frame P."""
        d = self.dims
        if self.kind == "box":
            return Box(*d)
        if self.kind == "cylinder":
            return Cylinder(d[0], d[1])
        if self.kind == "sphere":
            return Sphere(d[0])
        if self.kind == "capsule":
            return Capsule(d[0], d[1])
        return Ellipsoid(*d)

    def volume(self) -> float:
        """Volume in m³."""
        d = self.dims
        if self.kind == "box":
            return float(d[0] * d[1] * d[2])
        if self.kind == "cylinder":
            return float(np.pi * d[0] ** 2 * d[1])
        if self.kind == "sphere":
            return float(4.0 / 3.0 * np.pi * d[0] ** 3)
        if self.kind == "capsule":
            return float(np.pi * d[0] ** 2 * d[1] + 4.0 / 3.0 * np.pi * d[0] ** 3)
        return float(4.0 / 3.0 * np.pi * d[0] * d[1] * d[2])


def pose(
    xyz: Sequence[float] = (0.0, 0.0, 0.0), rpy: Sequence[float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Return a 4x4 pose from a translation and roll-pitch-yaw angles (radians)."""
    return RigidTransform(RollPitchYaw(*rpy), np.asarray(xyz, dtype=float)).GetAsMatrix4()


def frame_from_axes(origin: Sequence[float], x: Sequence[float], z: Sequence[float]) -> np.ndarray:
    """Return the 4x4 pose whose x and z axes are ``x`` and ``z`` (orthonormalised), y = z × x."""
    z = np.asarray(z, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x, dtype=float)
    x = x - np.dot(x, z) * z
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError(f"frame_from_axes: x {x} is parallel to z {z}")
    x = x / n
    X = np.eye(4)
    X[:3, 0], X[:3, 1], X[:3, 2] = x, np.cross(z, x), z
    X[:3, 3] = origin
    return X


def segment_pose(p0: Sequence[float], p1: Sequence[float]) -> tuple[np.ndarray, float]:
    """Pose with +z along p0→p1 and origin at the midpoint, and the segment length."""
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    if length <= 0:
        raise ValueError("segment_pose: zero-length segment")
    z = d / length
    R = RotationMatrix.MakeFromOneVector(z, 2)
    return RigidTransform(R, (p0 + p1) / 2).GetAsMatrix4(), length


def mass_element(shape: Shape, X_OP: np.ndarray, *, scale: float = 1.0) -> SpatialInertia:
    """Spatial inertia about O, expressed in O, of a solid ``shape`` posed at ``X_OP``.

    Args:
        shape: the solid in its frame P.
        X_OP: pose of P in O, 4x4.
        scale: density relative to the object's base density (1 = unit density).

    Returns:
        M_OOo_O of the solid at density ``scale``.
    """
    return _move(CalcSpatialInertia(shape, scale), X_OP)


def half_ellipsoid_element(
    a: float, b: float, c: float, X_OP: np.ndarray, *, scale: float = 1.0
) -> SpatialInertia:
    """Like :func:`mass_element` for the half (z >= 0 in P) of an ellipsoid with semi-axes a, b, c.

    By symmetry the half has half the mass, the same unit inertia about P's origin and its centre
    of mass at z = 3c/8.
    """
    full = CalcSpatialInertia(Ellipsoid(a, b, c), scale)
    half = SpatialInertia(
        full.get_mass() / 2.0, np.array([0.0, 0.0, 3.0 * c / 8.0]), full.get_unit_inertia()
    )
    return _move(half, X_OP)


def _move(M_PPo_P: SpatialInertia, X_OP: np.ndarray) -> SpatialInertia:
    X = RigidTransform(np.asarray(X_OP, dtype=float))
    return M_PPo_P.ReExpress(X.rotation()).Shift(-X.translation())


def total_inertia(elements: Sequence[SpatialInertia], mass: float) -> SpatialInertia:
    """Sum ``elements`` and rescale to total ``mass`` (a uniform scaling of density).

    Returns:
        M_OOo_O with mass ``mass``.
    """
    if not elements:
        raise ValueError("total_inertia: no mass elements")
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"total_inertia: mass must be > 0, got {mass}")
    M = SpatialInertia.Zero()
    for e in elements:
        M += e
    if M.get_mass() <= 0:
        raise ValueError("total_inertia: zero volume")
    return SpatialInertia(mass, M.get_com(), M.get_unit_inertia())


@dataclasses.dataclass(frozen=True)
class ContactSpec:
    """Contact properties written into every collision of a procedural object.

    Attributes:
        model: ``"compliant"`` (compliant hydroelastic, default: resting and grasp contacts are
            hydroelastic against any rigid or compliant partner), ``"rigid"`` (rigid hydroelastic)
            or ``"point"`` (no hydroelastic properties: point contact only).
        friction: static and dynamic Coulomb friction.
        hydroelastic_modulus: Pa, for ``"compliant"``.
        dissipation: Hunt–Crossley dissipation, s/m.
        resolution_hint: mesh resolution for curved shapes in hydroelastic models, metres.
    """

    model: str = "compliant"
    friction: float = 1.0
    hydroelastic_modulus: float = 1.0e7
    dissipation: float = 1.0
    resolution_hint: float = 0.01

    def __post_init__(self) -> None:
        if self.model not in ("compliant", "rigid", "point"):
            raise ValueError(f"ContactSpec.model must be compliant|rigid|point, got {self.model!r}")
        for name in ("friction", "hydroelastic_modulus", "resolution_hint"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ContactSpec.{name} must be > 0, got {v}")
        if not (np.isfinite(self.dissipation) and self.dissipation >= 0):
            raise ValueError(f"ContactSpec.dissipation must be >= 0, got {self.dissipation}")

    def sdf(self, kind: str | None) -> str:
        """The ``<drake:proximity_properties>`` element for a part of ``kind`` (None: a mesh)."""
        lines = []
        if self.model != "point":
            lines.append(f"<drake:{self.model}_hydroelastic/>")
            if self.model == "compliant":
                lines.append(
                    f"<drake:hydroelastic_modulus>{self.hydroelastic_modulus!r}</drake:hydroelastic_modulus>"
                )
            if kind != "box":
                lines.append(
                    f"<drake:mesh_resolution_hint>{self.resolution_hint!r}</drake:mesh_resolution_hint>"
                )
        lines.append(
            f"<drake:hunt_crossley_dissipation>{self.dissipation!r}</drake:hunt_crossley_dissipation>"
        )
        lines.append(f"<drake:mu_static>{self.friction!r}</drake:mu_static>")
        lines.append(f"<drake:mu_dynamic>{self.friction!r}</drake:mu_dynamic>")
        return "<drake:proximity_properties>" + "".join(lines) + "</drake:proximity_properties>"


def _fmt(v: Sequence[float]) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _pose_text(X: np.ndarray) -> str:
    rt = RigidTransform(np.asarray(X, dtype=float))
    rpy = RollPitchYaw(rt.rotation()).vector()
    return f"<pose>{_fmt(rt.translation())} {_fmt(rpy)}</pose>"


def _geometry_text(part: Part) -> str:
    d = part.dims
    if part.kind == "box":
        return f"<box><size>{_fmt(d)}</size></box>"
    if part.kind == "cylinder":
        return f"<cylinder><radius>{d[0]:.9g}</radius><length>{d[1]:.9g}</length></cylinder>"
    if part.kind == "sphere":
        return f"<sphere><radius>{d[0]:.9g}</radius></sphere>"
    if part.kind == "capsule":
        return f"<capsule><radius>{d[0]:.9g}</radius><length>{d[1]:.9g}</length></capsule>"
    return f"<ellipsoid><radii>{_fmt(d)}</radii></ellipsoid>"


def object_sdf(
    model_name: str,
    link_name: str,
    parts: Sequence[Part],
    M_OOo_O: SpatialInertia,
    contact: ContactSpec,
    frames: dict[str, np.ndarray] | None = None,
) -> str:
    """SDF text of a one-link object: visual and collision per part, inertia, named frames.

    Args:
        model_name: SDF model name (the plant's model instance name).
        link_name: the link whose frame is the object frame O.
        parts: primitives posed in O.
        M_OOo_O: mass properties about O, expressed in O.
        contact: proximity properties of every collision.
        frames: extra named frames, 4x4 poses in O (attached to the link).

    Returns:
        SDF 1.9 text.
    """
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise ValueError(f"object_sdf: duplicate part names in {names}")
    com = M_OOo_O.get_com()
    I_cm = M_OOo_O.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
    out = [
        '<?xml version="1.0"?>',
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        f'<model name="{escape(model_name)}">',
        f'<link name="{escape(link_name)}">',
        "<inertial>",
        f"<pose>{_fmt(com)} 0 0 0</pose>",
        f"<mass>{M_OOo_O.get_mass():.9g}</mass>",
        "<inertia>"
        f"<ixx>{I_cm[0, 0]:.9g}</ixx><ixy>{I_cm[0, 1]:.9g}</ixy><ixz>{I_cm[0, 2]:.9g}</ixz>"
        f"<iyy>{I_cm[1, 1]:.9g}</iyy><iyz>{I_cm[1, 2]:.9g}</iyz><izz>{I_cm[2, 2]:.9g}</izz>"
        "</inertia>",
        "</inertial>",
    ]
    for p in parts:
        geom = _geometry_text(p)
        out.append(
            f'<visual name="{escape(p.name)}">{_pose_text(p.X_OP)}<geometry>{geom}</geometry>'
            f"<material><diffuse>{_fmt(p.rgba)}</diffuse></material></visual>"
        )
        out.append(
            f'<collision name="{escape(p.name)}">{_pose_text(p.X_OP)}<geometry>{geom}</geometry>'
            f"{contact.sdf(p.kind)}</collision>"
        )
    out.append("</link>")
    link = escape(link_name)
    for name, X in (frames or {}).items():
        pose_text = _pose_text(X).replace("<pose>", f'<pose relative_to="{link}">')
        out.append(f'<frame name="{escape(name)}" attached_to="{link}">{pose_text}</frame>')
    out += ["</model>", "</sdf>"]
    return "\n".join(out) + "\n"
