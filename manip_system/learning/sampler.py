"""Sampling gripper poses from a score model: annealed Langevin dynamics on SE(3), and ranking.

Sampler. ``P`` particles start from broad noise: rotations uniform (Haar), positions of G uniform in
the scene cloud's axis-aligned bounding box grown by :attr:`SamplerConfig.init_margin`. Along the
decreasing schedule (:class:`~manip_system.learning.schedules.SamplerStage`, t ≈ 1 → 0.01) every
particle moves in its body frame,

    X ← X · exp(ξ),   ξ_ω = c a_ω s_ω + √(k a_ω) z_ω,   ξ_v = c a_v s_v + √(k a_v) z_v,

with ``(s_ω, s_v)`` the model's body-frame score at t and ``z ~ N(0, I)``. Step sizes are
preconditioned by the kernel's own variances, ``var_ω(t) = 2ε(t)`` (IGSO(3) per-axis variance,
rad²) and ``var_v(t) = σ(t)²`` (m²), so rotation and translation move at their own scales:

- ``method="langevin"`` (annealed Langevin dynamics): at every time, ``a = λ·var(t)``,
  ``λ = step_scale``, c = 1, k = 2 (times ``noise_scale²``);
- ``method="reverse_sde"`` (the reverse-time SDE of the forward kernel, Euler–Maruyama): one step
  per interval [t', t] of the schedule, ``a = var(t) − var(t')``, c = 1, k = 1;
- ``method="ode"`` (the probability-flow ODE): the same a, c = ½, no noise.

Drifts are clipped to ``max_rotation_step`` rad and ``max_translation_steps · σ(t)`` m (a safety net
against wild scores far from the data). A last noise-free stage takes ``final_steps`` gradient
steps ``a = final_step_scale · var(t_end)`` at the last time. One scene encoding and one grasp
encoding serve every step and every particle (one batched ``score`` call per step).

Two schedules are provided: :data:`FAST`, the default of
:class:`~manip_system.learning.pose_model.PoseModel` (reverse SDE, 39 steps + 10 noise-free), and
:data:`FULL` (annealed Langevin, 500 + 50). The reverse SDE injects only the variance the kernel
sheds (its noise adds up to σ(1) in total), while annealed Langevin re-injects ``2λ·var(t)`` at
every time; with a learned score that is weak far from the demonstrations, Langevin particles with
large λ drift away from the scene (measured: λ = 0.05 over 500 steps leaves most of them > 0.3 m
away, λ = 0.01 keeps them), which is why FULL uses λ = 0.01. :func:`compare_samplers` measures one
schedule against the other; against an exact score both find every mode (tests).

Ranking. A sample's ranking score is the density of its cluster, the fraction ``f`` of all
samples within ``cluster_translation`` (1 cm) and ``cluster_rotation_deg`` (5°) of it (itself
included), plus a bonus for a small final score: with ``r`` the sample's score residual
(:func:`score_residual`, ``√(2ε(t)) |s_ω| + σ(t) |s_v|`` at the last time, about 0 at a mode of the
learned density) and ``ρ = r / median(r)`` over the samples near the scene, the score is
``(f + w · (c − min(ρ, c))) / (1 + w · c)`` in (0, 1], ``w`` = :attr:`SamplerConfig.residual_weight`
and ``c`` = :attr:`SamplerConfig.residual_cap`. Density alone prefers tight clusters on spurious
modes over a valid family spread along a continuous degree of freedom (a bottle's cap grasped at any
yaw); the residual bonus moved 8 of 210 held-out top-1 choices from wrong to right and none the
other way (shipped checkpoints, 4 models, 5 splits, 2 seeds; README). A model with demonstration
templates (:mod:`~manip_system.learning.templates`) adds a third term, ``γ (c − min(E / median E,
c))`` with E the template energy (how unlike every demonstration the scene looks from the sample)
and γ = :attr:`SamplerConfig.template_weight`, and the denominator grows by ``γ c``. On the same
final particles of 240 held-out calls (4 models, 5 splits, 2 seeds) it raised the top-1 hit rate
from 0.28 to 0.33: 17 choices from wrong to right, 5 from right to wrong (README). Samples are then
taken
greedily by that score, skipping any within the cluster tolerance of one already taken (one
representative per mode); when fewer than K modes exist, the skipped samples follow with their score
minus 1 (so scores ≤ 0 mark duplicates of a better one). Samples whose grasp cloud stays farther
than :attr:`SamplerConfig.max_contact_gap` from the scene cloud (:func:`contact_gaps`; lost samples
floating off the scene) lose 2 more and rank last. Given the floor (the table top, which the scene
cloud is cropped above: its height in W or any plane, :mod:`manip_system.core.floor`; the pose
model passes the plane it finds in the scene cloud, :mod:`manip_system.learning.support`), samples whose grasp cloud goes
through it lose 2 as well, and during sampling such particles are turned over about their contact
point (:func:`turned_over`, at t <= :attr:`SamplerConfig.floor_turn_t`): on the raised, tilted
trays of 10 held-out all-combined scenes, 10-31 of the bottle place model's 32 particles hung under
the tray's plate, the gripper through the table (offline top-1 0.45 blind, 0.55 told the floor).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import torch

from manip_system.core.floor import Floor, as_floor, floor_clear
from manip_system.learning import se3
from manip_system.learning.diffusion import KernelConfig
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.schedules import SamplerStage, sampler_schedule
from manip_system.learning.templates import DemoTemplates, template_match, transferred_approach

Tensor = torch.Tensor


class ScoreFunction(Protocol):
    """What the sampler needs from a model (:class:`~manip_system.learning.score_model.ScoreModel`)."""

    dtype: torch.dtype
    device: torch.device

    def encode_scene(self, scene: PointCloud) -> object: ...

    def encode_grasp(self, grasp: PointCloud) -> object: ...

    def score(
        self, X: Tensor, t: Tensor, encoding: object, grasp: object
    ) -> tuple[Tensor, Tensor]: ...


def _fast_stages() -> tuple[SamplerStage, ...]:
    return (SamplerStage(t_start=1.0, t_end=0.01, n_steps=40),)


@dataclass(frozen=True)
class SamplerConfig:
    """Annealed Langevin schedule and ranking settings.

    Attributes:
        stages: the decreasing time schedule (consecutive stages).
        method: "langevin" (annealed Langevin, step ``λ·var(t)`` at every time), "reverse_sde"
            (the reverse-time SDE, one step per interval sized by the kernel variance shed in it,
            ``var(t_i) − var(t_{i+1})``), or "ode" (the probability-flow ODE: half that drift,
            no noise). ``var`` is 2ε(t) for rotation and σ(t)² for translation.
        step_scale: λ, the step as a fraction of the kernel variance at t (0 < λ <= 1).
        noise_scale: multiplies the Langevin noise (1 = exact Langevin; < 1 = lower temperature).
        final_steps: noise-free steps at the last time (0 disables the stage).
        final_step_scale: λ of the noise-free stage.
        num_particles: samples drawn per call (at least the number of candidates asked for).
        init_margin: growth of the scene's bounding box for the initial positions [m].
        max_rotation_step: clip on the rotational drift per step [rad].
        max_translation_steps: clip on the translational drift per step, in units of σ(t).
        cluster_translation: ranking cluster radius in translation [m].
        cluster_rotation_deg: ranking cluster radius in rotation [degrees].
        residual_weight: weight w of the ranking's small-residual bonus (0 = density only).
        residual_cap: cap c on the relative residual ρ in that bonus (ρ above it earns nothing),
            and on the relative template energy in the next one.
        template_weight: weight γ of the ranking's small-template-energy bonus, used when the
            model has demonstration templates (:mod:`~manip_system.learning.templates`; 0 = off).
        max_contact_gap: ranking demotes a sample whose grasp cloud, placed at the sample, comes
            no closer than this to the scene cloud [m] (0 disables): every demonstrated pose has
            its gripper or held object within 1-3.5 cm of the scene, while lost samples float
            tens of cm away.
        reference: the point of G about which steps are taken and preconditioned: "contact"
            (per particle, the contact-weighted centroid of the grasp cloud at the particle's
            pose, :func:`contact_centroids`, where training draws its reference points) or
            "origin" (G's origin).
        contact_radius: radius of the contact weighting [m] (as training's
            :attr:`~manip_system.learning.diffusion.DiffusionConfig.contact_radius`).
        reference_points: at most this many grasp points (a regular stride) weigh the centroids.
        floor_turn_t: when the floor is known (``floor_z``), the particles whose grasp cloud goes
            through it are turned over (:func:`turned_over`) before every step at times t up to
            this (0 disables; the last stage's noise-free steps are not turned).
    """

    stages: tuple[SamplerStage, ...] = field(default_factory=_fast_stages)
    method: Literal["langevin", "reverse_sde", "ode"] = "reverse_sde"
    step_scale: float = 0.5
    noise_scale: float = 1.0
    final_steps: int = 10
    final_step_scale: float = 0.5
    num_particles: int = 32
    init_margin: float = 0.05
    max_rotation_step: float = 0.5
    max_translation_steps: float = 3.0
    cluster_translation: float = 0.01
    cluster_rotation_deg: float = 5.0
    residual_weight: float = 0.1
    residual_cap: float = 3.0
    template_weight: float = 0.5
    max_contact_gap: float = 0.06
    reference: Literal["contact", "origin"] = "contact"
    contact_radius: float = 0.03
    reference_points: int = 64
    floor_turn_t: float = 0.3

    def __post_init__(self) -> None:
        if len(self.stages) == 0 or not all(isinstance(s, SamplerStage) for s in self.stages):
            raise ValueError("SamplerConfig.stages must hold at least one SamplerStage")
        sampler_schedule(self.stages)  # validates the order of the stages
        if self.method not in ("langevin", "reverse_sde", "ode"):
            raise ValueError(
                f"SamplerConfig.method must be 'langevin', 'reverse_sde' or 'ode', got {self.method!r}"
            )
        for name in ("step_scale", "final_step_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0 < v <= 1:
                raise ValueError(f"SamplerConfig.{name} must be in (0, 1], got {v!r}")
        for name in (
            "noise_scale",
            "init_margin",
            "max_rotation_step",
            "max_translation_steps",
            "cluster_translation",
            "cluster_rotation_deg",
            "residual_weight",
            "residual_cap",
            "template_weight",
            "max_contact_gap",
            "floor_turn_t",
        ):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            zero_ok = (
                "noise_scale", "init_margin", "max_contact_gap", "residual_weight", "template_weight",
                "floor_turn_t",
            )
            if not ok or v < 0 or (v == 0 and name not in zero_ok):
                raise ValueError(f"SamplerConfig.{name} must be a finite number > 0, got {v!r}")
        if self.reference not in ("contact", "origin"):
            raise ValueError(
                f"SamplerConfig.reference must be 'contact' or 'origin', got {self.reference!r}"
            )
        r = self.contact_radius
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise ValueError(f"SamplerConfig.contact_radius must be a finite number > 0, got {r!r}")
        for name, lo in (("final_steps", 0), ("num_particles", 1), ("reference_points", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"SamplerConfig.{name} must be an integer >= {lo}, got {v!r}")

    @property
    def t_end(self) -> float:
        return float(self.stages[-1].t_end)

    @property
    def num_evaluations(self) -> int:
        """Score evaluations per call (each batched over the particles)."""
        return len(self.step_times()) + self.final_steps

    def step_times(self) -> list[tuple[float, float]]:
        """``(t, t_next)`` of every annealed step: ``(t, t)`` for each time (Langevin), or each
        decreasing pair of consecutive times of the joined stages (reverse SDE, ODE)."""
        times = torch.cat(sampler_schedule(self.stages)).tolist()
        if self.method == "langevin":
            return [(t, t) for t in times]
        return [(a, b) for a, b in zip(times[:-1], times[1:]) if b < a]


#: Default: the reverse-time SDE over 40 times from t = 1 to 0.01 (39 steps) and 10 noise-free
#: steps (49 score evaluations).
FAST = SamplerConfig()
#: The full annealed Langevin schedule: 500 times from t = 1 to 0.01 (λ = 0.01) and 50 noise-free
#: steps (550 score evaluations).
FULL = SamplerConfig(
    stages=(SamplerStage(t_start=1.0, t_end=0.01, n_steps=500),),
    method="langevin",
    step_scale=0.01,
    final_steps=50,
)


def scene_frame(scene_xyz: Tensor) -> Tensor:
    """``[4, 4]`` frame of a cloud that moves with it: origin at the centroid, axes the principal
    axes (largest spread first), each signed so the cloud's third moment along it is >= 0, the
    third completing a right-handed frame. For ``X·cloud`` it is ``X`` times the frame of the cloud
    (up to rounding, away from ties in spread or skew)."""
    xyz = scene_xyz.detach().to("cpu", torch.float64)
    c = xyz.mean(0)
    d = xyz - c
    _, V = torch.linalg.eigh(d.T @ d / max(1, d.shape[0]))
    V = V.flip(-1)  # descending spread
    skew = ((d @ V) ** 3).sum(0)
    V = V * torch.where(skew < 0, -1.0, 1.0).to(V)
    V[:, 2] = torch.linalg.cross(V[:, 0], V[:, 1], dim=-1)
    return se3.make_pose(V, c)


def initial_poses(scene_xyz: Tensor, n: int, margin: float, generator: torch.Generator) -> Tensor:
    """Broad initial noise: ``[n, 4, 4]`` float64 poses, rotations uniform, positions uniform in
    the scene's box grown by ``margin`` [m], the box aligned with :func:`scene_frame`. Draws:
    rotations, then positions (CPU). The draws are made in the scene's own frame, so a moved scene
    gets the moved initial poses for the same generator state, and with an equivariant score the
    same seed gives the moved proposals."""
    F = scene_frame(scene_xyz)
    local = se3.apply(se3.inverse(F), scene_xyz.detach().to("cpu", torch.float64))
    lo, hi = local.amin(0) - margin, local.amax(0) + margin
    R = se3.random_rotation(n, generator=generator, dtype=torch.float64, device="cpu")
    u = torch.rand(n, 3, generator=generator, dtype=torch.float64)
    return F @ se3.make_pose(R, lo + u * (hi - lo))


def _clip(x: Tensor, limit: Tensor | float) -> Tensor:
    norm = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    lim = torch.as_tensor(limit, dtype=x.dtype)
    return x * torch.clamp(lim / norm.clamp_min(1e-30), max=1.0)


def _thin(xyz: Tensor, max_points: int) -> Tensor:
    g = xyz.detach().to("cpu", torch.float64)
    return g[:: max(1, math.ceil(g.shape[0] / max_points))]


def contact_centroids(X: Tensor, tree: object, grasp_xyz: Tensor, radius: float) -> Tensor:
    """``[P, 3]`` contact-weighted centroid (in G) of the grasp cloud placed at each pose.

    Each grasp point weighs the number of scene points within ``radius`` of it, as training draws
    its reference points (:func:`~manip_system.learning.diffusion.sample_reference_points`); a
    pose touching nothing weighs its points by ``exp(−((d − d_min)/radius)²)``, d the distance
    to the scene, so its centroid sits on the side nearest the scene.

    Args:
        X: ``[P, 4, 4]`` poses X_WG (float64).
        tree: a ``scipy.spatial.cKDTree`` of the scene cloud in W.
        grasp_xyz: ``[M, 3]`` grasp points in G (float64, CPU).
        radius: contact radius [m].
    """
    P, M = X.shape[0], grasp_xyz.shape[0]
    p = (torch.einsum("pij,mj->pmi", X[:, :3, :3], grasp_xyz) + X[:, None, :3, 3]).reshape(-1, 3)
    pts = p.numpy()
    # one worker: for the ~2000 queries of a step, scipy's per-call threads cost more than they
    # save (measured 0.27 s against 0.37 s over the 49 steps of a bottle place call, 2 cores)
    w = torch.as_tensor(
        tree.query_ball_point(pts, r=radius, return_length=True, workers=1), dtype=torch.float64
    ).reshape(P, M)
    empty = w.sum(1) == 0
    if bool(empty.any()):
        rows = torch.nonzero(empty).flatten()
        d, _ = tree.query(p.reshape(P, M, 3)[rows].reshape(-1, 3).numpy(), workers=1)
        d = torch.as_tensor(d, dtype=torch.float64).reshape(len(rows), M)
        w[rows] = torch.exp(-(((d - d.amin(1, keepdim=True)) / radius) ** 2))
    return (w @ grasp_xyz) / w.sum(1, keepdim=True)


def _about(x_c: Tensor) -> Tensor:
    """``[P, 4, 4]`` translations by ``x_c [P, 3]``."""
    T = torch.eye(4, dtype=x_c.dtype).repeat(x_c.shape[0], 1, 1)
    T[:, :3, 3] = x_c
    return T


def turned_over(X: Tensor, grasp_xyz: Tensor, floor_z: Floor | float, tree: object | None = None,
                ref_xyz: Tensor | None = None, radius: float = 0.03) -> Tensor:
    """``X [P, 4, 4]`` with every pose whose grasp cloud ``grasp_xyz [M, 3]`` (in G) goes through
    the floor (a height in W or a :class:`~manip_system.core.floor.Floor`,
    :func:`~manip_system.core.floor.floor_clear`) turned by π about an axis along the floor
    through its contact point: the :func:`contact_centroids` of ``ref_xyz`` against the scene's
    ``tree`` (without a tree, the grasp cloud's centroid). The axis lies along the floor and across
    z_G, so z_G's part along the floor's normal changes sign: a held object hanging under a plate
    with the gripper through the table stands on it instead, from the same contact."""
    floor = as_floor(floor_z)
    clear = floor_clear(X.numpy(), grasp_xyz.numpy(), floor)
    rows = torch.as_tensor(np.flatnonzero(~clear))
    if len(rows) == 0:
        return X
    X = X.clone()
    Xr = X[rows]
    x_c = (contact_centroids(Xr, tree, ref_xyz, radius) if tree is not None and ref_xyz is not None
           else grasp_xyz.mean(0).expand(len(rows), 3))
    p_c = torch.einsum("pij,pj->pi", Xr[:, :3, :3], x_c) + Xr[:, :3, 3]
    e_n = torch.as_tensor(floor.normal, dtype=torch.float64)
    u = torch.linalg.cross(Xr[:, :3, 2], e_n.expand_as(p_c), dim=-1)
    # z_G along the normal: any axis along the floor turns it over; x_G's part along the floor
    # keeps the turn moving with the pose (x_G is then across the normal)
    x_along = Xr[:, :3, 0] - (Xr[:, :3, 0] @ e_n)[:, None] * e_n
    n = u.norm(dim=-1, keepdim=True)
    u = torch.where(n > 1e-6, u / n.clamp(min=1e-12), x_along / x_along.norm(dim=-1, keepdim=True).clamp(min=1e-12))
    R = 2 * u[:, :, None] * u[:, None, :] - torch.eye(3, dtype=torch.float64)  # rotation by π about u
    T = torch.eye(4, dtype=torch.float64).repeat(len(rows), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = p_c - torch.einsum("pij,pj->pi", R, p_c)
    X[rows] = T @ Xr
    return X


@torch.no_grad()
def langevin(
    model: ScoreFunction,
    encoding: object,
    grasp: object,
    X: Tensor,
    config: SamplerConfig,
    kernel: KernelConfig,
    generator: torch.Generator,
    *,
    scene_xyz: Tensor | None = None,
    grasp_xyz: Tensor | None = None,
    trajectory: list[Tensor] | None = None,
    floor_z: Floor | float | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Run the annealed Langevin schedule from poses ``X [P, 4, 4]`` (float64, CPU).

    Every step is taken about a reference point x_c of G, ``X ← X·T(x_c)·exp(η)·T(x_c)⁻¹``, with
    ``η = (a_ω s_ω^c + noise, a_v s_v + noise)`` and ``s_ω^c = s_ω − x_c × s_v`` the rotational
    score about x_c. The kernel variances (2ε, σ²) that precondition the step are those of the
    training kernel about its reference point; taken about G's origin instead, a place pose whose
    contacts lie 15 cm below G has its rotation pushed by ``2ε · x_c × s_v``, which measured
    larger than the rotational score itself and stopped the rotation from converging.

    Args:
        model: the score model (or a stand-in with the same ``score``).
        encoding: ``model.encode_scene`` of the scene (reused for every step).
        grasp: ``model.encode_grasp`` of the grasp cloud (reused for every step).
        X: initial poses; not modified.
        config: the schedule and :attr:`SamplerConfig.reference`.
        kernel: the training kernel (ε(t), σ(t)).
        generator: CPU generator for the Langevin noise.
        scene_xyz: ``[N, 3]`` scene cloud in W; with ``grasp_xyz`` (``[M, 3]`` in G) it gives the
            contact reference points. Without them, or with ``reference="origin"``, x_c = 0.
        trajectory: if given, the poses ``[P, 4, 4]`` before the first and after every step are
            appended to it (for inspecting the denoising paths).
        floor_z: the floor (a height in W or a plane), or None: with it (and ``grasp_xyz``), particles through
            the floor are turned over before the steps at t <= :attr:`SamplerConfig.floor_turn_t`.

    Returns:
        ``(X [P, 4, 4] float64, s_omega [P, 3], s_v [P, 3])``: final poses and the last score
        (``s_omega`` about the last reference point).
    """
    X = X.to(torch.float64).clone()
    P = X.shape[0]
    dev, dt = model.device, model.dtype
    tree = g_ref = None
    if config.reference == "contact" and scene_xyz is not None and grasp_xyz is not None:
        from scipy.spatial import cKDTree

        tree = cKDTree(scene_xyz.detach().to("cpu", torch.float64).numpy())
        g_ref = _thin(grasp_xyz, config.reference_points)

    def var(t: float) -> tuple[float, float]:
        """Kernel variances at t: rotation 2ε(t) [rad²], translation σ(t)² [m²]."""
        tt = torch.tensor(t, dtype=torch.float64)
        return 2 * float(kernel.eps(tt)), float(kernel.sigma(tt)) ** 2

    def step(
        t: float, a_w: float, a_v: float, drift: float, noise_var: float
    ) -> tuple[Tensor, Tensor]:
        """X ← X·T·exp(drift·a·s + √(noise_var·a)·z)·T⁻¹ per component, a = (a_w, a_v)."""
        nonlocal X
        tt = torch.full((P,), t, dtype=torch.float64)
        s_w, s_v = model.score(X.to(dev, dt), tt.to(dev, dt), encoding, grasp)
        s_w, s_v = s_w.detach().to("cpu", torch.float64), s_v.detach().to("cpu", torch.float64)
        if tree is not None:
            x_c = contact_centroids(X, tree, g_ref, config.contact_radius)
            s_w = s_w - torch.linalg.cross(x_c, s_v, dim=-1)
        sig = math.sqrt(var(t)[1])
        xi_w = _clip(drift * a_w * s_w, config.max_rotation_step)
        xi_v = _clip(drift * a_v * s_v, config.max_translation_steps * sig)
        if noise_var > 0:
            z = torch.randn(P, 6, generator=generator, dtype=torch.float64)
            xi_w = xi_w + math.sqrt(noise_var * a_w) * z[:, :3]
            xi_v = xi_v + math.sqrt(noise_var * a_v) * z[:, 3:]
        dX = se3.se3_exp(torch.cat((xi_w, xi_v), dim=-1))
        if tree is not None:
            T = _about(x_c)
            dX = T @ dX @ se3.inverse(T)
        X = X @ dX
        if trajectory is not None:
            trajectory.append(X.clone())
        return s_w, s_v

    if trajectory is not None:
        trajectory.append(X.clone())

    g_all = None if grasp_xyz is None else grasp_xyz.detach().to("cpu", torch.float64)
    s_w = s_v = torch.zeros(P, 3, dtype=torch.float64)
    n2 = config.noise_scale**2
    for t, t_next in config.step_times():
        if floor_z is not None and g_all is not None and t <= config.floor_turn_t:
            X = turned_over(X, g_all, floor_z, tree, g_ref, config.contact_radius)
        (w0, v0), (w1, v1) = var(t), var(t_next)
        if config.method == "langevin":
            lam = config.step_scale
            s_w, s_v = step(t, lam * w0, lam * v0, 1.0, 2 * n2)
        elif config.method == "reverse_sde":  # sized by the variance the kernel sheds in [t', t]
            s_w, s_v = step(t, w0 - w1, v0 - v1, 1.0, n2)
        else:  # probability-flow ODE
            s_w, s_v = step(t, w0 - w1, v0 - v1, 0.5, 0.0)
    w, v = var(config.t_end)
    lam = config.final_step_scale
    for _ in range(config.final_steps):
        s_w, s_v = step(config.t_end, lam * w, lam * v, 1.0, 0.0)
    # re-orthonormalise the rotations (float64 drift over hundreds of products is ~1e-14)
    U, _, Vh = torch.linalg.svd(X[:, :3, :3])
    X[:, :3, :3] = U @ Vh
    return X, s_w, s_v


def pairwise_close(X: Tensor, translation: float, rotation_rad: float) -> Tensor:
    """``[P, P]`` bool: pose pairs within ``translation`` [m] and ``rotation_rad`` of each other."""
    d_t = torch.cdist(X[:, :3, 3], X[:, :3, 3])
    R = X[:, :3, :3]
    cos = ((torch.einsum("aij,bij->ab", R, R) - 1) / 2).clamp(-1, 1)
    return (d_t <= translation) & (torch.arccos(cos) <= rotation_rad)


def contact_gaps(X: Tensor, scene_xyz: Tensor, grasp_xyz: Tensor, max_points: int = 256) -> Tensor:
    """``[P]`` closest distance [m] between the grasp cloud placed at each ``X [P, 4, 4]`` and the
    scene (``scene_xyz [N, 3]`` in W, ``grasp_xyz [M, 3]`` in G; the grasp cloud is thinned to at
    most ``max_points`` by a regular stride)."""
    from scipy.spatial import cKDTree

    g = _thin(grasp_xyz, max_points)
    p = torch.einsum("pij,mj->pmi", X[:, :3, :3], g) + X[:, None, :3, 3]
    tree = cKDTree(scene_xyz.detach().to("cpu", torch.float64).numpy())
    d, _ = tree.query(p.reshape(-1, 3).numpy(), workers=torch.get_num_threads())
    return torch.as_tensor(d, dtype=torch.float64).reshape(X.shape[0], -1).amin(1)


def score_residual(s_omega: Tensor, s_v: Tensor, t: float, kernel: KernelConfig) -> Tensor:
    """``[P]`` variance-weighted size of scores ``s_omega, s_v [P, 3]`` at time t,
    ``√(2ε(t)) |s_ω| + σ(t) |s_v|``: dimensionless, about 0 at a mode of the learned density and
    of order 1 one kernel spread away from one."""
    tt = torch.tensor(float(t), dtype=torch.float64)
    a_w, a_v = math.sqrt(2 * float(kernel.eps(tt))), float(kernel.sigma(tt))
    return a_w * s_omega.to(torch.float64).norm(dim=-1) + a_v * s_v.to(torch.float64).norm(dim=-1)


def _relative(x: Tensor, far: Tensor, cap: float) -> Tensor:
    """``min(x / median(x), cap)``, the median over the samples not ``far`` (all when every one is)."""
    x = x.to(torch.float64)
    med = float(x[~far].median()) if bool((~far).any()) else float(x.median())
    return (x / med if med > 0 else torch.zeros_like(x)).clamp(max=cap)


def rank(
    X: Tensor,
    residual: Tensor,
    k: int,
    config: SamplerConfig,
    gaps: Tensor | None = None,
    energy: Tensor | None = None,
    through_floor: Tensor | None = None,
) -> tuple[Tensor, Tensor, dict]:
    """Rank samples by cluster density, score residual and template energy (see the module
    docstring); keep ``k``.

    Args:
        X: ``[P, 4, 4]`` samples (float64).
        residual: ``[P]`` their :func:`score_residual` at the last time.
        k: candidates to return (<= P).
        config: cluster tolerances, bonuses and :attr:`SamplerConfig.max_contact_gap`.
        gaps: optional ``[P]`` :func:`contact_gaps` [m]; samples beyond the gap limit rank after
            every sample within it (their score minus 2).
        energy: optional ``[P]`` :func:`~manip_system.learning.templates.template_energy`; a
            sample earns ``γ (c − min(E / median E, c))`` more (γ =
            :attr:`SamplerConfig.template_weight`), the median over samples within the gap limit.
        through_floor: optional ``[P]`` bool, samples whose grasp cloud goes through the floor
            (:func:`~manip_system.core.floor.floor_clear`); they lose 2 as well and rank after every
            sample that does not. They leave the medians and every other sample's score as they are.

    Returns:
        ``(index [k] into X, scores [k] non-increasing, info)``; info has ``distinct`` (modes
        found among the samples) and ``density`` (cluster fraction of the top candidate).
    """
    P = X.shape[0]
    if not 1 <= k <= P:
        raise ValueError(f"k must be in [1, {P}], got {k}")
    if tuple(residual.shape) != (P,):
        raise ValueError(f"residual must be [{P}] like X, got {tuple(residual.shape)}")
    close = pairwise_close(X, config.cluster_translation, math.radians(config.cluster_rotation_deg))
    frac = close.sum(1).to(torch.float64) / P
    far = torch.zeros(P, dtype=torch.bool)
    if gaps is not None and config.max_contact_gap > 0:
        far = gaps.to(torch.float64) > config.max_contact_gap
    if energy is not None and tuple(energy.shape) != (P,):
        raise ValueError(f"energy must be [{P}] like X, got {tuple(energy.shape)}")
    w, c = config.residual_weight, config.residual_cap
    score = frac + w * (c - _relative(residual, far, c))
    norm = 1 + w * c
    if energy is not None and config.template_weight > 0:
        g = config.template_weight
        score = score + g * (c - _relative(energy, far, c))
        norm += g * c
    score = score / norm - 2.0 * far.to(torch.float64)
    if through_floor is not None:
        if tuple(through_floor.shape) != (P,):
            raise ValueError(f"through_floor must be [{P}] like X, got {tuple(through_floor.shape)}")
        score = score - 2.0 * through_floor.to(torch.float64)
    order = torch.argsort(score, descending=True, stable=True).tolist()
    taken: list[int] = []
    skipped: list[int] = []
    for i in order:
        (skipped if any(bool(close[i, j]) for j in taken) else taken).append(i)
    distinct = len(taken)
    cand = taken + skipped
    value = [float(score[i]) - (1.0 if n >= distinct else 0.0) for n, i in enumerate(cand)]
    # stable sort: without far samples this keeps taken-then-skipped; far ones go below both
    keep = sorted(range(len(cand)), key=lambda n: -value[n])[:k]
    idx = [cand[n] for n in keep]
    out = torch.tensor([value[n] for n in keep])
    info = {"distinct": distinct, "density": float(frac[idx[0]])}
    if gaps is not None:
        info["within_contact_gap"] = int((gaps <= config.max_contact_gap).sum())
    if through_floor is not None:
        info["through_floor"] = int(through_floor.sum())
    return torch.tensor(idx), out, info


def rank_samples(
    model: ScoreFunction,
    encoding: object,
    X: Tensor,
    s_omega: Tensor,
    s_v: Tensor,
    scene_xyz: Tensor,
    grasp_xyz: Tensor,
    k: int,
    config: SamplerConfig,
    kernel: KernelConfig,
    templates: DemoTemplates | None = None,
    floor_z: Floor | float | None = None,
) -> tuple[Tensor, Tensor, dict]:
    """:func:`rank` the final samples of :func:`langevin` (``X``, last score ``s_omega, s_v``) with
    their contact gaps, score residuals and, given ``templates``, template energies; given
    ``floor_z`` (the table top: a height in W or a plane), samples whose grasp cloud goes through it rank last.

    With templates that recorded their demonstrations' approach, ``info["approach_hint_W"]`` holds
    each returned candidate's approach direction carried over from its best-matching template
    (:func:`~manip_system.learning.templates.transferred_approach`)."""
    gaps = contact_gaps(X, scene_xyz, grasp_xyz) if config.max_contact_gap > 0 else None
    res = score_residual(s_omega, s_v, config.t_end, kernel)
    energy = match = None
    if templates is not None and config.template_weight > 0:
        energy, match = template_match(model, encoding, X, templates)
    through = None
    if floor_z is not None:
        clear = floor_clear(X.numpy(), grasp_xyz.detach().to("cpu", torch.float64).numpy(), floor_z)
        through = torch.as_tensor(~clear)
    idx, scores, info = rank(X, res, k, config, gaps, energy, through)
    if energy is not None:
        info["template_energy"] = [round(float(energy[i]), 4) for i in idx]
        approach = transferred_approach(X[idx], templates, match[idx])
        if approach is not None:
            info["approach_hint_W"] = [[round(float(v), 6) for v in a] for a in approach]
    return idx, scores, info


def encode_clouds(model: ScoreFunction, scene: PointCloud, grasp: PointCloud) -> tuple[object, object]:
    """The model's ``(scene, grasp)`` encodings of the two clouds, which every step of
    :func:`sample_poses` reuses."""
    with torch.no_grad():
        return (model.encode_scene(scene.to(model.device, model.dtype)),
                model.encode_grasp(grasp.to(model.device, model.dtype)))


def sample_poses(
    model: ScoreFunction,
    scene: PointCloud,
    grasp: PointCloud,
    k: int,
    config: SamplerConfig,
    kernel: KernelConfig,
    seed: int,
    *,
    trajectory: list[Tensor] | None = None,
    templates: DemoTemplates | None = None,
    floor_z: Floor | float | None = None,
    turn_over: bool = True,
    encoded: tuple[object, object] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Encode once, sample ``max(k, num_particles)`` poses, rank, and return the best ``k``.

    Args:
        model: the score model (or stand-in).
        scene: scene cloud in W; grasp: grasp cloud in G (torch clouds).
        k: candidates to return.
        config: the sampler; kernel: the training kernel.
        seed: seeds the initial poses and the Langevin noise.
        trajectory: if given, receives the poses of all particles before and after every step
            (:func:`langevin`); ``info["index"]`` says which particles were returned.
        templates: demonstration templates of the model; the ranking then adds the template-energy
            bonus (the model must have ``scene_descriptors``).
        floor_z: the floor, its height in W or a :class:`~manip_system.core.floor.Floor` plane
            (:mod:`manip_system.core.floor`), or None (unknown):
            particles whose grasp cloud goes through it are turned over while they are sampled
            (:func:`turned_over`, with ``turn_over``), and those still through it at the end rank
            after all others.
        turn_over: whether particles through the floor are turned over while sampled (the
            :class:`~manip_system.learning.pose_model.PoseModel` does it for releases only).
        encoded: ``(scene, grasp)`` encodings of these clouds (:func:`encode_clouds`), to share
            between calls on the same clouds; None: encoded here.

    Returns:
        ``(X_WG [k, 4, 4] float64 numpy, scores [k] best first, info)`` with timings.
    """
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(int(seed))
    P = max(int(k), config.num_particles)
    enc, genc = encode_clouds(model, scene, grasp) if encoded is None else encoded
    t1 = time.perf_counter()
    X0 = initial_poses(scene.xyz, P, config.init_margin, gen)
    X, s_w, s_v = langevin(
        model,
        enc,
        genc,
        X0,
        config,
        kernel,
        gen,
        scene_xyz=scene.xyz,
        grasp_xyz=grasp.xyz,
        trajectory=trajectory,
        floor_z=floor_z if turn_over else None,
    )
    idx, scores, info = rank_samples(
        model, enc, X, s_w, s_v, scene.xyz, grasp.xyz, int(k), config, kernel, templates, floor_z
    )
    t2 = time.perf_counter()
    info.update(
        num_particles=P,
        num_evaluations=config.num_evaluations,
        encode_seconds=t1 - t0,
        sample_seconds=t2 - t1,
        seconds=t2 - t0,
        index=idx.tolist(),
    )
    return X[idx].numpy(), scores.numpy(), info


def accuracy(
    X: np.ndarray, targets: np.ndarray, translation: float = 0.01, rotation_deg: float = 5.0
) -> np.ndarray:
    """``[K]`` bool: poses ``X [K, 4, 4]`` within the tolerances of any of ``targets [T, 4, 4]``."""
    X, T = torch.as_tensor(X, dtype=torch.float64), torch.as_tensor(targets, dtype=torch.float64)
    d_t = torch.cdist(X[:, :3, 3], T[:, :3, 3])
    cos = ((torch.einsum("aij,bij->ab", X[:, :3, :3], T[:, :3, :3]) - 1) / 2).clamp(-1, 1)
    ok = (d_t <= translation) & (torch.arccos(cos) <= math.radians(rotation_deg))
    return ok.any(1).numpy()


def _kabsch(A: Tensor, B: Tensor) -> Tensor:
    """The rigid ``[4, 4]`` Δ minimising ``Σ |Δ·a_i − b_i|²`` for corresponding ``[N, 3]`` points."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vh = torch.linalg.svd(H)
    D = torch.eye(3, dtype=A.dtype)
    D[2, 2] = torch.sign(torch.linalg.det(Vh.T @ U.T))
    R = Vh.T @ D @ U.T
    return se3.make_pose(R, cb - R @ ca)


class AnalyticScore:
    """Stand-in score model with an exact score: a mixture of SE(3) Gaussians attached to a scene.

    The density at time t is ``Σ_k exp(−θ_k²/(2 s_r²) − |p − p_k|²/(2 s_p²))`` with θ_k the angle
    of ``R_kᵀ R``, ``s_r² = rot_std² + 2ε(t)`` and ``s_p² = trans_std² + σ(t)²``: the modes blurred
    by the kernel's spread. :meth:`encode_scene` finds the rigid motion of the given scene from the
    reference scene (same points, same order, by Kabsch) and moves the modes with it, so the target
    follows the scene like a bi-equivariant model's. The score is the autograd derivative of the log
    density along ``X·exp(ξ)`` at ξ = 0 (body frame, (ω, v)). For sampler tests and benchmarks.

    Args:
        ref_scene_xyz: ``[N, 3]`` reference scene in W [m].
        modes: ``[K, 4, 4]`` target poses X_WG in the reference scene.
        rot_std: rotational width of each mode [rad].
        trans_std: translational width of each mode [m].
        kernel: the diffusion kernel whose ε(t), σ(t) blur the modes.
    """

    def __init__(
        self,
        ref_scene_xyz: Tensor,
        modes: Tensor,
        rot_std: float = 0.02,
        trans_std: float = 0.002,
        kernel: KernelConfig | None = None,
    ) -> None:
        self.ref = torch.as_tensor(ref_scene_xyz, dtype=torch.float64)
        self.modes = se3.check_pose(torch.as_tensor(modes, dtype=torch.float64), name="modes")
        if self.modes.ndim != 3:
            raise ValueError(f"modes must be [K, 4, 4], got {list(self.modes.shape)}")
        self.rot_std, self.trans_std = float(rot_std), float(trans_std)
        self.kernel = kernel or KernelConfig()
        self.dtype = torch.float64
        self.device = torch.device("cpu")

    def encode_scene(self, scene: PointCloud) -> Tensor:
        """The modes ``[K, 4, 4]`` moved with the scene."""
        xyz = scene.xyz.detach().to("cpu", torch.float64)
        if xyz.shape != self.ref.shape:
            raise ValueError(f"scene must have the reference's {list(self.ref.shape)} points")
        return _kabsch(self.ref, xyz) @ self.modes

    def encode_grasp(self, grasp: PointCloud) -> None:
        """The grasp cloud plays no part in this target."""
        return None

    def log_density(self, X: Tensor, t: Tensor, modes: Tensor) -> Tensor:
        """Unnormalised log density ``[B]`` at poses ``X [B, 4, 4]`` and times ``t [B]``."""
        s_r2 = self.rot_std**2 + 2 * self.kernel.eps(t)
        s_p2 = self.trans_std**2 + self.kernel.sigma(t) ** 2
        R_rel = modes[None, :, :3, :3].transpose(-1, -2) @ X[:, None, :3, :3]
        theta2 = (se3.so3_log(R_rel) ** 2).sum(-1)
        d2 = ((X[:, None, :3, 3] - modes[None, :, :3, 3]) ** 2).sum(-1)
        return torch.logsumexp(-theta2 / (2 * s_r2[:, None]) - d2 / (2 * s_p2[:, None]), dim=1)

    def score(self, X: Tensor, t: Tensor, encoding: Tensor, grasp: object) -> tuple[Tensor, Tensor]:
        """Exact body-frame score ``(s_ω [B, 3], s_v [B, 3])``."""
        t = torch.as_tensor(t, dtype=torch.float64).expand(X.shape[0])
        with torch.enable_grad():
            xi = torch.zeros(X.shape[0], 6, dtype=torch.float64, requires_grad=True)
            lp = self.log_density(X.to(torch.float64) @ se3.se3_exp(xi), t, encoding)
            (g,) = torch.autograd.grad(lp.sum(), xi)
        return g[:, :3], g[:, 3:]


def compare_samplers(
    model: ScoreFunction,
    scene: PointCloud,
    grasp: PointCloud,
    kernel: KernelConfig,
    *,
    fast: SamplerConfig = FAST,
    full: SamplerConfig = FULL,
    k: int = 10,
    seed: int = 0,
    targets: np.ndarray | None = None,
) -> dict:
    """Time a fast and a full sampler on the same scene and measure the fast one against the full.

    Args:
        model, scene, grasp, kernel: as in :func:`sample_poses`.
        fast, full: the two schedules.
        k: candidates per call.
        seed: same seed for both.
        targets: optional ``[T, 4, 4]`` true modes; then top-1 and top-k hit rates are reported.

    Returns:
        JSON-ready dict: per sampler ``seconds``, ``num_evaluations``, ``distinct``, and (with
        targets) ``top1_hit`` and ``topk_hit_fraction``; ``fast_top1_in_full`` (the fast top-1 is
        within 1 cm / 5° of one of the full sampler's k candidates) and
        ``fast_topk_in_full_fraction`` (the fraction of the fast candidates that are).
    """
    out: dict = {"k": k, "seed": seed}
    results = {}
    for name, cfg in (("fast", fast), ("full", full)):
        X, scores, info = sample_poses(model, scene, grasp, k, cfg, kernel, seed)
        results[name] = X
        entry = {
            "seconds": info["seconds"],
            "num_evaluations": info["num_evaluations"],
            "num_particles": info["num_particles"],
            "distinct": info["distinct"],
        }
        if targets is not None:
            hit = accuracy(X, targets)
            entry.update(top1_hit=bool(hit[0]), topk_hit_fraction=float(hit.mean()))
        out[name] = entry
    inside = accuracy(results["fast"], results["full"])
    out.update(fast_top1_in_full=bool(inside[0]), fast_topk_in_full_fraction=float(inside.mean()))
    return out
