"""The bi-equivariant score model of Diffusion-EDF (DESIGN.md §2–§3).

For gripper poses ``X = X_WG [B, 4, 4]`` and times ``t [B]`` the model returns the body-frame
score ``(s_ω [B, 3], s_v [B, 3])`` of ``P(X | O_s, O_e)``:

    s_v = g(t) / M · Σ_i w_i v_i,     s_ω = g(t) / M · Σ_i w_i (x_i × v_i + u_i),

where x_i are the M grasp query points in G with weights ``w_i >= 0`` and descriptors f_i
(:class:`~manip_system.learning.field.GraspField`), ψ is the scene field evaluated at the
transformed query point ``X·x_i`` and rotated into the body frame (``D(Rᵀ) ψ``), and
``(v_i, u_i)`` (types 1o and 1e) come from an exactly equivariant bilinear tensor product of f_i
and that body-frame ψ. ``g(t) = 1/√t`` when ``time_scaling`` (scores grow as the noise shrinks).

Left invariance holds because the scene field moves with the scene and the body frame absorbs the
rotation; right equivariance because the grasp descriptors rotate with O_e while ``X·Δ⁻¹·Δx_i``
is the same world point, so v, u rotate by R and the orbital term picks up ``p × R s_v``.
:func:`manip_system.learning.equivariance.assert_bi_equivariant` checks both.

>>> import torch
>>> from manip_system.learning import PointCloud, ScoreModel, ScoreModelConfig
>>> cfg = ScoreModelConfig(channels=4, descriptor_channels=4, scale_points=(16, 8, 4), grasp_points=4)
>>> model = ScoreModel(cfg)
>>> g = torch.Generator().manual_seed(0)
>>> scene = PointCloud(torch.rand(50, 3, generator=g), torch.rand(50, 3, generator=g))
>>> grasp = PointCloud(0.05 * torch.rand(20, 3, generator=g), torch.rand(20, 3, generator=g))
>>> enc = model.encode_scene(scene)
>>> s_omega, s_v = model.score(torch.eye(4).expand(2, 4, 4), torch.tensor([0.5, 0.1]), enc, grasp)
>>> s_omega.shape, s_v.shape
(torch.Size([2, 3]), torch.Size([2, 3]))
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from e3nn import o3
from torch import nn

from manip_system.core import types as core_types
from manip_system.core.config import load_dataclass, require_positive, to_dict
from manip_system.learning import se3
from manip_system.learning.encoder import (
    L_SLICE,
    Constant,
    EquivariantLinear,
    NormalizedSiLU,
    SceneEncoder,
    SceneGraph,
    build_scene_graph,
    init_linear,
    wigner_d9,
)
from manip_system.learning.field import GraspEncoding, GraspField, SceneField, SceneNodes
from manip_system.learning.pointcloud import PointCloud

_FORMAT = "manip_system.ScoreModel/1"


@dataclass(frozen=True)
class ScoreModelConfig:
    """Sizes of the score model (defaults sized for a 2-core CPU).

    Attributes:
        channels: encoder channels; each channel holds irreps 0e + 1o + 2e.
        descriptor_channels: channels of the scene-field descriptors.
        grasp_channels: channels of the grasp-side convolutions and descriptors.
        head_channels: channels each side is reduced to before the final tensor product.
        scale_points: node counts of the encoder scales (farthest-point sampling), decreasing.
        conv_radii: encoder radius-graph radii [m]: raw → scale 1, scale k → k+1, ..., and the
            bottleneck on the coarsest scale; ``len(scale_points) + 1`` values.
        field_radii: radius of the scene field at every scale [m], ``len(scale_points)`` values.
        grasp_points: query points per grasp cloud (farthest-point sampled).
        grasp_radii: grasp convolutions (raw → query points, query → query) [m].
        n_radial: radial basis functions.
        radial_hidden: hidden width of the radial MLPs.
        n_geo: channels of the scene field's geometry term.
        time_dim: size of the time embedding.
        avg_neighbors: normaliser of neighbour sums.
        time_scaling: multiply the output by 1/√t.
        v_scale: constant factor on the per-point translational vectors v_i [1/m]; about
            1 / translation std at t = 1 (0.15 m) so that an untrained model starts at the
            targets' scale. It multiplies v before the orbital term, as the laws require.
        u_scale: constant factor on the per-point spin vectors u_i [1/rad].
    """

    channels: int = 12
    descriptor_channels: int = 12
    grasp_channels: int = 12
    head_channels: int = 8
    scale_points: tuple[int, ...] = (512, 128, 32)
    conv_radii: tuple[float, ...] = (0.03, 0.06, 0.12, 0.24)
    field_radii: tuple[float, ...] = (0.06, 0.12, 0.24)
    grasp_points: int = 24
    grasp_radii: tuple[float, float] = (0.03, 0.08)
    n_radial: int = 8
    radial_hidden: int = 16
    n_geo: int = 8
    time_dim: int = 16
    avg_neighbors: float = 8.0
    time_scaling: bool = True
    v_scale: float = 6.67
    u_scale: float = 0.57

    def __post_init__(self) -> None:
        for name in (
            "channels",
            "descriptor_channels",
            "grasp_channels",
            "head_channels",
            "grasp_points",
            "n_radial",
            "radial_hidden",
            "n_geo",
            "time_dim",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ScoreModelConfig.{name} must be an integer >= 1, got {v!r}")
        if self.n_radial < 2:
            raise ValueError(f"ScoreModelConfig.n_radial must be >= 2, got {self.n_radial}")
        sp = tuple(self.scale_points)
        if len(sp) < 1 or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in sp):
            raise ValueError(f"ScoreModelConfig.scale_points must be integers >= 1, got {sp!r}")
        if any(b > a for a, b in zip(sp, sp[1:])):
            raise ValueError(f"ScoreModelConfig.scale_points must be non-increasing, got {sp!r}")
        for name, n in (("conv_radii", len(sp) + 1), ("field_radii", len(sp)), ("grasp_radii", 2)):
            r = tuple(getattr(self, name))
            if len(r) != n:
                raise ValueError(f"ScoreModelConfig.{name} must have {n} values, got {len(r)}")
            if any(not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0 for x in r):
                raise ValueError(f"ScoreModelConfig.{name} must be finite radii > 0 [m], got {r!r}")
            object.__setattr__(self, name, tuple(float(x) for x in r))
        object.__setattr__(self, "scale_points", sp)
        if not (isinstance(self.avg_neighbors, (int, float)) and self.avg_neighbors > 0):
            raise ValueError(
                f"ScoreModelConfig.avg_neighbors must be > 0, got {self.avg_neighbors!r}"
            )
        require_positive(self, "v_scale", "u_scale")
        if not isinstance(self.time_scaling, bool):
            raise ValueError(
                f"ScoreModelConfig.time_scaling must be true/false, got {self.time_scaling!r}"
            )


@dataclass
class SceneEncoding:
    """What :meth:`ScoreModel.encode_scene` computes once per observation.

    Attributes:
        centroid: ``[3]`` scene centroid in W, metres (node positions are relative to it).
        nodes: per-scale node positions, descriptors and attention data.
        n_points: number of scene points encoded.
    """

    centroid: torch.Tensor
    nodes: SceneNodes
    n_points: int

    @property
    def dtype(self) -> torch.dtype:
        return self.centroid.dtype

    @property
    def device(self) -> torch.device:
        return self.centroid.device


class TimeEmbedding(nn.Module):
    """Invariant embedding of the diffusion time: sinusoids of log t → MLP.

    Args:
        dim: output size.
        n_freq: number of frequencies.
    """

    def __init__(self, dim: int, n_freq: int = 8) -> None:
        super().__init__()
        self.freq = Constant(torch.logspace(-1.5, 0.5, n_freq, dtype=torch.float64))
        self.mlp = nn.Sequential(
            nn.Linear(2 * n_freq + 1, dim), NormalizedSiLU(), nn.Linear(dim, dim)
        )
        init_linear(self)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """``t [B]`` (> 0) → ``[B, dim]``."""
        lt = torch.log(t)[:, None]
        a = lt * self.freq.like(t)
        return self.mlp(torch.cat([torch.sin(a), torch.cos(a), lt / 4], dim=1))


class VectorHead(nn.Module):
    """Bilinear equivariant map (f, ψ) ↦ (v: 1o, u: 1e) from two ``[Q, C, 9]`` features.

    The couplings are those of e3nn's Wigner 3j symbols: v from (0,1), (1,0), (1,2), (2,1);
    u from (1,1), (2,2); each with a learned ``K × K`` channel weight.
    """

    PATHS = (
        (0, 1, 0),
        (1, 0, 0),
        (1, 2, 0),
        (2, 1, 0),
        (1, 1, 1),
        (2, 2, 1),
    )  # (l_f, l_ψ, 0=v/1=u)

    def __init__(self, c_f: int, c_psi: int, k: int) -> None:
        super().__init__()
        self.lin_f = EquivariantLinear(c_f, k)
        self.lin_psi = EquivariantLinear(c_psi, k)
        C = torch.zeros(len(self.PATHS), 9, 9, 6, dtype=torch.float64)
        for p, (a, b, o) in enumerate(self.PATHS):
            C[p, L_SLICE[a], L_SLICE[b], 3 * o : 3 * o + 3] = o3.wigner_3j(
                a, b, 1, dtype=torch.float64
            ) * math.sqrt(3)
        self.cg = Constant(C)
        self.weight = nn.Parameter(torch.randn(len(self.PATHS), k, k) / k)
        self.k = k

    def forward(self, f: torch.Tensor, psi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``f [Q, c_f, 9]``, ``psi [Q, c_psi, 9]`` → ``(v [Q, 3], u [Q, 3])``, xyz components."""
        a = self.lin_f(f).reshape(f.shape[0], -1)  # [Q, K*9]
        b = self.lin_psi(psi).reshape(psi.shape[0], -1, 1)  # [Q, K*9, 1]
        T = torch.einsum("pcd,pijo->cidjo", self.weight, self.cg.like(self.weight)).reshape(
            self.k * 9, -1
        )
        out = ((a @ T).view(a.shape[0], self.k * 9, 6) * b).sum(1)
        return out[:, :3], out[:, 3:]


