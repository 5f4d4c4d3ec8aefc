"""Objects given as model files: any SDF/URDF (or MJCF/DMD) Drake parses, or a mesh (.obj, .gltf, .vtk).

A mesh becomes a one-link SDF whose frame O is the mesh's own frame, with visual and collision
geometry from the mesh and mass properties from its closed volume (uniform density).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydrake.geometry import Mesh
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import CalcSpatialInertia, ModelInstanceIndex, SpatialInertia

from manip_system.sim.objects._geometry import ContactSpec
from manip_system.sim.objects._params import coerce_rgba

MODEL_SUFFIXES = (".sdf", ".urdf", ".xml", ".dmd.yaml")
MESH_SUFFIXES = (".obj", ".gltf", ".glb", ".vtk")
#: Density used for a mesh when no mass is given [kg/m³].
DEFAULT_MESH_DENSITY = 500.0


def resolve_model_path(path: str) -> Path:
    """Resolve a filesystem path or ``package://`` URL; raise FileNotFoundError naming it."""
    if path.startswith(("package://", "file://")):
        from manip_system.sim.models import configure_package_map

        pm = PackageMap()
        configure_package_map(pm)
        try:
            resolved = Path(pm.ResolveUrl(path))
        except RuntimeError as e:
            raise FileNotFoundError(f"model file {path!r} cannot be resolved: {e}") from e
    else:
        resolved = Path(path).expanduser()
    if not resolved.is_file():
        raise FileNotFoundError(f"model file {path!r} does not exist (looked at {str(resolved)!r})")
    return resolved.resolve()


@dataclasses.dataclass(frozen=True)
class ModelFileObject:
    """A task object from a model file.

    Attributes:
        path: filesystem path or ``package://`` URL of an SDF/URDF/MJCF/DMD model or a mesh.
        mass: meshes only: total mass [kg]; None uses :data:`DEFAULT_MESH_DENSITY`.
        scale: meshes only: uniform scale of the mesh.
        rgba: meshes only: colour (None keeps the mesh's own material).
        contact: meshes only: proximity properties. The default ``"rigid"`` keeps a non-convex
            mesh exact in hydroelastic contact; ``"compliant"`` uses its convex hull.
    """

    path: str
    mass: float | None = None
    scale: float = 1.0
    rgba: tuple[float, float, float, float] | None = None
    contact: ContactSpec = dataclasses.field(default_factory=lambda: ContactSpec(model="rigid"))

    FAMILY: ClassVar[str] = "model_file"

    def __post_init__(self) -> None:
        p = resolve_model_path(str(self.path))
        name = p.name.lower()
        if not name.endswith(MODEL_SUFFIXES + MESH_SUFFIXES):
            raise ValueError(
                f"model file {self.path!r}: unsupported type (expected one of "
                f"{MODEL_SUFFIXES + MESH_SUFFIXES})"
            )
        if self.mass is not None and not (np.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"ModelFileObject.mass must be > 0, got {self.mass}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"ModelFileObject.scale must be > 0, got {self.scale}")
        if self.rgba is not None:
            coerce_rgba(self)

    @property
    def resolved_path(self) -> Path:
        """The model's file on disk."""
        return resolve_model_path(str(self.path))

    @property
    def is_mesh(self) -> bool:
        """Whether the file is a mesh (wrapped in a generated SDF) rather than a model."""
        return self.resolved_path.name.lower().endswith(MESH_SUFFIXES)

    def params(self) -> dict[str, Any]:
        """JSON-ready description."""
        return {
            "family": self.FAMILY,
            "path": str(self.path),
            "mass": self.mass,
            "scale": self.scale,
            "rgba": None if self.rgba is None else list(self.rgba),
        }

    def mesh_spatial_inertia(self) -> SpatialInertia:
        """Meshes only: M_OOo_O from the mesh's volume at uniform density."""
        try:
            unit = CalcSpatialInertia(Mesh(str(self.resolved_path), self.scale), 1.0)
        except (ValueError, RuntimeError) as e:
            raise ValueError(f"mesh {self.path!r}: no valid mass properties ({e})") from e
        mass = self.mass if self.mass is not None else DEFAULT_MESH_DENSITY * unit.get_mass()
        return SpatialInertia(mass, unit.get_com(), unit.get_unit_inertia())

    def mesh_sdf(self, model_name: str = "object") -> str:
        """Meshes only: the generated one-link SDF (link ``body``)."""
        M = self.mesh_spatial_inertia()
        com = M.get_com()
        I = M.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
        uri = self.resolved_path.as_uri()
        s = f"{self.scale:.9g}"
        mesh = f"<mesh><uri>{uri}</uri><scale>{s} {s} {s}</scale></mesh>"
        material = (
            ""
            if self.rgba is None
            else "<material><diffuse>"
            + " ".join(f"{c:.4g}" for c in self.rgba)
            + "</diffuse></material>"
        )
        return (
            '<?xml version="1.0"?>\n<sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
            f'<model name="{model_name}"><link name="body"><inertial>'
            f"<pose>{com[0]:.9g} {com[1]:.9g} {com[2]:.9g} 0 0 0</pose><mass>{M.get_mass():.9g}</mass>"
            f"<inertia><ixx>{I[0, 0]:.9g}</ixx><ixy>{I[0, 1]:.9g}</ixy><ixz>{I[0, 2]:.9g}</ixz>"
            f"<iyy>{I[1, 1]:.9g}</iyy><iyz>{I[1, 2]:.9g}</iyz><izz>{I[2, 2]:.9g}</izz></inertia>"
            f'</inertial><visual name="visual"><geometry>{mesh}</geometry>{material}</visual>'
            f'<collision name="collision"><geometry>{mesh}</geometry>{self.contact.sdf(None)}'
            "</collision></link></model></sdf>\n"
        )

    def add_to_plant(
        self, plant: MultibodyPlant, model_name: str | None = None, *, parser: Parser | None = None
    ) -> ModelInstanceIndex:
        """Parse the file into ``plant``.

        Args:
            plant: an unfinalized plant.
            model_name: name of the new model instance (None keeps the file's model name, or
                ``"object"`` for a mesh).
            parser: parser to use (None makes one with the project's package map).

        Returns:
            The model instance (the file must hold exactly one model).
        """
        if self.is_mesh:
            p = parser or Parser(plant)
            (inst,) = p.AddModelsFromString(self.mesh_sdf(model_name or "object"), "sdf")
            return inst
        if parser is None:
            from manip_system.sim.models import make_parser

            parser = make_parser(plant)
        if model_name is not None:
            parser = _prefixed_parser(plant, model_name, parser.package_map())
        instances = parser.AddModels(file_name=str(self.resolved_path))
        if len(instances) != 1:
            raise ValueError(
                f"model file {self.path!r} holds {len(instances)} models; exactly one is expected"
            )
        if model_name is not None:
            plant.RenameModelInstance(instances[0], model_name)
        return instances[0]


def _prefixed_parser(plant: MultibodyPlant, prefix: str, package_map: PackageMap) -> Parser:
    """A parser with a model-name prefix (so one file can be added twice) and a copy of the map."""
    from manip_system.sim.models import configure_package_map

    configure_package_map(package_map)  # never copy a remote entry (GetPath would fetch it)
    parser = Parser(plant, prefix)
    pm = parser.package_map()
    for name in package_map.GetPackageNames():
        if pm.Contains(name):
            pm.Remove(name)
        pm.Add(name, package_map.GetPath(name))
    return parser
