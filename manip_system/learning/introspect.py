"""Looking inside a trained pose model: grasp weights, descriptor fields, the score field around a
pose, the denoising paths of the sampler, and how the proposals follow a moved scene.

Every function takes a :class:`~manip_system.learning.pose_model.PoseModel` (or its
:class:`~manip_system.learning.score_model.ScoreModel`) and core numpy clouds (scene in W, grasp
in G, metres) and returns numpy arrays, so notebooks and plots need no torch. Nothing here trains
or changes the model.

Bi-equivariance of the proposals. The score is exactly left-invariant (moving the scene by ΔX
moves its field with it), so a sampler started from ``ΔX·X₀`` with the same noise ends at
``ΔX·X``: :func:`propose_moved` does that and :func:`equivariance_report` measures it. The plain
:meth:`PoseModel.propose` draws its initial poses in the scene's principal-axes frame
(:func:`~manip_system.learning.sampler.scene_frame`), which moves with the scene, so it gives the
moved proposals too; the report measures both.

>>> import numpy as np
>>> X = rigid_motion(90.0, (0, 0, 1), (0.1, 0.0, 0.0))
>>> np.round(X[:3, 3], 3).tolist(), round(float(np.degrees(pose_errors(X[None], np.eye(4)[None])[1][0])), 1)
([0.1, 0.0, 0.0], 90.0)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from manip_system.core import types as core_types
from manip_system.learning import se3
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.pose_model import PoseModel, _check_cloud, refined_proposals
from manip_system.learning.sampler import initial_poses, langevin, rank_samples, sample_poses
from manip_system.learning.score_model import ScoreModel


def _score_model(model: PoseModel | ScoreModel) -> ScoreModel:
    m = model.model if isinstance(model, PoseModel) else model
    if not isinstance(m, ScoreModel):
        raise ValueError(f"model must be a PoseModel or a ScoreModel, got {type(model).__name__}")
    return m


def _torch_cloud(cloud: core_types.PointCloud, model: ScoreModel, name: str, frame: str) -> PointCloud:
    _check_cloud(cloud, name, frame)
    return PointCloud.from_numpy(cloud, dtype=model.dtype, device=model.device)


def _times(model: ScoreModel, t: float, n: int = 1) -> torch.Tensor:
    if not (isinstance(t, (int, float)) and 0 < t <= 1):
        raise ValueError(f"t must be a diffusion time in (0, 1], got {t!r}")
    return torch.full((n,), float(t), dtype=model.dtype, device=model.device)


@dataclass(frozen=True)
class GraspFieldView:
    """The grasp-side field at one time.

    Attributes:
        points: ``[M, 3]`` query points x_i in G [m] (farthest-point sampled from the grasp cloud).
        weights: ``[M]`` non-negative weights w_i of the score sum.
        descriptors: ``[M, C, 9]`` descriptors f_i (irreps 0e + 1o + 2e per channel, G orientation).
    """

    points: np.ndarray
    weights: np.ndarray
    descriptors: np.ndarray


@torch.no_grad()
def grasp_field(model: PoseModel | ScoreModel, grasp: core_types.PointCloud, t: float = 0.01) -> GraspFieldView:
    """Query points, weights and descriptors of the grasp cloud O_e (in G) at time ``t``."""
    m = _score_model(model)
    enc = m.encode_grasp(_torch_cloud(grasp, m, "grasp", "G"))
    f, w = m.grasp_field(enc, m.time_embedding(_times(m, t)))
    return GraspFieldView(enc.points.double().cpu().numpy(), w[0].double().cpu().numpy(),
                          f[0].double().cpu().numpy())


@torch.no_grad()
def scene_descriptors(
    model: PoseModel | ScoreModel, scene: core_types.PointCloud, query_xyz: np.ndarray, t: float = 0.01
) -> np.ndarray:
    """The scene field ψ of O_s (in W) at ``query_xyz [Q, 3]`` (W, metres): ``[Q, C, 9]``."""
    m = _score_model(model)
    q = np.asarray(query_xyz, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or len(q) == 0:
        raise ValueError(f"query_xyz must be [Q, 3] with Q >= 1, got {q.shape}")
    enc = m.encode_scene(_torch_cloud(scene, m, "scene", "W"))
    y = torch.as_tensor(q, dtype=m.dtype, device=m.device) - enc.centroid
    batch = torch.zeros(len(q), dtype=torch.long, device=m.device)
    psi = m.scene_field(y, batch, m.time_embedding(_times(m, t)), enc.nodes)
    return psi.double().cpu().numpy()


def invariant_features(descriptors: np.ndarray) -> np.ndarray:
    """Rotation-invariant parts of ``[Q, C, 9]`` descriptors: per channel the l=0 value and the
    norms of the l=1 and l=2 parts, ``[Q, 3C]``."""
    d = np.asarray(descriptors, dtype=np.float64)
    if d.ndim != 3 or d.shape[2] != 9:
        raise ValueError(f"descriptors must be [Q, C, 9], got {d.shape}")
    parts = (d[..., 0], np.linalg.norm(d[..., 1:4], axis=-1), np.linalg.norm(d[..., 4:9], axis=-1))
    return np.concatenate(parts, axis=1)


def descriptor_rgb(descriptors: np.ndarray) -> np.ndarray:
    """Colours ``[Q, 3]`` in [0, 1] for descriptors ``[Q, C, 9]``: the first three principal
    components of their :func:`invariant_features`, each stretched between its 2nd and 98th
    percentile (so points with alike descriptors get alike colours, whatever the pose)."""
    x = invariant_features(descriptors)
    x = x - x.mean(0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    pc = x @ vt[:3].T
    if pc.shape[1] < 3:
        pc = np.pad(pc, ((0, 0), (0, 3 - pc.shape[1])))
    lo, hi = np.percentile(pc, 2, axis=0), np.percentile(pc, 98, axis=0)
    return np.clip((pc - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0)


def translation_grid(half_width: float, n: int, plane: str = "xy") -> np.ndarray:
    """``[n*n, 3]`` offsets [m] on a square grid of ``±half_width`` in a world plane ("xy", "xz", "yz")."""
    axes = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
    if plane not in axes:
        raise ValueError(f"plane must be one of {sorted(axes)}, got {plane!r}")
    if not (isinstance(n, int) and n >= 2) or not half_width > 0:
        raise ValueError(f"need n >= 2 and half_width > 0, got n={n!r}, half_width={half_width!r}")
    u = np.linspace(-half_width, half_width, n)
    a, b = np.meshgrid(u, u, indexing="ij")
    out = np.zeros((n * n, 3))
    out[:, axes[plane][0]], out[:, axes[plane][1]] = a.ravel(), b.ravel()
    return out


@dataclass(frozen=True)
class ScoreField:
    """The model's score at poses ``X_WG`` translated from a centre pose.

    Attributes:
        offsets: ``[N, 3]`` translations from the centre, world frame [m].
        s_omega: ``[N, 3]`` rotational score, body frame rotated into W [1/rad].
        s_v: ``[N, 3]`` translational score in W [1/m] (points to where the density grows).
        t: the diffusion time.
    """

    offsets: np.ndarray
    s_omega: np.ndarray
    s_v: np.ndarray
    t: float

    def toward_centre(self, min_offset: float = 1e-6) -> float:
        """Fraction of the off-centre points whose ``s_v`` points back towards the centre."""
        d = np.linalg.norm(self.offsets, axis=1)
        keep = d > min_offset
        cos = -(self.offsets[keep] * self.s_v[keep]).sum(1) / np.maximum(
            d[keep] * np.linalg.norm(self.s_v[keep], axis=1), 1e-30)
        return float(np.mean(cos > 0))


@torch.no_grad()
def score_field(
    model: PoseModel | ScoreModel,
    scene: core_types.PointCloud,
    grasp: core_types.PointCloud,
    X_WG: np.ndarray,
    offsets: np.ndarray,
    t: float = 0.05,
) -> ScoreField:
    """Evaluate the score at ``X_WG`` translated by each of ``offsets [N, 3]`` (W) at time ``t``."""
    m = _score_model(model)
    X0 = np.asarray(X_WG, dtype=np.float64)
    off = np.asarray(offsets, dtype=np.float64)
    if X0.shape != (4, 4) or off.ndim != 2 or off.shape[1] != 3:
        raise ValueError(f"X_WG must be [4, 4] and offsets [N, 3], got {X0.shape}, {off.shape}")
    X = np.repeat(X0[None], len(off), axis=0)
    X[:, :3, 3] += off
    enc = m.encode_scene(_torch_cloud(scene, m, "scene", "W"))
    genc = m.encode_grasp(_torch_cloud(grasp, m, "grasp", "G"))
    s_w, s_v = m.score(torch.as_tensor(X, dtype=m.dtype, device=m.device), _times(m, t, len(X)), enc, genc)
    R = X0[:3, :3]
    return ScoreField(off, s_w.double().cpu().numpy() @ R.T, s_v.double().cpu().numpy() @ R.T, float(t))


@dataclass(frozen=True)
class Denoising:
    """One proposal call with its sampler paths.

    Attributes:
        proposals: what :meth:`PoseModel.propose` returns for the same inputs and seed.
        path: ``[S, P, 4, 4]`` every particle's pose before the first and after every step.
        index: ``[K]`` particles returned, best first (``path[-1, index]`` is ``proposals.X_WG`` before
            the final re-orthonormalisation of the rotations, within 1e-12; a refining model's
            proposals are those poses refined, :mod:`~manip_system.learning.refine`).
    """

    proposals: core_types.PoseProposals
    path: np.ndarray
    index: np.ndarray


def denoising_paths(
    model: PoseModel, scene: core_types.PointCloud, grasp: core_types.PointCloud, num_samples: int = 10,
    seed: int = 0,
) -> Denoising:
    """Propose like ``model.propose(scene, grasp, num_samples, seed)`` and keep every particle's path."""
    m = _score_model(model)
    path: list[torch.Tensor] = []
    X, scores, info = sample_poses(
        m, _torch_cloud(scene, m, "scene", "W"), _torch_cloud(grasp, m, "grasp", "G"), int(num_samples),
        model.sampler, model.kernel, int(seed), trajectory=path, templates=model.templates)
    props = _refined(model, core_types.PoseProposals(X_WG=X, scores=scores, stage=model.stage, info=info),
                     scene.xyz, grasp.xyz)
    return Denoising(props, torch.stack(path).numpy(), np.asarray(props.info["index"]))


