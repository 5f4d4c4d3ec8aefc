"""Collision checking of iiwa + WSG configurations against known fixtures, the observed scene cloud and
the robot itself, with a held object attachable to the gripper.

Two checks run per configuration:

- **Drake geometry** (fixtures and robot self-collision): signed distances from SceneGraph in a private
  context of the caller's diagram. In that context the collision filters exclude every geometry that is
  neither robot nor fixture (movable objects are seen through the cloud instead) and all pairs inside
  the gripper. This is the same geometry that the IK's minimum-distance constraint sees.
- **Scene cloud** (observed obstacles): the robot's proximity shapes are covered by spheres, generated
  once from the plant's geometry; per configuration the sphere centres are posed by forward kinematics
  and tested against a KD-tree of the voxel-downsampled cloud (a nearest-neighbour query per sphere,
  about a hundred spheres, so tens of microseconds rather than a distance query per point).

A held object is a set of spheres fixed to the WSG body; they are tested against the cloud and, by
point-distance queries, against fixtures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    CollisionFilterDeclaration,
    Convex,
    Cylinder,
    Ellipsoid,
    GeometrySet,
    HalfSpace,
    Mesh,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram
from scipy.spatial import cKDTree

from manip_system.core.frames import X_BG
from manip_system.planning.config import PlannerConfig


@dataclass(frozen=True)
class Collision:
    """One detected collision.

    Attributes:
        kind: "fixture" (robot vs known fixture), "self" (robot vs robot), "cloud" (robot vs scene
            cloud), "held_fixture" / "held_cloud" / "held_self" (held object vs fixture / cloud / arm
            links 0-5).
        body: the robot body (or "held_object") involved.
        other: the other body name, or "scene_cloud".
        distance: signed distance [m] (negative = penetration) or the sphere-to-point clearance.
    """

    kind: str
    body: str
    other: str
    distance: float

    def describe(self) -> str:
        return f"{self.kind}: {self.body} vs {self.other} (distance {self.distance * 1000:.1f} mm)"


def _box_spheres(center: np.ndarray, half: np.ndarray, X_BS: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """Cover an axis-aligned box (in shape frame S) with a grid of equal spheres; centres in body B."""
    thin = float(2.0 * half.min())
    spacing = float(np.clip(0.75 * thin, 0.008, 0.04))
    counts = np.maximum(1, np.ceil(2.0 * half / spacing - 1e-9)).astype(int)
    cell = 2.0 * half / counts
    radius = 0.5 * float(np.linalg.norm(cell))
    axes = [(-half[i] + cell[i] * (np.arange(counts[i]) + 0.5)) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3) + center
    p_B = grid @ X_BS.rotation().matrix().T + X_BS.translation()
    return p_B, np.full(len(p_B), radius)


def _cylinder_spheres(radius: float, length: float, X_BS: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """Cover a cylinder along the shape's z with a row of spheres of radius sqrt(r² + (s/2)²)."""
    spacing = max(0.5 * radius, 0.005)
    n = max(1, int(np.ceil(length / spacing - 1e-9)))
    s = length / n
    z = -0.5 * length + s * (np.arange(n) + 0.5)
    p_S = np.stack([np.zeros(n), np.zeros(n), z], 1)
    p_B = p_S @ X_BS.rotation().matrix().T + X_BS.translation()
    return p_B, np.full(n, float(np.hypot(radius, 0.5 * s)))


