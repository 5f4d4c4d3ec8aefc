"""Physical success criteria of an episode, read off the simulated plant (no learning involved).

pick: the object is lifted and stays where it was grasped relative to the gripper;
place (mug): the mug rests on the hanger, touching it and not the table;
place (bottle): the bottle stands within a tilt bound of upright, on the tray, inside its rim.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import QueryObject, SceneGraphInspector
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from manip_system.sim.conversions import to_matrix


@dataclass(frozen=True)
class Check:
    """The outcome of one criterion: ``ok``, a short human-readable ``reason`` and the measured values."""

    ok: bool
    reason: str
    values: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.ok


def base_body_pose(plant: MultibodyPlant, plant_context, instance: ModelInstanceIndex) -> np.ndarray:
    """X_WO of the first body of a model instance (objects have one body), 4x4."""
    body = plant.get_body(plant.GetBodyIndices(instance)[0])
    return to_matrix(plant.EvalBodyPoseInWorld(plant_context, body))


def _body_of(plant: MultibodyPlant, inspector: SceneGraphInspector, geometry_id):
    return plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))


def touching_models(
    plant: MultibodyPlant, query: QueryObject, instance: ModelInstanceIndex, distance: float = 0.002
) -> set[str]:
    """Names of the model instances (and "world" for the table) within ``distance`` of ``instance``."""
    inspector = query.inspector()
    out = set()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(distance):
        a = _body_of(plant, inspector, pair.id_A)
        b = _body_of(plant, inspector, pair.id_B)
        if a.model_instance() == instance and b.model_instance() != instance:
            out.add(plant.GetModelInstanceName(b.model_instance()))
        elif b.model_instance() == instance and a.model_instance() != instance:
            out.add(plant.GetModelInstanceName(a.model_instance()))
    return {"world" if n == "WorldModelInstance" else n for n in out}


def lifted_and_held(
    X_WO_start: np.ndarray,
    X_WO_now: np.ndarray,
    X_GO_grasp: np.ndarray,
    X_GO_now: np.ndarray,
    *,
    min_lift: float,
    max_slip: float = 0.01,
    held_s: float | None = None,
    min_hold: float = 0.0,
) -> Check:
    """Pick criterion: the object rose ``min_lift`` and moved < ``max_slip`` relative to G over a
    hold of ``held_s`` seconds (when given) of at least ``min_hold``."""
    lift = float(X_WO_now[2, 3] - X_WO_start[2, 3])
    slip = float(np.linalg.norm(X_GO_now[:3, 3] - X_GO_grasp[:3, 3]))
    values = {"lift_m": lift, "slip_m": slip}
    if held_s is not None:
        values["held_s"] = round(float(held_s), 3)
    if lift < min_lift:
        return Check(False, f"object lifted {lift * 100:.1f} cm < {min_lift * 100:.0f} cm", values)
    if slip > max_slip:
        return Check(False, f"object slipped {slip * 100:.1f} cm in the gripper", values)
    if held_s is not None and held_s < min_hold:
        return Check(False, f"object held {held_s:.2f} s < {min_hold:.1f} s", values)
    return Check(True, f"lifted {lift * 100:.1f} cm, slip {slip * 1000:.1f} mm", values)


def mug_hangs(
    plant: MultibodyPlant, plant_context, query: QueryObject, mug: ModelInstanceIndex, hanger_name: str
) -> Check:
    """Mug place criterion: the mug touches the hanger, not the table, and is not falling."""
    contacts = touching_models(plant, query, mug)
    speed = float(np.linalg.norm(plant.GetVelocities(plant_context, mug)[3:]))
    values = {"touching": sorted(contacts), "speed_m_s": speed}
    if hanger_name not in contacts:
        return Check(False, f"mug does not touch the hanger (touches {sorted(contacts) or 'nothing'})", values)
    if "world" in contacts:
        return Check(False, "mug touches the table", values)
    # A mug may still swing on the peg; one faster than this is falling off or bouncing.
    if speed > 0.3:
        return Check(False, f"mug moving at {speed:.2f} m/s", values)
    return Check(True, "mug hangs on the peg", values)


def bottle_upright_on_tray(
    X_WO: np.ndarray,
    X_WT: np.ndarray,
    tray_half_extent: tuple[float, float],
    *,
    max_tilt_deg: float = 15.0,
    max_height_above: float = 0.03,
) -> Check:
    """Bottle place criterion: tilt from upright below ``max_tilt_deg``, base inside the tray.

    Args:
        X_WO: bottle pose (its frame origin at the bottom centre, +z along the bottle axis).
        X_WT: tray surface frame (origin on the plate's top face, +z up).
        tray_half_extent: inner half sizes (x, y) of the tray in its frame [m].
    """
    tilt = float(np.degrees(np.arccos(np.clip(X_WO[2, 2], -1.0, 1.0))))
    p_TO = np.linalg.solve(X_WT, np.append(X_WO[:3, 3], 1.0))[:3]
    values = {"tilt_deg": tilt, "p_TO": [float(v) for v in p_TO]}
    if tilt > max_tilt_deg:
        return Check(False, f"bottle tilted {tilt:.0f} deg from upright", values)
    if abs(p_TO[0]) > tray_half_extent[0] or abs(p_TO[1]) > tray_half_extent[1]:
        return Check(False, f"bottle base outside the tray at ({p_TO[0]:.3f}, {p_TO[1]:.3f}) m", values)
    if p_TO[2] > max_height_above or p_TO[2] < -0.01:
        return Check(False, f"bottle base {p_TO[2] * 100:.1f} cm from the tray surface", values)
    return Check(True, f"upright within {tilt:.1f} deg on the tray", values)
