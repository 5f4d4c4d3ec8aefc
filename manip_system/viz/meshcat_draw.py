"""Meshcat drawing helpers: clouds, frame triads, ranked candidate poses, and HTML recordings.

Meshcat binds to localhost (Drake's default); nothing is served elsewhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatParams, Rgba
from pydrake.math import RigidTransform, RotationMatrix

from manip_system.core.types import PointCloud
from manip_system.sim.conversions import cloud_to_drake, to_rigid_transform


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost (``port`` None picks a free one); its URL is ``web_url()``."""
    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = port
    return Meshcat(params)


def draw_cloud(meshcat: Meshcat, path: str, cloud: PointCloud, point_size: float = 0.004) -> None:
    """Draw a coloured cloud (expressed in W) at ``path``."""
    meshcat.SetObject(path, cloud_to_drake(cloud), point_size)


def draw_triad(
    meshcat: Meshcat,
    path: str,
    X_WF: np.ndarray,
    *,
    length: float = 0.05,
    radius: float = 0.002,
    opacity: float = 1.0,
) -> None:
    """Draw frame F as red/green/blue cylinders along its x/y/z axes."""
    meshcat.SetTransform(path, to_rigid_transform(X_WF))
    axes = (
        ("x", RotationMatrix.MakeYRotation(np.pi / 2), [length / 2, 0, 0], Rgba(1, 0, 0, opacity)),
        ("y", RotationMatrix.MakeXRotation(np.pi / 2), [0, length / 2, 0], Rgba(0, 1, 0, opacity)),
        ("z", RotationMatrix(), [0, 0, length / 2], Rgba(0, 0, 1, opacity)),
    )
    for name, R, p, rgba in axes:
        meshcat.SetObject(f"{path}/{name}", Cylinder(radius, length), rgba)
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(R, p))


def draw_ranked_poses(meshcat: Meshcat, path: str, X_WG: np.ndarray, *, length: float = 0.03) -> None:
    """Draw candidate gripper frames, best (index 0) opaque and large, later ones fainter and smaller."""
    meshcat.Delete(path)
    k = len(X_WG)
    for i, X in enumerate(X_WG):
        fade = 1.0 - 0.7 * i / max(k - 1, 1)
        draw_triad(meshcat, f"{path}/{i:03d}", X, length=length * (0.6 + 0.4 * fade), opacity=fade)


def save_recording(meshcat: Meshcat, path: str | Path) -> Path:
    """Write Meshcat's current scene (with a published recording, if any) as a standalone HTML file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
