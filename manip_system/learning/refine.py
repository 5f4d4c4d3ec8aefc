"""Refining grasp candidates on the demonstrations' local geometry (trimmed point-to-point ICP).

The sampler usually puts a grasp candidate in the right mode but a few millimetres and degrees off
(the shipped mug grasp on 20 held-out default scenes: top-1 within 0.1-1.6 cm and 1-14 degrees of a
valid grasp, within 1 cm and 5 degrees in 6). What lies between and around the fingers at a
demonstrated grasp pins the pose down, whatever the instance: each demonstration's scene points
within ``radius`` of its G origin, expressed in G, form a *patch*. A candidate X_WG is refined by
aligning the scene points around it to every patch in turn, and the best-fitting alignment is kept:

    X_WG ← X_WG · Δ⁻¹,   Δ = argmin Σ_i |Δ·q_i − t_{nn(i)}|²   over the pairs closer than ``trim``,

with q_i the scene points within ``radius`` of G (in G) and t the patch, iterated to convergence
(Kabsch each step). The fit's residual (mean squared distance, capped at ``trim``, taken both ways:
scene points to the patch and patch points to the scene, :data:`_BACK_WEIGHT`) then ranks the
candidates: a candidate whose surroundings look like a demonstration's comes first. A correction
larger than ``max_shift`` / ``max_turn`` is not trusted (the alignment slid onto other geometry); a
candidate with no trusted alignment keeps its pose and counts as fitting worst.

A patch 3 cm around G only reaches candidates a few centimetres off, and on unseen instances in
clutter many land just beyond that, still on the object: on a bottle's shoulder, on a mug's wall
2-3 cm below its rim. So every candidate is first aligned to the demonstrations' *coarse* patches (6 cm around G,
thinner, corrections up to 8 cm and 0.6 rad trusted: :data:`COARSE_PATCHES`, stored as
:attr:`DemoPatches.coarse`), and the fine alignment runs both from the candidate and from where the
coarse one put it; the better fine fit is kept. Together with the fit counted both ways (above),
on the held-out scenes this took the shipped mug pick's all-combined top-1 from 0.675 to 0.90 on 40
scenes and its five splits from 92 to 96 of 100 at 20 scenes each (the coarse patches alone: 92),
and the bottle's all combined from 0.85 to 0.90 (docs/measured.md).

Each demonstration's instance differs from the scene's, so each alignment is a few degrees off on
its own, and differently: the refined pose is the mean of the poses from the best-fitting
demonstrations that agree with the best one (within ``_AGREE_SHIFT`` / ``_AGREE_TURN``). On the 20
held-out scenes per split this took the shipped models' top-1 from 0.90 to 1.00 (mug, default) and
from 0.80 to 0.85 (mug and bottle, all combined).

Numpy and scipy only; the patches travel in the checkpoint (:meth:`DemoPatches.state`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from manip_system.core.config import require_positive

_KEYS = ("points", "offsets", "config")
_COARSE = "coarse_"  # the coarse patches' keys in a state


@dataclass(frozen=True)
class PatchConfig:
    """Settings of the patches and of the alignment.

    Attributes:
        radius: scene points within this distance of G's origin form a patch, and are aligned [m].
        trim: point pairs farther apart than this are left out of an alignment step [m]; the
            residual caps each point's distance here.
        iterations: most alignment steps per patch (it stops earlier once a step moves < 1e-5).
        min_points: fewest scene points near a candidate (and pairs) an alignment needs.
        max_shift, max_turn: largest trusted correction of a candidate [m], [rad].
        voxel: patches are thinned to one point per voxel of this size [m] (0: not thinned).
    """

    radius: float = 0.03
    trim: float = 0.01
    iterations: int = 25
    min_points: int = 20
    max_shift: float = 0.03
    max_turn: float = 0.35
    voxel: float = 0.002

    def __post_init__(self) -> None:
        require_positive(self, "radius", "trim", "max_shift", "max_turn")
        if not (np.isfinite(self.voxel) and self.voxel >= 0):
            raise ValueError(f"PatchConfig.voxel must be >= 0, got {self.voxel!r}")
        for name in ("iterations", "min_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"PatchConfig.{name} must be an integer >= 1, got {v!r}")


@dataclass(frozen=True)
class DemoPatches:
    """The patches of D demonstrations of one stage.

    Attributes:
        points: ``[P, 3]`` float64 patch points in G [m], the demonstrations' one after the other.
        offsets: ``[D + 1]`` int64: demonstration d's points are ``points[offsets[d]:offsets[d + 1]]``.
        config: how they were cut and how candidates are aligned to them.
        coarse: the same demonstrations' wider patches, aligned to first (see the module), or None.
    """

    points: np.ndarray
    offsets: np.ndarray
    config: PatchConfig = PatchConfig()
    coarse: DemoPatches | None = None

    def __post_init__(self) -> None:
        if self.coarse is not None and (not isinstance(self.coarse, DemoPatches) or self.coarse.coarse is not None):
            raise ValueError("DemoPatches.coarse must be DemoPatches without coarse patches of their own, or None")
        p = np.asarray(self.points, dtype=np.float64)
        o = np.asarray(self.offsets, dtype=np.int64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"DemoPatches.points must be finite [P, 3], got shape {p.shape}")
        if o.ndim != 1 or len(o) < 2 or o[0] != 0 or o[-1] != len(p) or np.any(np.diff(o) < 0):
            raise ValueError(f"DemoPatches.offsets must run from 0 to {len(p)} without decreasing, got {o.tolist()}")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "offsets", o)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def patch(self, d: int) -> np.ndarray:
        """``[M_d, 3]`` points of demonstration ``d``."""
        return self.points[self.offsets[d]:self.offsets[d + 1]]

    def state(self) -> dict[str, torch.Tensor]:
        """Plain tensors for a checkpoint (see :meth:`from_state`)."""
        state = {
            "points": torch.as_tensor(self.points, dtype=torch.float32),
            "offsets": torch.as_tensor(self.offsets, dtype=torch.int64),
            "config": config_tensor(self.config, _CONFIG_ORDER),
        }
        if self.coarse is not None:
            state.update({_COARSE + k: v for k, v in self.coarse.state().items()})
        return state

    @classmethod
    def from_state(cls, state: dict) -> DemoPatches:
        """Rebuild from :meth:`state` (the coarse patches under keys prefixed ``coarse_``; a state
        without them has none); a ValueError names what is missing or malformed."""
        config = config_from_state(state, _KEYS, "patches", PatchConfig, _CONFIG_ORDER, ("iterations", "min_points"))
        return cls(
            points=torch.as_tensor(state["points"]).double().numpy(),
            offsets=torch.as_tensor(state["offsets"]).numpy(),
            config=config,
            coarse=(cls.from_state({k[len(_COARSE):]: v for k, v in state.items() if k.startswith(_COARSE)})
                    if any(k.startswith(_COARSE) for k in state) else None),
        )


def config_tensor(config, order: tuple[str, ...]) -> torch.Tensor:
    """A flat dataclass ``config`` as ``[len(order)]`` float64, its fields in ``order`` (for a checkpoint)."""
    cfg = asdict(config)
    return torch.tensor([float(cfg[k]) for k in order], dtype=torch.float64)


def config_from_state(state: object, keys: tuple[str, ...], what: str, cls, order: tuple[str, ...],
                      int_fields: tuple[str, ...]):
    """Check that ``state`` (a checkpoint's dict for ``what``) has ``keys`` and rebuild its
    ``cls`` config from ``state["config"]`` (see :func:`config_tensor`); a ValueError names what
    is missing or malformed."""
    if not isinstance(state, dict) or any(k not in state for k in keys):
        have = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"{what} need the keys {list(keys)}, got {have}")
    values = [float(v) for v in torch.as_tensor(state["config"]).reshape(-1).tolist()]
    if len(values) != len(order):
        raise ValueError(f"{what} config needs {len(order)} values, got {len(values)}")
    return cls(**{k: (int(v) if k in int_fields else v) for k, v in zip(order, values)})


#: Alignment steps against every patch before the ``_KEEP`` best-fitting ones are aligned to the end.
_SCREEN_STEPS, _KEEP = 3, 3
#: Refined poses from those within this of the best-fitting one are averaged [m], [rad] (6 degrees).
_AGREE_SHIFT, _AGREE_TURN = 0.008, 0.105

_CONFIG_ORDER = ("radius", "trim", "iterations", "min_points", "max_shift", "max_turn", "voxel")

#: How the coarse patches are cut and aligned: 6 cm around G at 4 mm voxels (a bottle's cap with its
#: neck and shoulder, a stretch of a mug's rim with the wall below), corrections up to 8 cm and
#: 0.6 rad trusted. Measured on the 20 held-out scenes per split: a 5 cm patch trusting 6 cm and
#: 0.5 rad took the mug's all-combined top-1 to 0.85 only (0.95 with these).
COARSE_PATCHES = PatchConfig(radius=0.06, trim=0.015, max_shift=0.08, max_turn=0.6, voxel=0.004)
#: The fit that ranks a refined candidate weighs, by this much, how far the patch's points lie from
#: the aligned scene points, beside how far those lie from the patch (each capped at ``trim``): the
#: scene around a grasp 1.5-2 cm above a mug's rim lies on the demonstrations' wall below their
#: grasp and fits it well one way, while their rim and wall above G find nothing. Measured with the
#: coarse patches on the mug's 20 held-out scenes per split: 92 of 100 one way, 96 both ways.
_BACK_WEIGHT = 0.5
#: A coarse alignment that moved a candidate less than this [m], [rad] is not refined again.
_MOVED_SHIFT, _MOVED_TURN = 0.002, np.radians(1.0)


@dataclass(frozen=True)
class Refined:
    """Result of :func:`refine_poses` for K candidates.

    Attributes:
        X_WG: ``[K, 4, 4]`` refined poses (a candidate not refined keeps its pose).
        residual: ``[K]`` mean squared distance [m²] between the scene points near each refined
            pose and the patch it fits best, each capped at ``trim`` and taken both ways (weighted
            by :data:`_BACK_WEIGHT`); ``trim²`` where nothing was fitted.
        patch: ``[K]`` index of that demonstration, -1 where nothing was fitted.
        shift, turn: ``[K]`` size of each correction [m], [rad] (0 where nothing was fitted).
    """

    X_WG: np.ndarray
    residual: np.ndarray
    patch: np.ndarray
    shift: np.ndarray
    turn: np.ndarray


def to_G(X_WG: np.ndarray, xyz_W: np.ndarray) -> np.ndarray:
    """The points ``xyz_W [N, 3]`` expressed in the frame G at ``X_WG``."""
    R, p = X_WG[:3, :3], X_WG[:3, 3]
    return (xyz_W - p) @ R


def voxel_thin(xyz: np.ndarray, size: float) -> np.ndarray:
    """The first point of ``xyz`` in every voxel of ``size`` (order kept)."""
    if size <= 0 or len(xyz) == 0:
        return xyz
    keys = np.floor(xyz / size).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return xyz[np.sort(first)]


def build_patches(demos, stage: str, config: PatchConfig | None = None,
                  coarse: PatchConfig | None = COARSE_PATCHES) -> DemoPatches:
    """Cut the patch of every demonstration of ``stage`` (``demo.stage(stage)``: its scene cloud in
    W and its demonstrated X_WG), and with ``coarse`` their coarse patches as well (None: none); a
    demonstration with fewer than ``min_points`` scene points near its pose gives none.

    Raises:
        ValueError: no demonstration gives a patch.
    """
    config = config or PatchConfig()
    demos = list(demos)
    wide = None if coarse is None else build_patches(demos, stage, coarse, coarse=None)
    parts = []
    for demo in demos:
        s = demo.stage(stage)
        p = to_G(np.asarray(s.X_WG, dtype=np.float64), np.asarray(s.scene.xyz, dtype=np.float64))
        p = voxel_thin(p[np.linalg.norm(p, axis=1) < config.radius + config.trim], config.voxel)
        if len(p) >= config.min_points:
            parts.append(p)
    if not parts:
        raise ValueError(f"none of {len(demos)} demonstrations has {config.min_points} scene points within "
                         f"{config.radius + config.trim:g} m of its {stage} pose")
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
    return DemoPatches(np.concatenate(parts), offsets, config, wide)


def _kabsch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The rigid ``[4, 4]`` Δ minimising ``Σ |Δ·a_i − b_i|²``."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, cb - R @ ca
    return T


def _fit(q0: np.ndarray, tree: cKDTree, target: np.ndarray, cfg: PatchConfig, T: np.ndarray,
         iterations: int, inner: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Align the points ``q0`` (in the candidate's G) to one patch, starting from Δ = ``T``, for
    at most ``iterations`` steps: (Δ, residual); given ``inner`` (the patch's points within
    ``radius`` of G) the residual is taken both ways, counting those the aligned scene points do
    not cover (see :data:`_BACK_WEIGHT`)."""
    for _ in range(iterations):
        q = q0 @ T[:3, :3].T + T[:3, 3]
        near = np.linalg.norm(q, axis=1) < cfg.radius
        if near.sum() < cfg.min_points:
            return T, np.inf
        dist, idx = tree.query(q[near], distance_upper_bound=cfg.trim)
        pair = np.isfinite(dist)
        if pair.sum() < cfg.min_points:
            return T, np.inf
        step = _kabsch(q[near][pair], target[idx[pair]])
        T = step @ T
        if np.linalg.norm(step[:3, 3]) < 1e-5 and np.trace(step[:3, :3]) > 3.0 - 1e-7:
            break
    q = q0 @ T[:3, :3].T + T[:3, 3]
    r = np.linalg.norm(q, axis=1)
    if np.count_nonzero(r < cfg.radius) < cfg.min_points:
        return T, np.inf
    dist, _ = tree.query(q[r < cfg.radius], distance_upper_bound=cfg.trim)
    residual = float(np.mean(np.minimum(dist, cfg.trim) ** 2))
    if inner is None:
        return T, residual
    back, _ = cKDTree(q[r < cfg.radius + cfg.trim]).query(inner, distance_upper_bound=cfg.trim)
    return T, (1.0 - _BACK_WEIGHT) * residual + _BACK_WEIGHT * float(np.mean(np.minimum(back, cfg.trim) ** 2))


def refine_poses(X_WG: np.ndarray, scene_xyz_W: np.ndarray, patches: DemoPatches) -> Refined:
    """Align each candidate ``X_WG [K, 4, 4]`` to the patch it fits best (see the module docstring):
    with coarse patches, from the candidate and from its coarse alignment, keeping the better fit.

    Args:
        X_WG: candidate poses of G in W.
        scene_xyz_W: ``[N, 3]`` scene cloud in W [m].
        patches: the demonstrations' patches.
    """
    X = np.array(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    if patches.coarse is None:
        return _refine(X, scene_xyz_W, patches)
    K = len(X)
    coarse = _refine(X, scene_xyz_W, patches.coarse)
    # where the coarse alignment moved a candidate (at least 2 mm or 1 degree), refine from there too
    moved = np.flatnonzero((coarse.shift > _MOVED_SHIFT) | (coarse.turn > _MOVED_TURN))
    r = _refine(np.concatenate([X, coarse.X_WG[moved]]), scene_xyz_W, patches)
    best = np.arange(K)
    better = r.residual[K:] < r.residual[moved]
    best[moved[better]] = K + np.flatnonzero(better)
    shift, turn = r.shift[best], r.turn[best]
    for k in np.flatnonzero(best >= K):  # corrections measured from the candidate itself
        shift[k], turn[k] = pose_distance(X[k], r.X_WG[best[k]])
    return Refined(r.X_WG[best], r.residual[best], r.patch[best], shift, turn)


def _refine(X_WG: np.ndarray, scene_xyz_W: np.ndarray, patches: DemoPatches) -> Refined:
    """:func:`refine_poses` on ``patches`` alone (their coarse patches left out)."""
    cfg = patches.config
    X = np.array(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    K = len(X)
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    residual = np.full(K, cfg.trim ** 2)
    best_patch = np.full(K, -1, dtype=np.int64)
    shift, turn = np.zeros(K), np.zeros(K)
    if K == 0 or len(scene) == 0:
        return Refined(X, residual, best_patch, shift, turn)
    scene_tree = cKDTree(scene)
    targets = [patches.patch(d) for d in range(len(patches))]
    trees = [cKDTree(t) for t in targets]
    inners = [t[np.linalg.norm(t, axis=1) < cfg.radius] for t in targets]
    reach = cfg.radius + cfg.max_shift + cfg.radius * cfg.max_turn
    for k in range(K):
        local = scene[scene_tree.query_ball_point(X[k, :3, 3], reach)]
        if len(local) < cfg.min_points:
            continue
        q0 = to_G(X[k], local)
        # A few steps against every patch, then the best few to convergence.
        fits = [_fit(q0, tree, target, cfg, np.eye(4), _SCREEN_STEPS) for tree, target in zip(trees, targets)]
        order = np.argsort([r for _, r in fits], kind="stable")[:_KEEP]
        fits = {int(d): _fit(q0, trees[d], targets[d], cfg, fits[d][0], cfg.iterations, inners[d]) for d in order
                if np.isfinite(fits[d][1])}
        # the trusted corrections, as refined poses
        poses = {d: X[k] @ np.linalg.inv(T) for d, (T, r) in fits.items()
                 if np.isfinite(r) and _trusted(T, cfg)}
        if not poses:
            continue
        d = min(poses, key=lambda j: fits[j][1])
        refined = consensus_pose(poses[d], list(poses.values()), _AGREE_SHIFT, _AGREE_TURN)
        shift[k], turn[k] = pose_distance(X[k], refined)
        X[k], residual[k], best_patch[k] = refined, fits[d][1], d
    return Refined(X, residual, best_patch, shift, turn)


def _trusted(T: np.ndarray, cfg: PatchConfig) -> bool:
    dp, da = pose_distance(np.eye(4), T)
    return dp <= cfg.max_shift and da <= cfg.max_turn


def pose_distance(X_a: np.ndarray, X_b: np.ndarray) -> tuple[float, float]:
    """(position [m], rotation angle [rad]) between two ``[4, 4]`` poses."""
    R = X_a[:3, :3].T @ X_b[:3, :3]
    return (float(np.linalg.norm(X_b[:3, 3] - X_a[:3, 3])),
            float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def consensus_pose(X_best: np.ndarray, poses: list[np.ndarray], agree_shift: float, agree_turn: float) -> np.ndarray:
    """The mean of ``X_best`` and the ``poses`` within ``agree_shift`` [m] and ``agree_turn`` [rad]
    of it: positions averaged, rotations by the chordal mean (the rotation nearest their sum)."""
    near = [X_best] + [P for P in poses if P is not X_best
                       and all(a <= b for a, b in zip(pose_distance(X_best, P), (agree_shift, agree_turn)))]
    out = np.eye(4)
    out[:3, 3] = np.mean([P[:3, 3] for P in near], axis=0)
    U, _, Vt = np.linalg.svd(np.sum([P[:3, :3] for P in near], axis=0))
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return out
