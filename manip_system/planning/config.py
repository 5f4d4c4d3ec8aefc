"""Planner configuration: one frozen dataclass, loadable from YAML with ``core.config.load_dataclass``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the IK, collision checks, key poses and timing of pick-and-place plans.

    Attributes:
        pregrasp_offset: distance [m] the pre-grasp backs off from the grasp along -z_G.
        lift_height: the lift pose is the grasp raised by this much along world +z [m].
        preplace_offset: distance [m] of the pre-place pose from the place pose (see place_approach).
        place_approach: "world_z": pre-place is the place pose raised along world +z;
            "gripper_z": it is backed off along -z_G like the pre-grasp.
        retreat_offset: after release, the gripper backs off this much along -z_G [m].
        position_tolerance: IK half-width of the position box per axis [m].
        orientation_tolerance: IK bound on the rotation angle to the target [rad].
        min_distance: IK and path clearance to fixtures and between robot links [m].
        cloud_margin: clearance [m] required between robot spheres and scene-cloud points.
        cloud_voxel: voxel size [m] the scene cloud is downsampled to for checking.
        num_seeds: IK attempts per key pose (the current configuration first, then fixed seeds).
        ik_major_iterations: SNOPT's major iteration limit for one IK solve. Feasible solves here
            converge in well under 100; with SNOPT's default (1000) a place pose the arm cannot
            take without touching a fixture ran the minimum-distance solve to that limit, 2.6 s
            a solve, and one learned mug episode spent 473 s planning to reject 10 candidates.
        ik_distance_major_iterations: the same limit for the re-solves with the minimum-distance
            constraint, made when every answer of the plain solve touches a fixture or the robot
            itself. In 19 learned episodes (11 mug, 8 bottle) none of their 1278 re-solves
            succeeded, and at 100 they took 141 s, 0.11 s each; a re-solve that succeeds within
            the limit returns exactly what it would at 100 (SNOPT stops at the same iterate).
        check_resolution: largest end-effector motion [m] between collision-checked configurations.
        speed_fraction: fraction of the velocity limits used by the time parameterisation
            (acceleration limits are scaled by its square). 0.4 keeps the station's gripper tracking
            error under 1 cm (its controller has no acceleration feedforward; 0.5 gave 10.2 mm).
        grasp_width_open: WSG finger separation [m] commanded when open.
        grasp_width_closed: WSG separation [m] commanded when closing on an object.
        grip_force: WSG force limit [N] while closing.
        gripper_dwell: time [s] the arm holds still while the gripper opens or closes.
        held_object_radius: radius [m] of the spheres that model a held object from its points.
        lift_contact_zone: the held object is not checked while the gripper is within this distance [m]
            of the grasp pose (the object still touches its support).
        place_contact_zone: nor within this distance [m] of the place pose on the final placing motion
            (the object meets its target there).
        use_trajopt: when straight segments and via poses are blocked, try one curved path from
            Drake's KinematicTrajectoryOptimization (fixtures only in the optimisation; then checked).
        try_flipped_place: when a place pose fails, try it turned 180° about z_G (the WSG's fingers
            are interchangeable, so it is the same grasp). The held object turns with the gripper,
            so it is the same release only for an object symmetric about z_G (a bottle held by its
            cap), not for a mug held by its rim.
        candidate_budget: wall-clock seconds one search over ranked candidates may spend; once
            spent, the remaining candidates are rejected as ``time_budget`` untried (the first is
            always tried). 0 (the default) disables it. Before ``ik_major_iterations`` capped the
            IK solves, learned mug episodes spent up to 1221 s planning, and a 120 s budget turned
            learned mug default from 9/10 to 7/10; with the cap, the same ten episodes planned in at
            most 39 s (median 6 s) without a budget. A budget bounds an episode's wall time but
            costs successes and makes outcomes depend on the machine's load.
        grasp_centering: pick candidates are moved along y_G to the middle of the scene points
            between the finger pads, by at most this much [m] (:mod:`~manip_system.planning.centering`,
            :meth:`Planner.center_grasps`); 0 disables it.
        release_width: finger separation [m] a place opens to (0, the default: ``grasp_width_open``).
        grasp_tip_backoff: pick candidates whose fingertips would close on a part wider than the rest of
            what lies between the pads (a bottle's shoulder under its cap) are backed off along -z_G by
            at most this much [m] (:func:`~manip_system.planning.centering.back_off_tips`,
            :meth:`Planner.back_off_grasps`); 0 (the default) disables it.
        place_lead_in: with a given placing direction (``Planner.plan_place(approach_W=...)``), the
            transport first tries to reach the pre-place along that direction, from this much [m]
            further back, before the usual transit straight to it (0, the default: the usual transit
            only). Traced, a learned mug (default seed 512) reached its pre-place 10 cm back along
            the peg from the side, and its handle caught the peg's tip on the way.
        seed: seed of the random IK seeds.
    """

    pregrasp_offset: float = 0.10
    lift_height: float = 0.10
    preplace_offset: float = 0.10
    place_approach: Literal["world_z", "gripper_z"] = "world_z"
    retreat_offset: float = 0.10
    position_tolerance: float = 2e-4
    orientation_tolerance: float = 0.002
    min_distance: float = 0.005
    cloud_margin: float = 0.005
    cloud_voxel: float = 0.01
    num_seeds: int = 4
    ik_major_iterations: int = 100
    ik_distance_major_iterations: int = 20
    check_resolution: float = 0.01
    speed_fraction: float = 0.4
    grasp_width_open: float = 0.107
    grasp_width_closed: float = 0.0
    grip_force: float = 40.0
    gripper_dwell: float = 0.5
    held_object_radius: float = 0.01
    lift_contact_zone: float = 0.03
    place_contact_zone: float = 0.105
    use_trajopt: bool = True
    try_flipped_place: bool = True
    candidate_budget: float = 0.0
    grasp_centering: float = 0.02
    grasp_tip_backoff: float = 0.0
    release_width: float = 0.0
    place_lead_in: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        positive = (
            "position_tolerance", "orientation_tolerance", "cloud_voxel", "check_resolution",
            "grasp_width_open", "grip_force", "held_object_radius",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PlannerConfig.{name} must be > 0, got {getattr(self, name)}")
        non_negative = (
            "pregrasp_offset", "lift_height", "preplace_offset", "retreat_offset", "min_distance",
            "cloud_margin", "grasp_width_closed", "gripper_dwell", "lift_contact_zone", "place_contact_zone",
            "candidate_budget", "grasp_centering", "grasp_tip_backoff", "release_width", "place_lead_in",
        )
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise ValueError(f"PlannerConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.speed_fraction <= 1.0:
            raise ValueError(f"PlannerConfig.speed_fraction must be in (0, 1], got {self.speed_fraction}")
        if self.num_seeds < 1:
            raise ValueError(f"PlannerConfig.num_seeds must be >= 1, got {self.num_seeds}")
        for name in ("ik_major_iterations", "ik_distance_major_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"PlannerConfig.{name} must be an integer >= 1, got {value!r}")
        if self.place_approach not in ("world_z", "gripper_z"):
            raise ValueError(f"PlannerConfig.place_approach must be 'world_z' or 'gripper_z', got {self.place_approach!r}")
        if self.release_width > 0.11:
            raise ValueError(f"PlannerConfig.release_width must be at most the WSG's 0.11 m, got {self.release_width}")
        if self.grasp_width_closed >= self.grasp_width_open:
            raise ValueError("PlannerConfig.grasp_width_closed must be smaller than grasp_width_open")
        if self.check_resolution > 0.05:
            raise ValueError(f"PlannerConfig.check_resolution must be <= 0.05 m, got {self.check_resolution}")