def propose_moved(
    model: PoseModel, scene: core_types.PointCloud, grasp: core_types.PointCloud, X_delta: np.ndarray,
    num_samples: int = 10, seed: int = 0,
) -> core_types.PoseProposals:
    """Proposals for the moved scene ``X_delta · scene``, sampled from ``X_delta`` times the initial
    poses ``model.propose(scene, ...)`` starts from, with the same noise (same ``seed``).

    With ``X_delta`` the identity this is ``model.propose(scene, grasp, num_samples, seed)``; for a
    bi-equivariant model and sampler it is ``X_delta · model.propose(scene, ...)`` up to rounding.
    """
    m = _score_model(model)
    D = np.asarray(X_delta, dtype=np.float64)
    if D.shape != (4, 4):
        raise ValueError(f"X_delta must be [4, 4], got {D.shape}")
    se3.check_pose(torch.as_tensor(D), name="X_delta")
    cfg = model.sampler
    original = _torch_cloud(scene, m, "scene", "W")  # the initial poses come from its frame
    moved = _torch_cloud(scene.transformed(D, "W"), m, "scene", "W")
    g = _torch_cloud(grasp, m, "grasp", "G")
    gen = torch.Generator().manual_seed(int(seed))
    P = max(int(num_samples), cfg.num_particles)
    with torch.no_grad():
        enc, genc = m.encode_scene(moved), m.encode_grasp(g)
    X0 = torch.as_tensor(D) @ initial_poses(original.xyz, P, cfg.init_margin, gen)
    X, s_w, s_v = langevin(m, enc, genc, X0, cfg, model.kernel, gen, scene_xyz=moved.xyz, grasp_xyz=g.xyz)
    idx, scores, info = rank_samples(
        m, enc, X, s_w, s_v, moved.xyz, g.xyz, int(num_samples), cfg, model.kernel, model.templates
    )
    info.update(index=idx.tolist())
    props = core_types.PoseProposals(X_WG=X[idx].numpy(), scores=scores.numpy(), stage=model.stage, info=info)
    return _refined(model, props, moved.xyz.double().numpy(), g.xyz.double().numpy())


