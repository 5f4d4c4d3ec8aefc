"""Small shared types and conventions (numpy only): point clouds, frames, configuration loading."""

from manip_system.core.config import ConfigError, load_dataclass, to_dict
from manip_system.core.frames import X_BG, X_GB, gripper_frame_doc
from manip_system.core.types import PointCloud, PoseProposals

__all__ = [
    "ConfigError",
    "PointCloud",
    "PoseProposals",
    "X_BG",
    "X_GB",
    "gripper_frame_doc",
    "load_dataclass",
    "to_dict",
]
