"""The gripper frame G: the one frame whose pose X_WG the learned model outputs and the planner reaches.

G is rigidly attached to the WSG-50 ``body`` link (frame B):

- origin: between the finger pads, 0.105 m along B's +y axis (B's +y points from the wrist
  towards the fingertips);
- +z_G: the approach axis, equal to +y_B (from the gripper into the object);
- +x_G: the closing direction, equal to +x_B (the fingers slide along it);
- +y_G = z_G × x_G = -z_B.

So ``X_BG = (RollPitchYaw(-π/2, 0, 0), [0, 0.105, 0])``. A grasp of an object whose surface point p
should sit between the pads is ``X_WG`` with origin p and z_G pointing along the approach.
Numpy only: Drake code wraps these in ``RigidTransform``.
"""

from __future__ import annotations

import numpy as np

#: Distance from the WSG body origin to the pad centre along the body's +y axis [m].
FINGERTIP_OFFSET = 0.105


def _make_X_BG() -> np.ndarray:
    X = np.eye(4)
    # Columns are G's axes expressed in B.
    X[:3, 0] = (1.0, 0.0, 0.0)
    X[:3, 1] = (0.0, 0.0, -1.0)
    X[:3, 2] = (0.0, 1.0, 0.0)
    X[:3, 3] = (0.0, FINGERTIP_OFFSET, 0.0)
    return X


#: Pose of the gripper frame G in the WSG body frame B, 4x4.
X_BG: np.ndarray = _make_X_BG()
X_BG.setflags(write=False)

#: Inverse of :data:`X_BG`.
X_GB: np.ndarray = np.linalg.inv(X_BG)
X_GB.setflags(write=False)


def gripper_frame_doc() -> str:
    """Return the one-paragraph definition of G (for Meshcat labels and reports)."""
    return (__doc__ or "").strip().split("\n\n")[1]