def shape_to_spheres(shape, X_BS: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """Spheres ``([S, 3] centres in body frame, [S] radii)`` that contain a Drake shape posed at X_BS.

    Meshes and convex shapes are covered through the bounding box of their convex hull.
    """
    if isinstance(shape, Sphere):
        return X_BS.translation()[None].copy(), np.array([shape.radius()])
    if isinstance(shape, Cylinder):
        return _cylinder_spheres(shape.radius(), shape.length(), X_BS)
    if isinstance(shape, Capsule):
        p, r = _cylinder_spheres(shape.radius(), shape.length(), X_BS)
        ends = np.array([[0, 0, -0.5 * shape.length()], [0, 0, 0.5 * shape.length()]])
        ends = ends @ X_BS.rotation().matrix().T + X_BS.translation()
        return np.vstack([p, ends]), np.concatenate([r, [shape.radius()] * 2])
    if isinstance(shape, Box):
        return _box_spheres(np.zeros(3), 0.5 * np.array([shape.width(), shape.depth(), shape.height()]), X_BS)
    if isinstance(shape, Ellipsoid):
        return _box_spheres(np.zeros(3), np.array([shape.a(), shape.b(), shape.c()]), X_BS)
    if isinstance(shape, (Mesh, Convex)):
        hull = shape.GetConvexHull()
        v = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        lo, hi = v.min(0), v.max(0)
        return _box_spheres(0.5 * (lo + hi), 0.5 * (hi - lo), X_BS)
    raise ValueError(f"cannot cover robot collision shape {type(shape).__name__} with spheres")


def voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the centroid) per occupied voxel. ``xyz: [N, 3]`` metres -> ``[M, 3]``."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return xyz.reshape(0, 3)
    keys = np.floor(xyz / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse.ravel(), xyz)
    return sums / counts[:, None]


class FixtureDistance:
    """Vectorised signed distance from points to the fixtures' shapes (analytic; meshes via their hull's box).

    Args:
        shapes: (Drake shape, ``[4, 4]`` pose X_WS) of each fixture geometry.
    """

    def __init__(self, shapes: list):
        self._items = []
        for shape, X_WS in shapes:
            X_SW = np.linalg.inv(X_WS)
            if isinstance(shape, Box):
                self._items.append(("box", X_SW, 0.5 * np.array([shape.width(), shape.depth(), shape.height()])))
            elif isinstance(shape, Sphere):
                self._items.append(("sphere", X_SW, shape.radius()))
            elif isinstance(shape, Cylinder):
                self._items.append(("cylinder", X_SW, (shape.radius(), 0.5 * shape.length())))
            elif isinstance(shape, Capsule):
                self._items.append(("capsule", X_SW, (shape.radius(), 0.5 * shape.length())))
            elif isinstance(shape, HalfSpace):
                self._items.append(("halfspace", X_SW, None))
            elif isinstance(shape, Ellipsoid):
                self._items.append(("box", X_SW, np.array([shape.a(), shape.b(), shape.c()])))
            elif isinstance(shape, (Mesh, Convex)):
                hull = shape.GetConvexHull()
                v = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
                lo, hi = v.min(0), v.max(0)
                X_SB = np.eye(4)
                X_SB[:3, 3] = 0.5 * (lo + hi)
                self._items.append(("box", np.linalg.inv(X_WS @ X_SB), 0.5 * (hi - lo)))

    def __len__(self) -> int:
        return len(self._items)

    def __call__(self, p_W: np.ndarray) -> np.ndarray:
        """``[N]`` smallest signed distance [m] of points ``[N, 3]`` to any fixture (inf when none)."""
        p_W = np.atleast_2d(np.asarray(p_W, dtype=np.float64))
        out = np.full(len(p_W), np.inf)
        for kind, X_SW, param in self._items:
            p = p_W @ X_SW[:3, :3].T + X_SW[:3, 3]
            if kind == "box":
                q = np.abs(p) - param
                d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
            elif kind == "sphere":
                d = np.linalg.norm(p, axis=1) - param
            elif kind == "cylinder":
                q = np.stack([np.hypot(p[:, 0], p[:, 1]) - param[0], np.abs(p[:, 2]) - param[1]], 1)
                d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
            elif kind == "capsule":
                z = np.clip(p[:, 2], -param[1], param[1])
                d = np.linalg.norm(p - np.stack([0 * z, 0 * z, z], 1), axis=1) - param[0]
            else:  # half space z <= 0 in its frame
                d = p[:, 2]
            out = np.minimum(out, d)
        return out