def _refined(model: PoseModel, proposals: core_types.PoseProposals, scene_xyz_W: np.ndarray,
             grasp_xyz_G: np.ndarray) -> core_types.PoseProposals:
    """``proposals`` refined as ``model.propose`` refines them (a model with patches, refining)."""
    if model.patches is None or model.refine == "off":
        return proposals
    return refined_proposals(proposals, np.asarray(scene_xyz_W, dtype=np.float64), model.patches,
                             alternate=model.refine == "alternate", grasp_xyz_G=grasp_xyz_G)


def rigid_motion(angle_deg: float, axis: tuple[float, float, float], translation: tuple[float, float, float]) -> np.ndarray:
    """``[4, 4]`` rotation by ``angle_deg`` degrees about ``axis`` (through W's origin), then ``translation`` [m]."""
    a = np.asarray(axis, dtype=np.float64)
    if a.shape != (3,) or np.linalg.norm(a) == 0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    w = torch.as_tensor(a / np.linalg.norm(a) * np.radians(angle_deg))
    X = np.eye(4)
    X[:3, :3] = se3.so3_exp(w).numpy()
    X[:3, 3] = np.asarray(translation, dtype=np.float64)
    return X


def pose_errors(X_a: np.ndarray, X_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise errors of ``[K, 4, 4]`` pose lists: (translation [K] m, rotation angle [K] rad)."""
    A, B = np.asarray(X_a, dtype=np.float64), np.asarray(X_b, dtype=np.float64)
    if A.shape != B.shape or A.ndim != 3 or A.shape[1:] != (4, 4):
        raise ValueError(f"need two [K, 4, 4] arrays of one shape, got {A.shape}, {B.shape}")
    dp = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    cos = (np.einsum("kij,kij->k", A[:, :3, :3], B[:, :3, :3]) - 1) / 2
    return dp, np.arccos(np.clip(cos, -1.0, 1.0))


def nearest_pose_errors(X: np.ndarray, targets: np.ndarray, rotation_unit: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``X [K, 4, 4]``, the errors (m, rad) to the nearest of ``targets [T, 4, 4]``,
    nearest by ``translation + rotation_unit · angle`` (0.1 m per rad)."""
    X, T = np.asarray(X, dtype=np.float64), np.asarray(targets, dtype=np.float64)
    K, N = len(X), len(T)
    dp, da = pose_errors(np.repeat(X, N, 0), np.tile(T, (K, 1, 1)))
    dp, da = dp.reshape(K, N), da.reshape(K, N)
    j = np.argmin(dp + rotation_unit * da, axis=1)
    return dp[np.arange(K), j], da[np.arange(K), j]


@dataclass(frozen=True)
class EquivarianceCheck:
    """Proposals in a scene and in the same scene moved by ``X_delta`` (see :func:`equivariance_report`).

    Attributes:
        X_delta: ``[4, 4]`` the rigid motion of the scene.
        reference: ``propose(scene)``.
        matched: :func:`propose_moved`: the moved scene, from the moved initial poses, same noise.
        plain: ``propose(X_delta · scene)``: the moved scene, from its own initial poses.
    """

    X_delta: np.ndarray
    reference: core_types.PoseProposals
    matched: core_types.PoseProposals
    plain: core_types.PoseProposals

    @property
    def expected(self) -> np.ndarray:
        """``[K, 4, 4]`` where a bi-equivariant model's proposals go: ``X_delta · reference``."""
        return self.X_delta @ self.reference.X_WG

    def summary(self) -> dict:
        """JSON-ready: ``matched`` against ``expected`` rank by rank (``max_translation_m``,
        ``max_angle_deg``); ``plain`` against the nearest of ``expected`` (``top1_translation_m``,
        ``top1_angle_deg``, ``fraction_within_1cm_5deg`` of its candidates)."""
        dp, da = pose_errors(self.matched.X_WG, self.expected)
        pp, pa = nearest_pose_errors(self.plain.X_WG, self.expected)
        return {
            "matched": {"max_translation_m": float(dp.max()), "max_angle_deg": float(np.degrees(da.max()))},
            "plain": {"top1_translation_m": float(pp[0]), "top1_angle_deg": float(np.degrees(pa[0])),
                      "fraction_within_1cm_5deg": float(np.mean((pp <= 0.01) & (pa <= np.radians(5.0))))},
        }


def equivariance_report(
    model: PoseModel, scene: core_types.PointCloud, grasp: core_types.PointCloud, X_delta: np.ndarray,
    num_samples: int = 10, seed: int = 0, *, reference: core_types.PoseProposals | None = None,
) -> EquivarianceCheck:
    """Propose in ``scene`` and in ``X_delta · scene`` (both ways, same seed) to measure how the
    proposals follow the scene; ``.summary()`` has the numbers.

    Args:
        reference: ``model.propose(scene, grasp, num_samples, seed)`` when already computed (saves a call).
    """
    D = np.asarray(X_delta, dtype=np.float64)
    if reference is None:
        reference = model.propose(scene, grasp, num_samples, seed)
    if len(reference) != num_samples:
        raise ValueError(f"reference has {len(reference)} proposals, expected num_samples={num_samples}")
    return EquivarianceCheck(
        D,
        reference,
        propose_moved(model, scene, grasp, D, num_samples, seed),
        model.propose(scene.transformed(D, "W"), grasp, num_samples, seed),
    )
