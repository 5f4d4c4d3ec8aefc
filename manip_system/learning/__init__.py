"""SE(3) maths, IGSO(3), diffusion, equivariant networks and the score model (torch, e3nn; never pydrake).

Public API of the score model (fixed): :class:`PointCloud`, :class:`ScoreModel`,
:class:`ScoreModelConfig`, :class:`SceneEncoding`.
"""

from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.score_model import SceneEncoding, ScoreModel, ScoreModelConfig

__all__ = ["PointCloud", "ScoreModel", "ScoreModelConfig", "SceneEncoding"]