class ObstacleCloud:
    """A voxel-downsampled scene cloud in W with a KD-tree, optionally minus points inside boxes."""

    def __init__(self, xyz_W: np.ndarray, voxel: float):
        xyz_W = np.asarray(xyz_W, dtype=np.float64)
        if xyz_W.ndim != 2 or xyz_W.shape[1] != 3:
            raise ValueError(f"scene cloud xyz must be [N, 3], got shape {xyz_W.shape}")
        if not np.all(np.isfinite(xyz_W)):
            raise ValueError("scene cloud contains NaN or infinite points")
        self.voxel = float(voxel)
        self.xyz = voxel_downsample(xyz_W, voxel)
        self.tree = cKDTree(self.xyz) if len(self.xyz) else None

    def __len__(self) -> int:
        return len(self.xyz)

    def without_box(self, X_WBox: np.ndarray, half_extents: np.ndarray) -> ObstacleCloud:
        """A copy without the points inside an oriented box (pose X_WBox [4, 4], half extents [3] m)."""
        mask = points_in_box(self.xyz, X_WBox, half_extents)
        out = ObstacleCloud.__new__(ObstacleCloud)
        out.voxel, out.xyz = self.voxel, self.xyz[~mask]
        out.tree = cKDTree(out.xyz) if len(out.xyz) else None
        return out


