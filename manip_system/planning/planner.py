"""Pick and place planning from target gripper poses, and the candidate filter.

Pick: transit (current -> pre-grasp), approach (pre-grasp -> grasp), close, lift. Place: transport
(current -> pre-place), place (pre-place -> place), open, retreat. Each key pose is an IK solve
(:mod:`ik`), each motion a straight joint-space segment checked at ``config.check_resolution`` of
gripper motion (:mod:`paths`); a blocked transit is retried through raised via poses. Motions are
timed with toppra (:mod:`timing`) after all checks pass.

Scene-cloud handling: points on fixtures (already modelled) and on the robot are dropped. For a pick,
points between the open fingers at the grasp (the *grasp corridor*) are the object: they are not
obstacles for the approach, and the object's cluster grown from them is attached to the gripper for
the lift. Near a contact (grasp or place pose) the held object is not checked, since it touches its
support there (``config.lift_contact_zone``); on the final placing motion it is not checked within
``config.place_contact_zone`` of the place pose (by default the whole motion from the pre-place):
there the object is meant to meet its target (a handle threading onto a peg), the place pose itself
comes from the proposer, and the sphere model of the object is too coarse for such clearances. The
robot and gripper are checked everywhere.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from manip_system.planning.centering import PadRegion, back_off_tips, center_along_pads
from manip_system.planning.collision import CollisionModel, ObstacleCloud, points_in_box
from manip_system.planning.ik import IkResult, IkSolver, RejectReason
from manip_system.planning.limits import JointLimits, iiwa14_limits
from manip_system.planning.paths import PathCheck, check_path, optimize_path
from manip_system.planning.plans import (
    FilterResult,
    GripperAction,
    KeyPose,
    Plan,
    PlanSegment,
    Rejection,
)
from manip_system.planning.poses import (
    pick_key_poses,
    place_key_poses,
    translate_in_G,
    translate_in_W,
    validate_pose,
    validate_poses,
)
from manip_system.planning.timing import TimingError, time_parameterize

#: Via-pose heights [m] above the higher end tried when a transit is blocked.
DETOUR_HEIGHTS = (0.15, 0.30)


def _as_q(q: np.ndarray, name: str = "q_current") -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be a finite [7] vector of joint angles, got {q!r}")
    return q


def place_pose_rejection(rejection: Rejection) -> bool:
    """Whether ``rejection`` (of :meth:`Planner.plan_place`) is at the place pose itself (no IK
    solution, joint limits, collisions there), so that another approach direction cannot help."""
    return rejection.where == "place" and rejection.reason in (
        RejectReason.UNREACHABLE, RejectReason.JOINT_LIMIT, RejectReason.COLLISION)


class Planner:
    """Plans picks and places for the iiwa + WSG of a :class:`CollisionModel`.

    Args:
        model: collision model of the plant (fixtures, robot spheres, held object).
        limits: joint limits for timing (default: iiwa 14 facts).
    """

    def __init__(self, model: CollisionModel, limits: JointLimits | None = None):
        self.model = model
        self.config = model.config
        self.limits = limits or iiwa14_limits()
        self.ik = IkSolver(model)
        self._corridors: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._pads: dict[float, PadRegion] = {}

    def corridor(self, width: float) -> tuple[np.ndarray, np.ndarray]:
        """The grasp corridor at finger separation ``width``: (``[4, 4]`` X_G-box, ``[3]`` half extents [m]).

        It spans the space between the finger spheres (x_G), from the palm spheres to 2 cm past the
        fingertips (z_G), and +-6 cm along y_G.
        """
        key = round(float(width), 6)
        if key not in self._corridors:
            c, r, names = self.model.gripper_spheres_G(width)
            fingers = np.array([n != "body" for n in names])
            palm = ~fingers
            half_x = float(np.min(np.abs(c[fingers, 0]) - r[fingers]))
            z_lo = float(np.max(c[palm, 2] + r[palm]))
            z_hi = float(np.max(c[fingers, 2] + r[fingers])) + 0.02
            X = np.eye(4)
            X[2, 3] = 0.5 * (z_hi + z_lo)
            self._corridors[key] = (X, np.array([max(half_x, 1e-3), 0.06, 0.5 * (z_hi - z_lo)]))
        return self._corridors[key]

    def pad_region(self, width: float) -> PadRegion:
        """Where, in G, the points the pads close on lie at finger separation ``width``: between the
        finger spheres along x_G, the last 4 cm of the fingers along z_G."""
        key = round(float(width), 6)
        if key not in self._pads:
            c, r, names = self.model.gripper_spheres_G(width)
            fingers = np.array([n != "body" for n in names])
            z_tip = float(np.max(c[fingers, 2] + r[fingers]))
            half_x = float(self.corridor(width)[1][0])
            self._pads[key] = PadRegion(half_x=half_x, z_range=(z_tip - 0.04, z_tip))
        return self._pads[key]

    def center_grasps(self, X_WG: np.ndarray, xyz_W: np.ndarray, width: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Grasps ``X_WG [K, 4, 4]`` moved along y_G to the middle of the points of ``xyz_W`` (the
        full-resolution scene cloud) between the pads (:func:`center_along_pads`, at most
        ``config.grasp_centering``): ``(X_WG [K, 4, 4], shifts [K] m)``; unchanged when it is 0."""
        return self._refine_grasps(X_WG, xyz_W, width, self.config.grasp_centering,
                                   lambda X, region, limit: center_along_pads(X, xyz_W, region, max_shift=limit))

    def centering_residuals(self, X_WG: np.ndarray, xyz_W: np.ndarray, width: float | None = None) -> np.ndarray:
        """``[K]`` how far [m] along y_G the grasps ``X_WG`` still lie from the middle of the points of
        ``xyz_W`` between their pads: the shift :func:`center_along_pads` would make without a bound
        (about 0 for a grasp :meth:`center_grasps` centred within its bound; 0 with no points)."""
        return self._refine_grasps(X_WG, xyz_W, width, np.inf,
                                   lambda X, region, limit: center_along_pads(X, xyz_W, region, max_shift=limit))[1]

    def back_off_grasps(self, X_WG: np.ndarray, xyz_W: np.ndarray, width: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Grasps ``X_WG [K, 4, 4]`` backed off along -z_G where their fingertips would close on a part
        wider than the rest between the pads (:func:`back_off_tips`, at most
        ``config.grasp_tip_backoff``): ``(X_WG [K, 4, 4], distances [K] m)``; unchanged when it is 0."""
        return self._refine_grasps(X_WG, xyz_W, width, self.config.grasp_tip_backoff,
                                   lambda X, region, limit: back_off_tips(X, xyz_W, region, max_back=limit))

    def _refine_grasps(self, X_WG, xyz_W, width, limit: float, refine) -> tuple[np.ndarray, np.ndarray]:
        """``refine(X [4, 4], pad region, limit) -> (X, distance)`` applied to each grasp (none when
        ``limit`` is 0 or the cloud is empty): ``(X_WG [K, 4, 4], distances [K])``."""
        X_WG = validate_poses(X_WG, "X_WG")
        if limit <= 0 or xyz_W is None or len(xyz_W) == 0:
            return X_WG, np.zeros(len(X_WG))
        region = self.pad_region(self.config.grasp_width_open if width is None else _as_width(width))
        out = [refine(X, region, limit) for X in X_WG]
        return np.stack([X for X, _ in out]), np.array([d for _, d in out])

    # -- scene cloud ------------------------------------------------------------------------
    def obstacle_cloud(self, xyz_W: np.ndarray | None, q_current: np.ndarray) -> ObstacleCloud | None:
        """The scene cloud as obstacles: voxel-downsampled, minus fixture and robot (or held) points.

        Args:
            xyz_W: ``[N, 3]`` scene points in W [m], or None for no cloud.
            q_current: ``[7]`` arm configuration when the cloud was taken [rad].
        """
        if xyz_W is None:
            return None
        cloud = ObstacleCloud(xyz_W, self.config.cloud_voxel)
        if len(cloud) == 0:
            return cloud
        drop = self.model.fixture_points_mask(cloud.xyz, self.config.cloud_voxel)
        drop |= self.model.robot_points_mask(cloud.xyz, q_current, pad=self.config.cloud_voxel)
        return _subset(cloud, ~drop)

    def grasp_corridor_mask(self, xyz_W: np.ndarray, X_WG: np.ndarray, width: float | None = None) -> np.ndarray:
        """``[N]`` bool: points between the fingers (separation ``width``, default open) at pose ``X_WG``."""
        X_GC, half = self.corridor(self.config.grasp_width_open if width is None else width)
        return points_in_box(xyz_W, X_WG @ X_GC, half)

    def object_cluster(self, cloud: ObstacleCloud, X_WG: np.ndarray, width: float | None = None) -> np.ndarray:
        """``[N]`` bool: the cloud points connected (within 1.5 voxels) to those in the grasp corridor."""
        mask = self.grasp_corridor_mask(cloud.xyz, X_WG, width)
        if not mask.any() or cloud.tree is None:
            return mask
        frontier = np.flatnonzero(mask)
        while len(frontier):
            nbrs = cloud.tree.query_ball_point(cloud.xyz[frontier], 1.5 * cloud.voxel)
            new = np.unique(np.concatenate([np.asarray(n, dtype=int) for n in nbrs]))
            new = new[~mask[new]]
            mask[new] = True
            frontier = new
        return mask

    # -- building blocks -------------------------------------------------------------------
    def _ik(self, name: str, X_WG: np.ndarray, q_nominal: np.ndarray, cloud, **kw) -> IkResult | Rejection:
        res = self.ik.solve(X_WG, q_nominal, cloud=cloud, **kw)
        if res.success:
            return res
        return Rejection(res.reason, name, res.detail, res.collision)

    def _segment_check(self, name: str, waypoints: np.ndarray, cloud, **kw) -> PathCheck | Rejection:
        chk = check_path(self.model, waypoints, cloud=cloud, resolution=self.config.check_resolution, **kw)
        if chk.free:
            return chk
        return Rejection(RejectReason.PATH_BLOCKED, name, chk.collision.describe(), chk.collision)

    def _transit(self, name: str, q_a: np.ndarray, q_b: np.ndarray, cloud, goal_vias: tuple = (),
                 **kw) -> list | Rejection:
        """Free joint waypoint lists from q_a to q_b: straight if possible, else via raised poses, else
        via the poses ``goal_vias`` ([4, 4] X_WG, e.g. further back along a placing motion), else one
        curved path from KinematicTrajectoryOptimization (``config.use_trajopt``)."""
        first = self._segment_check(name, np.stack([q_a, q_b]), cloud, **kw)
        if isinstance(first, PathCheck):
            return [(np.stack([q_a, q_b]), first)]
        held = kw.get("check_held", True)
        X_a, X_b = self.model.X_WG(q_a), self.model.X_WG(q_b)
        z_top = max(X_a[2, 3], X_b[2, 3])

        def solve(X: np.ndarray, q_nom: np.ndarray) -> np.ndarray | None:
            r = self.ik.solve(X, q_nom, cloud=cloud, check_held=held)
            return r.q if r.success else None

        def legs_of(chain: list) -> list | None:
            legs = []
            for qa, qb in zip(chain[:-1], chain[1:]):
                chk = self._segment_check(name, np.stack([qa, qb]), cloud, **kw)
                if isinstance(chk, Rejection):
                    return None
                legs.append((np.stack([qa, qb]), chk))
            return legs

        raised_a = {}
        for h in DETOUR_HEIGHTS:
            raised_a[h] = solve(translate_in_W(X_a, (0.0, 0.0, z_top + h - X_a[2, 3])), q_a)
            via_b = solve(translate_in_W(X_b, (0.0, 0.0, z_top + h - X_b[2, 3])), q_b)
            if raised_a[h] is None or via_b is None:
                continue
            legs = legs_of([q_a, raised_a[h], via_b, q_b])
            if legs:
                return legs
        for X_v in goal_vias:
            via = solve(X_v, q_b)
            if via is None:
                continue
            low = raised_a.get(DETOUR_HEIGHTS[0]) if DETOUR_HEIGHTS else None
            for chain in ([q_a, via, q_b], [q_a, low, via, q_b]):
                if any(q is None for q in chain):
                    continue
                legs = legs_of(chain)
                if legs:
                    return legs
        if self.config.use_trajopt:
            wp = optimize_path(self.model, q_a, q_b, width=kw.get("width"),
                               q_guess_mid=raised_a.get(DETOUR_HEIGHTS[0]) if DETOUR_HEIGHTS else None)
            if wp is not None:
                chk = self._segment_check(name, wp, cloud, **kw)
                if isinstance(chk, PathCheck):
                    return [(wp, chk)]
        return first

    def _assemble(self, stage: str, keys: list[KeyPose], legs: list, actions: list, held: np.ndarray,
                  info: dict) -> Plan | Rejection:
        """Time every leg; ``legs`` holds (name, waypoints, check, dwell_after) tuples."""
        t, segments = 0.0, []
        gripper = [GripperAction(0.0, actions[0][1], actions[0][2])]
        t_timing = time.perf_counter()
        for name, wp, chk, dwell in legs:
            try:
                path = time_parameterize(wp, self.limits, self.config.speed_fraction)
            except TimingError as e:
                return Rejection(RejectReason.TIMING_FAILED, name, str(e))
            segments.append(PlanSegment(name, t, path, chk))
            t += path.duration
            for after, width, force in actions[1:]:
                if after == name:
                    gripper.append(GripperAction(t, width, force))
            t += dwell
        info["timing_seconds"] = time.perf_counter() - t_timing
        return Plan(stage, tuple(keys), tuple(segments), tuple(gripper), t, held, info)

    # -- pick ------------------------------------------------------------------------------
    def plan_pick(
        self,
        X_WG: np.ndarray,
        q_current: np.ndarray,
        *,
        cloud_xyz_W: np.ndarray | None = None,
        object_xyz_W: np.ndarray | None = None,
        cloud: ObstacleCloud | None = None,
        opening: float | None = None,
    ) -> Plan | Rejection:
        """Plan transit, approach, grasp (close) and lift for the grasp pose ``X_WG``.

        Args:
            X_WG: ``[4, 4]`` grasp pose of G in W.
            q_current: ``[7]`` current arm configuration [rad] (the arm is assumed at rest).
            cloud_xyz_W: ``[N, 3]`` observed scene points in W [m] (None: fixtures only).
            object_xyz_W: ``[M, 3]`` the object's points, if segmented; default: the cluster grown from
                the points in the grasp corridor.
            cloud: a prepared :meth:`obstacle_cloud` (overrides ``cloud_xyz_W``; reuse it across candidates).
            opening: finger separation [m] for the approach (default ``config.grasp_width_open``); e.g. a
                mug rim grasp needs a narrow one so that the inner finger fits inside the mug.

        Returns:
            A :class:`Plan` (``held_object_xyz_G`` set to the object's points in G) or a typed
            :class:`Rejection`.

        Raises:
            ValueError: NaN/non-rigid pose, bad ``q_current``, or an object already attached.
        """
        t0 = time.perf_counter()
        X_WG = validate_pose(X_WG)
        q0 = _as_q(q_current)
        if self.model.holding:
            raise ValueError("plan_pick: an object is attached to the gripper; detach it first")
        cfg = self.config
        if cloud is None:
            cloud = self.obstacle_cloud(cloud_xyz_W, q0)
        X = pick_key_poses(X_WG, cfg)
        open_w = _as_width(cfg.grasp_width_open if opening is None else opening)
        # Approach and grasp ignore the points between the fingers (the object itself).
        if cloud is not None and len(cloud):
            corridor = self.grasp_corridor_mask(cloud.xyz, X["grasp"], open_w)
            approach_cloud = _subset(cloud, ~corridor)
            if object_xyz_W is None:
                obj_mask = self.object_cluster(cloud, X["grasp"], open_w)
                obj_W = cloud.xyz[obj_mask]
            else:
                obj_W = np.asarray(object_xyz_W, dtype=np.float64)
                obj_mask = np.zeros(len(cloud), bool)
                if len(obj_W):
                    d, _ = cKDTree(obj_W).query(cloud.xyz, distance_upper_bound=cloud.voxel)
                    obj_mask = np.isfinite(d)
            lift_cloud = _subset(cloud, ~(obj_mask | corridor))
        else:
            approach_cloud = lift_cloud = cloud
            obj_W = np.zeros((0, 3)) if object_xyz_W is None else np.asarray(object_xyz_W, dtype=np.float64)
        # Quick reject: the gripper alone at the grasp, against the cloud.
        hit = self._gripper_hits_cloud(X["grasp"], approach_cloud, open_w)
        if hit is not None:
            return Rejection(RejectReason.COLLISION, "grasp", f"gripper at the grasp pose hits the scene cloud "
                             f"({hit})")
        keys = []
        grasp = self._ik("grasp", X["grasp"], q0, approach_cloud, width=open_w)
        if isinstance(grasp, Rejection):
            return grasp
        pre = self._ik("pregrasp", X["pregrasp"], grasp.q, approach_cloud, width=open_w)
        if isinstance(pre, Rejection):
            return pre
        X_GW = np.linalg.inv(X["grasp"])
        obj_G = obj_W @ X_GW[:3, :3].T + X_GW[:3, 3] if len(obj_W) else np.zeros((0, 3))
        if len(obj_G):
            self.model.attach_object(obj_G)
        try:
            lift = self._ik("lift", X["lift"], grasp.q, lift_cloud, width=open_w, check_held=False)
            if isinstance(lift, Rejection):
                return lift
            keys = [KeyPose("pregrasp", X["pregrasp"], pre.q), KeyPose("grasp", X["grasp"], grasp.q),
                    KeyPose("lift", X["lift"], lift.q)]
            transit = self._transit("transit", q0, pre.q, cloud if cloud is None else approach_cloud,
                                    width=open_w, check_held=False)
            if isinstance(transit, Rejection):
                return transit
            approach = self._segment_check("approach", np.stack([pre.q, grasp.q]), approach_cloud, width=open_w,
                                           check_held=False)
            if isinstance(approach, Rejection):
                return approach
            lift_chk = self._segment_check("lift", np.stack([grasp.q, lift.q]), lift_cloud, width=open_w,
                                           held_free_near=X["grasp"][:3, 3], held_free_radius=cfg.lift_contact_zone)
            if isinstance(lift_chk, Rejection):
                return lift_chk
        finally:
            self.model.detach_object()
        legs = [("transit", wp, chk, 0.0) for wp, chk in transit]
        legs += [("approach", np.stack([pre.q, grasp.q]), approach, cfg.gripper_dwell),
                 ("lift", np.stack([grasp.q, lift.q]), lift_chk, 0.0)]
        actions = [(None, open_w, cfg.grip_force), ("approach", cfg.grasp_width_closed, cfg.grip_force)]
        info = {"planning_seconds": time.perf_counter() - t0, "num_transit_legs": len(transit)}
        return self._assemble("pick", keys, legs, actions, obj_G, info)

    # -- place -----------------------------------------------------------------------------
    def plan_place(
        self,
        X_WG: np.ndarray,
        q_current: np.ndarray,
        *,
        held_object_xyz_G: np.ndarray | None = None,
        cloud_xyz_W: np.ndarray | None = None,
        cloud: ObstacleCloud | None = None,
        opening: float | None = None,
        approach_W: np.ndarray | None = None,
        preplace_offset: float | None = None,
    ) -> Plan | Rejection:
        """Plan transport, place, release (open) and retreat for the place pose ``X_WG`` of G.

        Args:
            X_WG: ``[4, 4]`` gripper pose at which the object is released.
            q_current: ``[7]`` current arm configuration [rad], holding the object.
            held_object_xyz_G: ``[N, 3]`` held object points in G (e.g. ``pick_plan.held_object_xyz_G``);
                None: no object model is checked.
            cloud_xyz_W: ``[N, 3]`` observed scene points in W (points on the robot and held object are
                dropped using ``q_current``).
            cloud: a prepared obstacle cloud (overrides ``cloud_xyz_W``).
            opening: finger separation [m] at release (default ``config.release_width``, else
                ``config.grasp_width_open``); the fingers
                are checked at this width throughout (conservative while closed on the object).
            approach_W: ``[3]`` world direction of the final placing motion (e.g. along a peg); the
                pre-place pose is ``preplace_offset`` back along it. None: ``config.place_approach``.
            preplace_offset: distance [m] of the pre-place pose back along ``approach_W`` (default
                ``config.preplace_offset``).

        Returns:
            A :class:`Plan` or a typed :class:`Rejection`. When the pose fails and
            ``config.try_flipped_place`` is set, the same grasp turned 180° about z_G is tried (the plan's
            key poses then refer to the turned pose and ``info["flipped"]`` is True).

        Raises:
            ValueError: a bad pose, ``approach_W`` or ``preplace_offset``.
        """
        X_WG = validate_pose(X_WG)
        if preplace_offset is not None and not (np.isfinite(preplace_offset) and preplace_offset > 0):
            raise ValueError(f"preplace_offset must be > 0 [m], got {preplace_offset!r}")
        kw = dict(held_object_xyz_G=held_object_xyz_G, cloud_xyz_W=cloud_xyz_W, cloud=cloud, opening=opening,
                  approach_W=approach_W, preplace_offset=preplace_offset)
        first = self._plan_place_once(X_WG, q_current, **kw)
        if isinstance(first, Plan) or not self.config.try_flipped_place:
            return first
        # The WSG is symmetric about z_G: the same physical grasp, turned 180°, may be reachable.
        F = np.diag([-1.0, -1.0, 1.0, 1.0])
        if held_object_xyz_G is not None and len(held_object_xyz_G):
            kw["held_object_xyz_G"] = np.asarray(held_object_xyz_G, dtype=np.float64) @ F[:3, :3]
        second = self._plan_place_once(X_WG @ F, q_current, **kw)
        if isinstance(second, Plan):
            second.info["flipped"] = True
            return second
        # Report a failure that depends on the approach if either pose has one, so that a
        # rejection at the place pose itself means no approach direction can help.
        return second if place_pose_rejection(first) and not place_pose_rejection(second) else first

    def _plan_place_once(
        self,
        X_WG: np.ndarray,
        q_current: np.ndarray,
        *,
        held_object_xyz_G: np.ndarray | None,
        cloud_xyz_W: np.ndarray | None,
        cloud: ObstacleCloud | None,
        opening: float | None,
        approach_W: np.ndarray | None,
        preplace_offset: float | None = None,
    ) -> Plan | Rejection:
        t0 = time.perf_counter()
        X_WG = validate_pose(X_WG)
        q0 = _as_q(q_current)
        cfg = self.config
        if held_object_xyz_G is not None and len(held_object_xyz_G):
            self.model.attach_object(held_object_xyz_G)
        try:
            if cloud is None:
                cloud = self.obstacle_cloud(cloud_xyz_W, q0)
            X = place_key_poses(X_WG, cfg)
            if approach_W is not None:
                u = np.asarray(approach_W, dtype=np.float64).reshape(-1)
                if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
                    raise ValueError(f"approach_W must be a finite non-zero [3] vector, got {approach_W!r}")
                offset = cfg.preplace_offset if preplace_offset is None else preplace_offset
                X["preplace"] = translate_in_W(X["place"], -offset * u / np.linalg.norm(u))
            w = _as_width(opening if opening is not None else cfg.release_width or cfg.grasp_width_open)
            hit = self._gripper_hits_cloud(X["place"], cloud, w)
            if hit is not None:
                return Rejection(RejectReason.COLLISION, "place",
                                 f"gripper at the place pose hits the scene cloud ({hit})")
            place = self._ik("place", X["place"], q0, cloud, width=w, check_held=False)
            if isinstance(place, Rejection):
                return place
            pre = self._ik("preplace", X["preplace"], place.q, cloud, width=w)
            if isinstance(pre, Rejection):
                return pre
            u = X["place"][:3, 3] - X["preplace"][:3, 3]
            further = [translate_in_W(X["preplace"], -k * u) for k in (1.0, 2.0)]
            transport = None
            if approach_W is not None and cfg.place_lead_in > 0:
                transport = self._lead_in(q0, pre.q, X["preplace"], u, cloud, w)
            if transport is None:
                transport = self._transit("transport", q0, pre.q, cloud, goal_vias=tuple(further), width=w)
            if isinstance(transport, Rejection):
                return transport
            down = self._segment_check("place", np.stack([pre.q, place.q]), cloud, width=w,
                                       held_free_near=X["place"][:3, 3], held_free_radius=cfg.place_contact_zone)
            if isinstance(down, Rejection):
                return down
        finally:
            self.model.detach_object()
        # Retreat: back off along -z_G; if that is unreachable or blocked, straight up, then back along
        # the placing motion, each at the full and at half the distance.
        d = cfg.retreat_offset
        options = [X["retreat"], translate_in_W(X["place"], (0.0, 0.0, d))]
        options.append(X["preplace"] if approach_W is not None else translate_in_G(X["place"], -0.5 * d))
        options += [translate_in_W(X["place"], (0.0, 0.0, 0.5 * d))]
        first = None
        for X_r in options:
            retreat = self._ik("retreat", X_r, place.q, cloud, width=w)
            if isinstance(retreat, Rejection):
                first = first or retreat
                continue
            back = self._segment_check("retreat", np.stack([place.q, retreat.q]), cloud, width=w)
            if isinstance(back, Rejection):
                first = first or back
                continue
            X["retreat"] = X_r
            break
        else:
            return first
        keys = [KeyPose("preplace", X["preplace"], pre.q), KeyPose("place", X["place"], place.q),
                KeyPose("retreat", X["retreat"], retreat.q)]
        legs = [("transport", wp, chk, 0.0) for wp, chk in transport]
        legs += [("place", np.stack([pre.q, place.q]), down, cfg.gripper_dwell),
                 ("retreat", np.stack([place.q, retreat.q]), back, 0.0)]
        actions = [(None, cfg.grasp_width_closed, cfg.grip_force), ("place", w, cfg.grip_force)]
        info = {"planning_seconds": time.perf_counter() - t0, "num_transit_legs": len(transport)}
        return self._assemble("place", keys, legs, actions, np.zeros((0, 3)), info)

    def _lead_in(self, q0: np.ndarray, q_pre: np.ndarray, X_pre: np.ndarray, u: np.ndarray, cloud,
                 width: float) -> list | None:
        """Transport legs ending ``config.place_lead_in`` back along ``u`` (the placing motion) from
        the pre-place ``X_pre`` and then along it to ``q_pre``, or None when that pose has no IK
        solution or its legs collide."""
        X_lead = translate_in_W(X_pre, -self.config.place_lead_in * u / np.linalg.norm(u))
        lead = self._ik("transport", X_lead, q_pre, cloud, width=width)
        if isinstance(lead, Rejection):
            return None
        last = self._segment_check("transport", np.stack([lead.q, q_pre]), cloud, width=width)
        if isinstance(last, Rejection):
            return None
        legs = self._transit("transport", q0, lead.q, cloud, width=width)
        return None if isinstance(legs, Rejection) else legs + [(np.stack([lead.q, q_pre]), last)]

    def held_inside_fixtures(self, X_WG: np.ndarray, approach_W: np.ndarray, held_xyz_G: np.ndarray,
                             step: float = 0.005, preplace_offset: float | None = None) -> int:
        """The most points of a held object's cloud inside a fixture at any pose of the final
        placing motion to ``X_WG``: the gripper translated from ``preplace_offset`` (default
        ``config.preplace_offset``) back along ``approach_W`` to ``X_WG``, every ``step`` metres.

        Unlike the planner's own held-object check (spheres of ``held_object_radius``, off within
        ``place_contact_zone`` of the place pose), this one tests the points themselves against
        the fixtures' exact shapes, so a handle threaded on a peg with a centimetre to spare passes
        while one whose bar runs into the peg does not.

        Args:
            X_WG: ``[4, 4]`` release pose; approach_W: ``[3]`` direction of the placing motion.
            held_xyz_G: ``[N, 3]`` points of the held object in G (e.g. the inspected grasp cloud).
        """
        X_WG = validate_pose(X_WG)
        held = np.asarray(held_xyz_G, dtype=np.float64).reshape(-1, 3)
        u = np.asarray(approach_W, dtype=np.float64).reshape(3)
        if len(held) == 0 or not len(self.model.fixture_distance) or np.linalg.norm(u) < 1e-9:
            return 0
        u = u / np.linalg.norm(u)
        p_W = held @ X_WG[:3, :3].T + X_WG[:3, 3]
        offset = self.config.preplace_offset if preplace_offset is None else float(preplace_offset)
        n = int(np.ceil(offset / step)) + 1
        return max(int(np.sum(self.model.fixture_distance(p_W - s * u) < 0.0))
                   for s in np.linspace(0.0, offset, n))

    # -- candidates ------------------------------------------------------------------------
    def filter_candidates(
        self,
        candidates: np.ndarray,
        q_current: np.ndarray,
        *,
        stage: str = "pick",
        cloud_xyz_W: np.ndarray | None = None,
        held_object_xyz_G: np.ndarray | None = None,
        opening: float | None = None,
        approach_W: np.ndarray | None = None,
        order: np.ndarray | None = None,
    ) -> FilterResult:
        """Return the first candidate (in rank order, or ``order``) with a complete collision-free plan.

        Args:
            candidates: ``[K, 4, 4]`` ranked X_WG (best first), or a ``PoseProposals``.
            q_current: ``[7]`` current arm configuration [rad].
            stage: "pick" or "place".
            cloud_xyz_W: ``[N, 3]`` scene cloud in W.
            held_object_xyz_G: for "place", the held object's points in G.
            opening: finger separation [m] for the approach (pick) or the release (place).
            approach_W: for "place", the world direction of the final placing motion.
            order: indices of ``candidates`` in the order to try them (a permutation; default rank
                order); the result's index and the rejections' indices stay positions in ``candidates``.

        Returns:
            A :class:`FilterResult` with a typed :class:`Rejection` for every rejected candidate.

        Raises:
            ValueError: an empty candidate list, a NaN/non-rigid candidate, a bad stage or q_current.
        """
        t0 = time.perf_counter()
        X_all = validate_poses(getattr(candidates, "X_WG", candidates), "candidates")
        q0 = _as_q(q_current)
        if stage not in ("pick", "place"):
            raise ValueError(f"stage must be 'pick' or 'place', got {stage!r}")
        if stage == "place" and held_object_xyz_G is not None and len(held_object_xyz_G):
            self.model.attach_object(held_object_xyz_G)
        cloud = self.obstacle_cloud(cloud_xyz_W, q0)
        self.model.detach_object()
        if order is None:
            order = np.arange(len(X_all))
        order = [int(i) for i in np.asarray(order).reshape(-1)]
        if sorted(order) != list(range(len(X_all))):
            raise ValueError(f"order must be a permutation of the {len(X_all)} candidates' indices, got {order}")
        rejections = []
        for k, i in enumerate(order):
            X = X_all[i]
            if k > 0 and self.budget_spent(t0):
                rejections.extend(self.budget_rejections(order[k:], t0))
                break
            if stage == "pick":
                out = self.plan_pick(X, q0, cloud=cloud, opening=opening)
            else:
                out = self.plan_place(X, q0, cloud=cloud, held_object_xyz_G=held_object_xyz_G, opening=opening,
                                      approach_W=approach_W)
            if isinstance(out, Plan):
                return FilterResult(out, i, tuple(rejections), time.perf_counter() - t0)
            rejections.append(Rejection(out.reason, out.where, out.detail, out.collision, i))
        return FilterResult(None, -1, tuple(rejections), time.perf_counter() - t0)

    def budget_spent(self, t0: float) -> bool:
        """True when a candidate search started at ``time.perf_counter() == t0`` has used up
        :attr:`PlannerConfig.candidate_budget`."""
        budget = self.config.candidate_budget
        return budget > 0 and time.perf_counter() - t0 > budget

    def budget_rejections(self, indices, t0: float) -> list[Rejection]:
        """``time_budget`` rejections of the untried candidates ``indices``."""
        detail = (f"not tried: {time.perf_counter() - t0:.0f} s spent on earlier candidates "
                  f"(candidate_budget {self.config.candidate_budget:g} s)")
        return [Rejection(RejectReason.TIME_BUDGET, "search", detail, None, int(i)) for i in indices]

    def _gripper_hits_cloud(self, X_WG: np.ndarray, cloud: ObstacleCloud | None, width: float) -> str | None:
        if cloud is None or cloud.tree is None:
            return None
        if getattr(self, "_gripper_G", None) is None or self._gripper_G[0] != width:
            self._gripper_G = (width, *self.model.gripper_spheres_G(width))
        _, c_G, r, names = self._gripper_G
        c_W = c_G @ X_WG[:3, :3].T + X_WG[:3, 3]
        d, _ = cloud.tree.query(c_W, distance_upper_bound=r.max() + self.config.cloud_margin)
        gap = d - r - self.config.cloud_margin
        i = int(np.argmin(gap))
        return f"{names[i]} vs scene_cloud, {1000 * (d[i] - r[i]):.1f} mm" if gap[i] < 0 else None


def _as_width(width: float) -> float:
    w = float(width)
    if not 0.0 < w <= 0.11:
        raise ValueError(f"opening must be a finger separation in (0, 0.11] m, got {width}")
    return w


def _subset(cloud: ObstacleCloud, keep: np.ndarray) -> ObstacleCloud:
    out = ObstacleCloud.__new__(ObstacleCloud)
    out.voxel, out.xyz = cloud.voxel, cloud.xyz[keep]
    out.tree = cKDTree(out.xyz) if len(out.xyz) else None
    return out
