"""The tiny score-model configuration the training and pose-model tests share (fast on a CPU)."""

from manip_system.learning.score_model import ScoreModelConfig

TINY = ScoreModelConfig(
    channels=4,
    descriptor_channels=4,
    grasp_channels=4,
    head_channels=4,
    scale_points=(48, 16, 8),
    grasp_points=8,
)