def points_in_box(xyz_W: np.ndarray, X_WBox: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """``[N]`` bool: which points ``[N, 3]`` lie inside the oriented box."""
    p = (np.asarray(xyz_W) - X_WBox[:3, 3]) @ X_WBox[:3, :3]
    return np.all(np.abs(p) <= np.asarray(half_extents), axis=1)


class CollisionModel:
    """Collision queries for the iiwa + WSG of a plant inside a diagram with its SceneGraph.

    Works on any diagram containing the plant (a test world or the station): it keeps its own context,
    so planning never disturbs a running simulation.

    Args:
        diagram: the built diagram that contains ``plant`` and ``scene_graph``.
        plant: the finalized MultibodyPlant.
        scene_graph: the SceneGraph connected to ``plant``.
        iiwa: the arm's model instance (7 revolute joints).
        wsg: the gripper's model instance (body ``body``, two sliding finger joints).
        fixtures: model instances treated as known static obstacles; None means every non-robot body
            that is not a free (floating) body.
        config: planner settings (margins, voxel size).
    """

    def __init__(
        self,
        diagram: Diagram,
        plant: MultibodyPlant,
        scene_graph: SceneGraph,
        *,
        iiwa: ModelInstanceIndex,
        wsg: ModelInstanceIndex,
        fixtures: list[ModelInstanceIndex] | None = None,
        config: PlannerConfig | None = None,
    ):
        self.plant, self.scene_graph, self.diagram = plant, scene_graph, diagram
        self.config = config or PlannerConfig()
        self.iiwa, self.wsg = iiwa, wsg
        self.context = diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self._sg_context = scene_graph.GetMyMutableContextFromRoot(self.context)

        arm_joints = [plant.get_joint(j) for j in plant.GetJointIndices(iiwa)]
        arm_joints = [j for j in arm_joints if j.num_positions() == 1]
        if len(arm_joints) != 7:
            raise ValueError(f"expected 7 one-dof joints in the iiwa model instance, found {len(arm_joints)}")
        self.arm_joints = arm_joints
        self.arm_q_index = np.array([j.position_start() for j in arm_joints])
        self.q_lower = np.array([j.position_lower_limits()[0] for j in arm_joints])
        self.q_upper = np.array([j.position_upper_limits()[0] for j in arm_joints])
        self._left = plant.GetJointByName("left_finger_sliding_joint", wsg)
        self._right = plant.GetJointByName("right_finger_sliding_joint", wsg)
        self.gripper_body = plant.GetBodyByName("body", wsg)
        self.X_BG = RigidTransform(np.array(X_BG))
        self.q_full = plant.GetPositions(self.plant_context).copy()
        self.width = self.config.grasp_width_open
        self._classify_geometry(fixtures)
        self._build_spheres()
        self._held_p_B = np.zeros((0, 3))
        self._held_r = np.zeros(0)
        self._rigid_bodies, self._rigid_reach = self._rigid_with_gripper()
        self._held_reach = 0.0
        self._held_object_xyz_G = np.zeros((0, 3))

    # -- set-up -------------------------------------------------------------------------------
    def _classify_geometry(self, fixtures: list[ModelInstanceIndex] | None) -> None:
        plant, inspector = self.plant, self.scene_graph.model_inspector()
        robot_instances = {int(self.iiwa), int(self.wsg)}
        self.robot_bodies = [
            plant.get_body(b) for inst in (self.iiwa, self.wsg) for b in plant.GetBodyIndices(inst)
        ]
        robot_body_idx = {int(b.index()) for b in self.robot_bodies}
        fixture_set = None if fixtures is None else {int(f) for f in fixtures}
        self._robot_ids, self._fixture_ids, movable, wsg_ids = [], [], [], []
        self._geom_body: dict = {}
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            if body is None:
                continue
            self._geom_body[gid] = body
            if int(body.index()) in robot_body_idx:
                self._robot_ids.append(gid)
                if int(body.model_instance()) == int(self.wsg):
                    wsg_ids.append(gid)
            elif int(body.model_instance()) in robot_instances:
                movable.append(gid)
            elif fixture_set is None:
                (movable if body.is_floating_base_body() else self._fixture_ids).append(gid)
            else:
                (self._fixture_ids if int(body.model_instance()) in fixture_set else movable).append(gid)
        every = GeometrySet(self._robot_ids + self._fixture_ids + movable)
        decl = CollisionFilterDeclaration()
        if movable:
            decl.ExcludeBetween(GeometrySet(movable), every)
        if self._fixture_ids:
            decl.ExcludeWithin(GeometrySet(self._fixture_ids))
        if wsg_ids:
            decl.ExcludeWithin(GeometrySet(wsg_ids))
        welded = {int(b.index()) for b in plant.GetBodiesWeldedTo(plant.world_body())}
        base_ids = [g for g in self._robot_ids if int(self._geom_body[g].index()) in welded]
        if base_ids and self._fixture_ids:  # the arm's base cannot move away from what it stands on
            decl.ExcludeBetween(GeometrySet(base_ids), GeometrySet(self._fixture_ids))
        self.scene_graph.collision_filter_manager(self._sg_context).Apply(decl)
        self._fixture_id_set = set(self._fixture_ids)
        query = self.plant.get_geometry_query_input_port().Eval(self.plant_context)
        self.fixture_distance = FixtureDistance(
            [(inspector.GetShape(g), query.GetPoseInWorld(g).GetAsMatrix4()) for g in self._fixture_ids]
        )
        self._robot_id_set = set(self._robot_ids)

    def _build_spheres(self) -> None:
        inspector = self.scene_graph.model_inspector()
        centres, radii, owner = [], [], []
        body_pos = {int(b.index()): i for i, b in enumerate(self.robot_bodies)}
        for gid in self._robot_ids:
            body = self._geom_body[gid]
            X_BS = inspector.GetPoseInFrame(gid)
            p, r = shape_to_spheres(inspector.GetShape(gid), X_BS)
            centres.append(p)
            radii.append(r)
            owner.append(np.full(len(r), body_pos[int(body.index())]))
        self._sphere_p_B = np.vstack(centres)
        self._sphere_r = np.concatenate(radii)
        self._sphere_owner = np.concatenate(owner)
        # Robot spheres a held object must keep clear of: the arm up to link 5 (the wrist links 6 and 7
        # and the gripper sit next to a held object by construction).
        near = {"iiwa_link_6", "iiwa_link_7"}
        arm = [
            int(b.model_instance()) == int(self.iiwa) and b.name() not in near for b in self.robot_bodies
        ]
        self._held_vs_arm = np.array(arm)[self._sphere_owner]

    def _rigid_with_gripper(self) -> tuple[frozenset[str], float]:
        """The robot bodies that move rigidly with G while the finger width is held (the WSG's
        bodies and whatever is welded to its body, i.e. iiwa_link_7), and the farthest any of their
        spheres reaches from G [m]."""
        plant = self.plant
        bodies = {b.name() for b in plant.GetBodiesWeldedTo(self.gripper_body)}
        bodies |= {b.name() for b in self.robot_bodies if int(b.model_instance()) == int(self.wsg)}
        sel = np.array([self.robot_bodies[o].name() in bodies for o in self._sphere_owner])
        X_GW = np.linalg.inv(self.X_WG(np.zeros(7)))
        robot_c, _ = self._sphere_centres_W()
        p_G = robot_c[sel] @ X_GW[:3, :3].T + X_GW[:3, 3]
        return frozenset(bodies), float(np.max(np.linalg.norm(p_G, axis=1) + self._sphere_r[sel]))

    def fixed_by_pose(self, hit: Collision, slack: float) -> bool:
        """Whether ``hit`` (from :meth:`check` at its default clearance) recurs at every
        configuration that puts G where it was up to motions of at most ``slack`` [m] of the
        geometry moving with it: the hit is between geometry moving rigidly with G (the gripper at
        a fixed width, the link it is welded to, the held object) and the world (fixtures or the
        cloud), and deeper than ``slack`` could undo."""
        rigid = hit.kind in ("held_fixture", "held_cloud") or (
            hit.kind in ("fixture", "cloud") and hit.body in self._rigid_bodies)
        if not rigid:
            return False
        threshold = self.config.cloud_margin if hit.kind in ("cloud", "held_cloud") else 0.5 * self.config.min_distance
        return hit.distance < threshold - slack

    @property
    def gripper_reach(self) -> float:
        """The farthest [m] from G of the geometry moving rigidly with it, held object included."""
        return max(self._rigid_reach, self._held_reach)

    @property
    def num_spheres(self) -> int:
        """Number of spheres covering the robot (held object excluded)."""
        return int(len(self._sphere_r))

    # -- held object --------------------------------------------------------------------------
    def attach_object(self, xyz_G: np.ndarray, radius: float | None = None) -> None:
        """Attach a held object, given its points ``[N, 3]`` in the gripper frame G (metres).

        The points are voxel-downsampled to the sphere radius (default ``config.held_object_radius``) and
        each becomes a sphere fixed to the WSG body.
        """
        xyz_G = np.asarray(xyz_G, dtype=np.float64)
        if xyz_G.ndim != 2 or xyz_G.shape[1] != 3 or not np.all(np.isfinite(xyz_G)):
            raise ValueError(f"held object points must be finite [N, 3], got shape {xyz_G.shape}")
        r = self.config.held_object_radius if radius is None else float(radius)
        if r <= 0:
            raise ValueError(f"held object radius must be > 0, got {r}")
        pts = voxel_downsample(xyz_G, 1.5 * r)
        self._held_object_xyz_G = xyz_G
        self._held_p_B = pts @ np.asarray(X_BG)[:3, :3].T + np.asarray(X_BG)[:3, 3]
        self._held_r = np.full(len(pts), r)
        self._held_reach = float(np.max(np.linalg.norm(pts, axis=1) + r)) if len(pts) else 0.0

    def detach_object(self) -> None:
        """Forget the held object."""
        self._held_p_B, self._held_r = np.zeros((0, 3)), np.zeros(0)
        self._held_reach = 0.0
        self._held_object_xyz_G = np.zeros((0, 3))

    @property
    def holding(self) -> bool:
        return len(self._held_r) > 0

    @property
    def held_object_xyz_G(self) -> np.ndarray:
        """Points ``[N, 3]`` of the held object in G (empty when nothing is attached)."""
        return self._held_object_xyz_G

    # -- kinematics ---------------------------------------------------------------------------
    def set_configuration(self, q_arm: np.ndarray, width: float | None = None) -> None:
        """Pose the private plant context: arm ``q_arm [7]`` rad, finger separation ``width`` m."""
        q = self.q_full.copy()
        q[self.arm_q_index] = q_arm
        w = self.width if width is None else width
        q[self._left.position_start()] = -0.5 * w
        q[self._right.position_start()] = 0.5 * w
        self.plant.SetPositions(self.plant_context, q)

    def full_positions(self, q_arm: np.ndarray, width: float | None = None) -> np.ndarray:
        """The plant's position vector with the arm at ``q_arm`` and the fingers at ``width``."""
        self.set_configuration(q_arm, width)
        return self.plant.GetPositions(self.plant_context).copy()

    def X_WG(self, q_arm: np.ndarray) -> np.ndarray:
        """Forward kinematics of the gripper frame: ``[4, 4]`` pose of G in W."""
        self.set_configuration(q_arm)
        X_WB = self.plant.EvalBodyPoseInWorld(self.plant_context, self.gripper_body)
        return X_WB.multiply(self.X_BG).GetAsMatrix4()

    def p_WG_batch(self, q_arm: np.ndarray) -> np.ndarray:
        """Gripper origins ``[K, 3]`` for configurations ``[K, 7]``."""
        return np.array([self.X_WG(q)[:3, 3] for q in np.atleast_2d(q_arm)])

    def _sphere_centres_W(self) -> tuple[np.ndarray, np.ndarray]:
        X = [self.plant.EvalBodyPoseInWorld(self.plant_context, b) for b in self.robot_bodies]
        R = np.stack([x.rotation().matrix() for x in X])
        p = np.stack([x.translation() for x in X])
        o = self._sphere_owner
        robot = np.einsum("sij,sj->si", R[o], self._sphere_p_B) + p[o]
        if len(self._held_r):
            X_WB = self.plant.EvalBodyPoseInWorld(self.plant_context, self.gripper_body)
            held = self._held_p_B @ X_WB.rotation().matrix().T + X_WB.translation()
        else:
            held = np.zeros((0, 3))
        return robot, held

    # -- checks -------------------------------------------------------------------------------
    def check(
        self,
        q_arm: np.ndarray,
        *,
        cloud: ObstacleCloud | None = None,
        width: float | None = None,
        check_held: bool = True,
        clearance: float | None = None,
    ) -> Collision | None:
        """The first collision of the robot at ``q_arm [7]``, or None when it is free.

        Args:
            q_arm: arm configuration [rad].
            cloud: observed obstacles (None: fixtures and self only).
            width: finger separation [m] (default: the model's current width).
            check_held: also test the attached object, if any.
            clearance: required Drake distance [m] (default half of ``config.min_distance``, so that
                IK solutions at the constraint boundary pass).
        """
        self.set_configuration(q_arm, width)
        d_min = 0.5 * self.config.min_distance if clearance is None else clearance
        query = self.plant.get_geometry_query_input_port().Eval(self.plant_context)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=d_min):
            if pair.distance >= d_min:
                continue
            a_robot, b_robot = pair.id_A in self._robot_id_set, pair.id_B in self._robot_id_set
            if not (a_robot or b_robot):
                continue
            body_a, body_b = self._geom_body[pair.id_A].name(), self._geom_body[pair.id_B].name()
            if a_robot and b_robot:
                return Collision("self", body_a, body_b, float(pair.distance))
            robot, other = (body_a, body_b) if a_robot else (body_b, body_a)
            return Collision("fixture", robot, other, float(pair.distance))
        robot_c, held_c = self._sphere_centres_W()
        margin = self.config.cloud_margin
        if cloud is not None and cloud.tree is not None:
            bound = self._sphere_r.max() + margin
            d, _ = cloud.tree.query(robot_c, k=1, distance_upper_bound=bound)
            gap = d - self._sphere_r - margin
            i = int(np.argmin(gap))
            if gap[i] < 0:
                name = self.robot_bodies[self._sphere_owner[i]].name()
                return Collision("cloud", name, "scene_cloud", float(d[i] - self._sphere_r[i]))
            if check_held and len(held_c):
                d, _ = cloud.tree.query(held_c, k=1, distance_upper_bound=self._held_r.max() + margin)
                gap = d - self._held_r - margin
                i = int(np.argmin(gap))
                if gap[i] < 0:
                    return Collision("held_cloud", "held_object", "scene_cloud", float(d[i] - self._held_r[i]))
        if check_held and len(held_c) and np.any(self._held_vs_arm):
            arm_c, arm_r = robot_c[self._held_vs_arm], self._sphere_r[self._held_vs_arm]
            d = np.linalg.norm(held_c[:, None] - arm_c[None], axis=2) - self._held_r[:, None] - arm_r[None]
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[i, j] < margin:
                name = self.robot_bodies[self._sphere_owner[np.flatnonzero(self._held_vs_arm)[j]]].name()
                return Collision("held_self", "held_object", name, float(d[i, j]))
        if check_held and len(held_c) and len(self.fixture_distance):
            gap = self.fixture_distance(held_c) - self._held_r - d_min
            i = int(np.argmin(gap))
            if gap[i] < 0:
                return Collision("held_fixture", "held_object", "fixture", float(gap[i] + d_min))
        return None

    def gripper_spheres_G(self, width: float | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Spheres of the WSG bodies in the gripper frame G at finger separation ``width``.

        Returns:
            (``[S, 3]`` centres in G [m], ``[S]`` radii [m], ``S`` body names).
        """
        self.set_configuration(np.zeros(7), width)
        X_GB = np.linalg.inv(np.asarray(X_BG))
        centres, radii, names = [], [], []
        for k, body in enumerate(self.robot_bodies):
            if int(body.model_instance()) != int(self.wsg):
                continue
            sel = self._sphere_owner == k
            if not np.any(sel):
                continue
            X_Bb = self.plant.CalcRelativeTransform(
                self.plant_context, self.gripper_body.body_frame(), body.body_frame()
            ).GetAsMatrix4()
            X = X_GB @ X_Bb
            centres.append(self._sphere_p_B[sel] @ X[:3, :3].T + X[:3, 3])
            radii.append(self._sphere_r[sel])
            names += [body.name()] * int(sel.sum())
        return np.vstack(centres), np.concatenate(radii), names

    def fixture_points_mask(self, xyz_W: np.ndarray, distance: float) -> np.ndarray:
        """``[N]`` bool: cloud points within ``distance`` m of a fixture (already known, so not obstacles)."""
        xyz_W = np.asarray(xyz_W, dtype=np.float64)
        if len(xyz_W) == 0 or not len(self.fixture_distance):
            return np.zeros(len(xyz_W), dtype=bool)
        return self.fixture_distance(xyz_W) <= distance

    def robot_points_mask(self, xyz_W: np.ndarray, q_arm: np.ndarray, pad: float = 0.01) -> np.ndarray:
        """``[N]`` bool: which cloud points lie on the robot (or held object) at ``q_arm``, within ``pad`` m.

        Use it to drop robot points that perception left in a scene cloud.
        """
        xyz_W = np.asarray(xyz_W, dtype=np.float64)
        self.set_configuration(q_arm)
        robot_c, held_c = self._sphere_centres_W()
        centres = np.vstack([robot_c, held_c])
        radii = np.concatenate([self._sphere_r, self._held_r])
        if len(xyz_W) == 0:
            return np.zeros(0, dtype=bool)
        tree = cKDTree(xyz_W)
        mask = np.zeros(len(xyz_W), dtype=bool)
        for c, r in zip(centres, radii):
            mask[tree.query_ball_point(c, r + pad)] = True
        return mask