class ScoreModel(nn.Module):
    """Scene encoder, scene field, grasp field and score head (see the module docstring).

    Args:
        config: sizes; None means :class:`ScoreModelConfig` defaults.
        device: where to put the parameters (CPU by default).
        dtype: parameter dtype (float32 by default; float64 for tight tests).
    """

    def __init__(
        self,
        config: ScoreModelConfig | None = None,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        cfg = config if config is not None else ScoreModelConfig()
        if not isinstance(cfg, ScoreModelConfig):
            raise ValueError(f"config must be a ScoreModelConfig or None, got {type(cfg).__name__}")
        self._config = cfg
        self.time_embedding = TimeEmbedding(cfg.time_dim)
        self.encoder = SceneEncoder(
            cfg.channels, cfg.conv_radii, cfg.n_radial, cfg.radial_hidden, cfg.avg_neighbors
        )
        self.scene_field = SceneField(
            cfg.channels,
            cfg.descriptor_channels,
            cfg.field_radii,
            cfg.n_radial,
            cfg.n_geo,
            cfg.time_dim,
            cfg.avg_neighbors,
        )
        self.grasp_field = GraspField(
            cfg.grasp_channels,
            cfg.grasp_channels,
            cfg.grasp_points,
            cfg.grasp_radii,
            cfg.n_radial,
            cfg.radial_hidden,
            cfg.time_dim,
            cfg.avg_neighbors,
        )
        self.head = VectorHead(cfg.grasp_channels, cfg.descriptor_channels, cfg.head_channels)
        self._grasp_cache: tuple[tuple, GraspEncoding, PointCloud] | None = None
        self.to(device=device, dtype=dtype)

    @property
    def config(self) -> ScoreModelConfig:
        return self._config

    @property
    def dtype(self) -> torch.dtype:
        return self.head.weight.dtype

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    def num_parameters(self) -> int:
        """Number of learned scalars."""
        return sum(p.numel() for p in self.parameters())

    def _cloud(self, cloud: PointCloud | core_types.PointCloud, name: str) -> PointCloud:
        if isinstance(cloud, core_types.PointCloud):
            cloud = PointCloud.from_numpy(cloud, dtype=self.dtype, device=self.device)
        if not isinstance(cloud, PointCloud):
            raise ValueError(
                f"{name} must be a manip_system.learning.PointCloud, got {type(cloud).__name__}"
            )
        return cloud.to(self.device, self.dtype)

    def prepare_scene(
        self,
        scene: PointCloud | core_types.PointCloud,
        *,
        generator: torch.Generator | None = None,
    ) -> SceneGraph:
        """Sampling and radius graphs of a scene (no learned parts; reusable across steps).

        ``generator`` randomises where farthest-point sampling starts (see
        :func:`~manip_system.learning.encoder.build_scene_graph`); inference leaves it out.
        """
        s = self._cloud(scene, "scene")
        return build_scene_graph(
            s.xyz, s.rgb, self.config.scale_points, self.config.conv_radii, generator=generator
        )

    def encode_scene(self, scene: PointCloud | core_types.PointCloud | SceneGraph) -> SceneEncoding:
        """Encode a scene cloud (in W, metres) once per observation.

        Args:
            scene: the cloud (torch or core numpy cloud), or its :meth:`prepare_scene` graph.

        Returns:
            The encoding :meth:`score` evaluates the scene field from.
        """
        graph = scene if isinstance(scene, SceneGraph) else self.prepare_scene(scene)
        graph = graph.to(self.device, self.dtype)
        features = self.encoder(graph)
        nodes = self.scene_field.precompute(graph.positions[1:], features)
        return SceneEncoding(graph.centroid, nodes, int(graph.positions[0].shape[0]))

    def encode_grasp(self, grasp: PointCloud | core_types.PointCloud) -> GraspEncoding:
        """Encode a grasp cloud O_e (in G, metres): query points, descriptors, weight logits."""
        g = self._cloud(grasp, "grasp")
        return self.grasp_field.encode(g.xyz, g.rgb)

    def _grasp_encoding(
        self, grasp: PointCloud | core_types.PointCloud | GraspEncoding
    ) -> GraspEncoding:
        if isinstance(grasp, GraspEncoding):
            return grasp
        if torch.is_grad_enabled() or not isinstance(grasp, PointCloud):
            return self.encode_grasp(grasp)
        # Without gradients (sampling), reuse the encoding of the same, unmodified cloud and weights.
        # The key holds the cloud itself (so its id is not reused) and the parameter versions.
        key = (
            id(grasp),
            grasp.xyz._version,
            grasp.rgb._version,
            self.dtype,
            self.device,
            sum(p._version for p in self.parameters()),
        )
        if self._grasp_cache is None or self._grasp_cache[0] != key:
            self._grasp_cache = (key, self.encode_grasp(grasp), grasp)
        return self._grasp_cache[1]

    def _check_inputs(
        self, X: torch.Tensor, t: torch.Tensor | float, encoding: SceneEncoding
    ) -> tuple:
        if (
            not isinstance(X, torch.Tensor)
            or X.ndim != 3
            or tuple(X.shape[1:]) != (4, 4)
            or X.shape[0] < 1
        ):
            shape = tuple(X.shape) if isinstance(X, torch.Tensor) else type(X).__name__
            raise ValueError(f"X must be a [B, 4, 4] tensor of poses X_WG with B >= 1, got {shape}")
        X = X.to(self.device, self.dtype)
        se3.check_pose(X, atol=1e-4 if X.dtype == torch.float64 else 1e-3, name="X")
        t = torch.as_tensor(t, dtype=self.dtype, device=self.device)
        if t.ndim == 0:
            t = t.expand(X.shape[0])
        if tuple(t.shape) != (X.shape[0],):
            raise ValueError(f"t must be [B] = [{X.shape[0]}] like X, got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()) or bool((t <= 0).any()):
            raise ValueError("t must be finite and > 0")
        if not isinstance(encoding, SceneEncoding):
            raise ValueError(
                f"encoding must be a SceneEncoding from encode_scene, got {type(encoding).__name__}"
            )
        if encoding.dtype != self.dtype or encoding.device != self.device:
            raise ValueError(
                f"encoding is {encoding.dtype} on {encoding.device} but the model is {self.dtype} on "
                f"{self.device}; re-run encode_scene after moving the model"
            )
        return X, t

    def score(
        self,
        X: torch.Tensor,
        t: torch.Tensor | float,
        encoding: SceneEncoding,
        grasp: PointCloud | core_types.PointCloud | GraspEncoding,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Body-frame score at poses X.

        Args:
            X: ``[B, 4, 4]`` gripper poses X_WG (metres).
            t: ``[B]`` diffusion times in (0, 1] (a scalar is broadcast).
            encoding: :meth:`encode_scene` of the scene cloud O_s.
            grasp: the grasp cloud O_e in G (torch or core numpy cloud), or its :meth:`encode_grasp`.

        Returns:
            ``(s_omega [B, 3], s_v [B, 3])`` in the body frame of X: 1/rad and 1/m.
        """
        X, t = self._check_inputs(X, t, encoding)
        genc = self._grasp_encoding(grasp)
        B, M = X.shape[0], len(genc)
        temb = self.time_embedding(t)
        f, w = self.grasp_field(genc, temb)  # [B, M, Cg, 9], [B, M]
        psi_body = self._body_descriptors(X, temb, encoding, genc.points)
        v, u = self.head(f.reshape(B * M, -1, 9), psi_body.reshape(B * M, -1, 9))
        v, u = v.view(B, M, 3) * self.config.v_scale, u.view(B, M, 3) * self.config.u_scale
        x = genc.points[None].expand(B, M, 3)
        wn = w[..., None] / M
        s_v = (wn * v).sum(1)
        s_omega = (wn * (torch.linalg.cross(x, v, dim=-1) + u)).sum(1)
        if self.config.time_scaling:
            g = torch.rsqrt(t)[:, None]
            s_v, s_omega = s_v * g, s_omega * g
        return s_omega, s_v

    def _body_descriptors(
        self, X: torch.Tensor, temb: torch.Tensor, encoding: SceneEncoding, points: torch.Tensor
    ) -> torch.Tensor:
        """``[B, M, C, 9]`` scene field at ``X·x_i`` for points ``x_i`` (``[M, 3]`` in G), rotated
        into the body frame (``D(Rᵀ) ψ``)."""
        B, M = X.shape[0], points.shape[0]
        R, p = X[:, :3, :3], X[:, :3, 3]
        y = points[None] @ R.transpose(1, 2) + (p - encoding.centroid)[:, None]  # [B, M, 3]
        batch = torch.arange(B, device=X.device).repeat_interleave(M)
        psi = self.scene_field(y.reshape(B * M, 3), batch, temb, encoding.nodes)
        C = psi.shape[1]
        return (psi.view(B, M * C, 9) @ wigner_d9(R)).view(B, M, C, 9)

    def grasp_weights(self, grasp: GraspEncoding, t: torch.Tensor | float) -> torch.Tensor:
        """``[B, M]`` non-negative weights w_i of the grasp query points at times ``t`` (``[B]``
        or a scalar, B = 1)."""
        t = torch.as_tensor(t, dtype=self.dtype, device=self.device).reshape(-1)
        return self.grasp_field(grasp, self.time_embedding(t))[1]

    def scene_descriptors(
        self,
        X: torch.Tensor,
        t: torch.Tensor | float,
        encoding: SceneEncoding,
        points: torch.Tensor,
    ) -> torch.Tensor:
        """Body-frame scene descriptors at points fixed in G: what the score's tensor product sees.

        Left-invariant: moving the scene and the poses by the same ΔX leaves them unchanged.

        Args:
            X: ``[B, 4, 4]`` gripper poses X_WG (metres).
            t: ``[B]`` diffusion times in (0, 1] (a scalar is broadcast).
            encoding: :meth:`encode_scene` of the scene cloud O_s.
            points: ``[M, 3]`` points in G (metres), e.g. a grasp encoding's query points.

        Returns:
            ``[B, M, descriptor_channels, 9]`` (l = 0, 1, 2 slots, e3nn's basis).
        """
        X, t = self._check_inputs(X, t, encoding)
        points = torch.as_tensor(points).to(self.device, self.dtype)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
            raise ValueError(f"points must be [M, 3] with M >= 1, got {tuple(points.shape)}")
        return self._body_descriptors(X, self.time_embedding(t), encoding, points)

    def save(self, path: str | Path) -> None:
        """Write the state dict and the config to a safetensors file."""
        from safetensors.torch import save_file

        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        meta = {"format": _FORMAT, "config": json.dumps(to_dict(self.config))}
        save_file(state, str(path), metadata=meta)

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str | None = None) -> ScoreModel:
        """Read a model written by :meth:`save` (weights keep their saved dtype)."""
        from safetensors import safe_open
        from safetensors.torch import load_file

        try:
            with safe_open(str(path), framework="pt") as fh:
                meta = fh.metadata() or {}
        except Exception as e:  # safetensors raises its own error types
            raise ValueError(f"{path}: not a readable safetensors file ({e})") from e
        if meta.get("format") != _FORMAT:
            raise ValueError(f"{path}: not a ScoreModel file (format {meta.get('format')!r})")
        cfg = load_dataclass(ScoreModelConfig, json.loads(meta["config"]))
        state = load_file(str(path))
        dtype = next(iter(state.values())).dtype
        model = cls(cfg, dtype=dtype)
        model.load_state_dict(state)
        return model.to(device) if device is not None else model
