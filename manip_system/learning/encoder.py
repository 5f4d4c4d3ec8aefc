"""Equivariant point convolutions and the multi-scale scene encoder (irreps up to l = 2, e3nn).

Feature layout. Every equivariant feature is a tensor ``[N, C, 9]``: C channels, each holding the
irreps ``0e + 1o + 2e`` in e3nn's basis (slots 0 | 1:4 | 4:9; e3nn 0.6 orders 1o as x, y, z, so a
rotation acts on it by R itself). A rotation R acts by ``x @ D9(R).T`` with
``D9 = blockdiag(1, D¹(R), D²(R))`` (:func:`wigner_d9`). Raw points carry scalars only (``[N, C, 1]``).
This uniform layout lets a whole tensor product of a feature with the edge spherical harmonics run
as one batched matrix product, instead of one small kernel per path, which matters on a CPU.

The encoder: the scene cloud is reduced by farthest-point sampling to nested node sets
``S_1 ⊃ ... ⊃ S_L`` (sizes ``scale_points``); radius graphs between consecutive levels use the
radii ``conv_radii`` (level 0 is the raw cloud): a down path raw → S_1 → ... → S_L, a bottleneck
convolution on S_L, then an up path S_L → ... → S_1 with skip connections from the down path.
The descriptors of every scale are the up-path features (S_L: the bottleneck output).

Geometry is split from learning: :func:`build_scene_graph` (no gradients: sampling and radius
graphs) can be computed once per observation and reused across training steps, while
:class:`SceneEncoder` is differentiable. Messages depend only on relative positions, so the
descriptors are rotation-equivariant and translation-invariant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from e3nn import o3
from torch import nn

from manip_system.learning.neighbors import farthest_point_sampling, radius

#: Slice of each l in the 9-slot layout.
L_SLICE = (slice(0, 1), slice(1, 4), slice(4, 9))
#: l of each of the 9 slots.
L_OF_SLOT = (0, 1, 1, 1, 2, 2, 2, 2, 2)


def _e3nn_sh9(u: torch.Tensor) -> torch.Tensor:
    return o3.spherical_harmonics([0, 1, 2], u, normalize=False, normalization="component")


def spherical_harmonics9(u: torch.Tensor, *, by_row: bool = False) -> torch.Tensor:
    """Unnormalized spherical harmonics l = 0, 1, 2 of ``u [E, 3]`` → ``[E, 9]`` (e3nn's basis),
    or ``[9, E]`` (contiguous) with ``by_row``.

    They are polynomials (``|u|^l Y_l(û)``): smooth, and finite at ``u = 0``. Written out for
    e3nn's "component" normalisation, ``[1, √3 (x, y, z), √15 xz, √15 xy, √5 (y² − (x² + z²)/2),
    √15 yz, √15/2 (z² − x²)]`` (equal to ``o3.spherical_harmonics`` to rounding, tests), one
    harmonic at a time: on the scene field's 6·10⁴ edges about twice as fast as the quadratic
    forms of :func:`_wigner_constants` as matrix products.
    """
    x, y, z = u.unbind(1)
    xs, zs = x * _SQRT15, z * _SQRT15
    xx, zz = x * x, z * z
    rows = (
        torch.ones_like(x), x * _SQRT3, y * _SQRT3, z * _SQRT3,
        xs * z, xs * y, (y * y - (xx + zz) * 0.5) * _SQRT5, zs * y, (zz - xx) * (_SQRT15 / 2),
    )
    return torch.stack(rows, dim=0 if by_row else 1)


_SQRT3, _SQRT5, _SQRT15 = math.sqrt(3.0), math.sqrt(5.0), math.sqrt(15.0)


class Constant:
    """A float64 constant handed out in the dtype and device of a reference tensor.

    Kept out of the module's buffers so that ``Module.to(float32)`` followed by ``.to(float64)``
    cannot round it (Clebsch-Gordan coefficients must be exact for float64 equivariance).
    """

    def __init__(self, value: torch.Tensor) -> None:
        self.value = value.detach().to("cpu", torch.float64)
        self._cache: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}

    def like(self, x: torch.Tensor) -> torch.Tensor:
        key = (x.dtype, x.device)
        if key not in self._cache:
            self._cache[key] = self.value.to(device=x.device, dtype=x.dtype)
        return self._cache[key]


_WIGNER: tuple[Constant, Constant, Constant, Constant] | None = None


def _wigner_constants() -> tuple[Constant, Constant, Constant, Constant]:
    """The e3nn harmonics as forms: ``Y1(x) = A x`` and ``Y2(x)_m = xᵀ B_m x`` (exact, from samples)."""
    global _WIGNER
    if _WIGNER is None:
        e = torch.eye(3, dtype=torch.float64)
        pairs = torch.stack([e[a] + e[b] for a in range(3) for b in range(3)])
        Y = _e3nn_sh9(torch.cat([e, pairs]))
        A = Y[:3, 1:4].T  # columns Y1(e_a)
        Y2e, Y2p = Y[:3, 4:], Y[3:, 4:].view(3, 3, 5)
        B = (Y2p - Y2e[:, None] - Y2e[None, :]) / 2  # off-diagonal entries B[a, b, m]
        B[range(3), range(3)] = Y2e
        Bf = B.permute(2, 0, 1).reshape(5, 9)
        _WIGNER = (
            Constant(A),
            Constant(torch.linalg.inv(A)),
            Constant(Bf),
            Constant(torch.linalg.pinv(Bf)),
        )
    return _WIGNER


def wigner_d9(R: torch.Tensor) -> torch.Tensor:
    """``D9(R) [B, 9, 9]`` = blockdiag(1, D¹, D²) for rotations ``R [B, 3, 3]``.

    Closed form: ``D¹ = A R A⁻¹`` and ``D²`` from ``Rᵀ B_m R = Σ_n D²_mn B_n`` for the quadratic
    forms of the l = 2 harmonics, so that ``Y(R x) = D9(R) Y(x)`` exactly (to rounding).
    """
    A, A_inv, Bf, B_dual = (c.like(R) for c in _wigner_constants())
    n = R.shape[0]
    K = (R[:, :, None, :, None] * R[:, None, :, None, :]).reshape(n, 9, 9)  # R ⊗ R
    D = R.new_zeros(n, 9, 9)
    D[:, 0, 0] = 1.0
    D[:, 1:4, 1:4] = A @ R @ A_inv
    D[:, 4:, 4:] = Bf @ K @ B_dual
    return D


def soft_cutoff(u: torch.Tensor) -> torch.Tensor:
    """Smooth cut-off ``(1 - u²)²`` for ``u < 1`` and 0 beyond; value and slope vanish at ``u = 1``."""
    return torch.clamp(1.0 - u * u, min=0.0) ** 2


class RadialBasis(nn.Module):
    """Gaussian basis on the scaled distance ``u = |d| / r`` in [0, 1].

    Args:
        n: number of basis functions.
    """

    def __init__(self, n: int) -> None:
        super().__init__()
        self.centers = Constant(torch.linspace(0.0, 1.0, n, dtype=torch.float64))
        self.width = 1.0 / max(n - 1, 1)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """``u: [E]`` → ``[E, n]``."""
        return torch.exp(-(((u[:, None] - self.centers.like(u)) / self.width) ** 2))


class _SlotIndex:
    """``L_OF_SLOT`` as an int64 tensor on the device asked for (``SLOT_INDEX.like_index(x)``)."""

    def __init__(self) -> None:
        self._cache: dict[torch.device, torch.Tensor] = {}

    def like_index(self, x: torch.Tensor) -> torch.Tensor:
        if x.device not in self._cache:
            self._cache[x.device] = torch.tensor(L_OF_SLOT, device=x.device)
        return self._cache[x.device]


SLOT_INDEX = _SlotIndex()
#: Indicator of the scalar slot, ``[9]``.
_SLOT0 = Constant(torch.eye(9, dtype=torch.float64)[0])
_EYE9 = Constant(torch.eye(9, dtype=torch.float64))
_EYES = tuple(Constant(torch.eye(2 * l + 1, dtype=torch.float64)) for l in range(3))


class EquivariantLinear(nn.Module):
    """Channel mixing that acts per l (hence commutes with rotations), bias on scalars only.

    Args:
        c_in: input channels; the input may be ``[N, c_in, 1]`` (scalars) or ``[N, c_in, 9]``.
        c_out: output channels; the output has as many slots as the input.
        bias: add a learned bias to the scalar slot.
    """

    def __init__(self, c_in: int, c_out: int, bias: bool = True) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.randn(3, c_in, c_out) / math.sqrt(c_in))
        self.bias = nn.Parameter(torch.zeros(c_out)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x [N, c_in, K]`` → ``[N, c_out, K]`` with K in {1, 9}."""
        N, C, K = x.shape
        if K == 1:
            y = (x[..., 0] @ self.weight[0])[..., None]
        else:  # one GEMM with the block-diagonal weight W_l(k) ⊗ δ_kk' (no permuted copies)
            W9 = torch.index_select(self.weight, 0, SLOT_INDEX.like_index(x))  # [9, C, D]
            eye = _EYE9.like(x)
            Wbig = (W9.permute(1, 0, 2)[:, :, :, None] * eye[None, :, None, :]).reshape(C * 9, -1)
            y = (x.reshape(N, C * 9) @ Wbig).view(N, -1, 9)
        if self.bias is not None:
            y = y + self.bias[:, None] * _SLOT0.like(x)[:K]
        return y


#: Constants making SiLU and the sigmoid gate preserve the second moment of N(0, 1) inputs.
_SILU_NORM = 1.679
_SIGMOID_NORM = 1.848


def normalized_silu(x: torch.Tensor) -> torch.Tensor:
    """SiLU scaled to keep unit second moment (as e3nn's normalize2mom)."""
    return torch.nn.functional.silu(x) * _SILU_NORM


def init_linear(module: nn.Module) -> None:
    """Variance-preserving init (weights N(0, 1/fan_in), zero bias) for every nn.Linear inside."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, std=1.0 / math.sqrt(m.in_features))
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class NormalizedSiLU(nn.Module):
    """Module form of :func:`normalized_silu`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return normalized_silu(x)


def gate(x: torch.Tensor, gates: torch.Tensor) -> torch.Tensor:
    """SiLU on scalars, sigmoid gates on l = 1, 2: ``x [N, C, 9]``, ``gates [N, C, 2]``."""
    g = torch.sigmoid(gates) * _SIGMOID_NORM
    return torch.cat(
        [normalized_silu(x[..., :1]), x[..., 1:4] * g[..., :1], x[..., 4:] * g[..., 1:]], dim=-1
    )


@dataclass
class EdgeFeatures:
    """Per-edge geometry of a radius graph from source nodes j to destination nodes i.

    Attributes:
        i: ``[E]`` destination indices.
        j: ``[E]`` source indices.
        sh: ``[E, 9]`` spherical harmonics of ``u = (p_i - p_j) / r``.
        rbf: ``[E, n_radial]`` radial basis of ``|u|``.
        cutoff: ``[E]`` soft cut-off of ``|u|``.
        n_dst: number of destination nodes.
    """

    i: torch.Tensor
    j: torch.Tensor
    sh: torch.Tensor
    rbf: torch.Tensor
    cutoff: torch.Tensor
    n_dst: int


def edge_features(
    p_dst: torch.Tensor,
    p_src: torch.Tensor,
    i: torch.Tensor,
    j: torch.Tensor,
    r: float,
    basis: RadialBasis,
) -> EdgeFeatures:
    """Geometry of the edges ``(i, j)`` between ``p_dst [N_i, 3]`` and ``p_src [N_j, 3]`` at radius r."""
    u = (p_dst[i] - p_src[j]) / r
    norm = torch.sqrt((u * u).sum(dim=1))
    return EdgeFeatures(
        i, j, spherical_harmonics9(u), basis(norm), soft_cutoff(norm), p_dst.shape[0]
    )


def _paths(l_in_max: int) -> list[tuple[int, int, int]]:
    """Parity-preserving couplings ``l_in ⊗ l_sh → l_out`` (all ≤ 2), sorted by l_out."""
    out = [
        (a, b, c)
        for c in range(3)
        for a in range(l_in_max + 1)
        for b in range(3)
        if abs(a - b) <= c <= a + b and (a + b + c) % 2 == 0
    ]
    return out


class PointConv(nn.Module):
    """Equivariant convolution: per-l linear → depthwise tensor product with the edge harmonics,
    weighted per (channel, path) by a radial MLP and by the soft cut-off → sum over neighbours →
    per-l linear (+ linear skip from the destination) → gated nonlinearity.

    Args:
        c_in: source channels (``l_in_max`` 0: scalar ``[N, c_in, 1]`` input, 2: ``[N, c_in, 9]``).
        l_in_max: 0 or 2.
        c_mid: channels convolved.
        c_out: output channels ``[N, c_out, 9]``.
        c_skip: channels of the skip input (0: no skip); its layout may be scalar or full.
        n_radial: radial basis size.
        radial_hidden: hidden width of the radial MLP.
        avg_neighbors: normaliser of the neighbour sum.
    """

    def __init__(
        self,
        c_in: int,
        l_in_max: int,
        c_mid: int,
        c_out: int,
        c_skip: int,
        n_radial: int,
        radial_hidden: int,
        avg_neighbors: float,
    ) -> None:
        super().__init__()
        paths = _paths(l_in_max)
        k_in = (l_in_max + 1) ** 2
        # Clebsch-Gordan blocks, one per output l: columns (path, component), paths sorted by l_out.
        n_cols = sum(2 * c + 1 for *_, c in paths)
        C = torch.zeros(9, k_in, n_cols, dtype=torch.float64)
        col = 0
        for a, b, c in paths:
            w3j = o3.wigner_3j(a, b, c, dtype=torch.float64) * math.sqrt(2 * c + 1)  # [a, b, c]
            n = 2 * c + 1
            C[L_SLICE[b], L_SLICE[a], col : col + n] = w3j.permute(1, 0, 2)
            col += n
        starts = [0]
        for l in range(3):
            starts.append(starts[-1] + sum(2 * c + 1 for *_, c in paths if c == l))
        self.cg = [Constant(C[:, :, starts[l] : starts[l + 1]].reshape(9, -1)) for l in range(3)]
        self.n_paths_l = [sum(1 for *_, c in paths if c == l) for l in range(3)]
        self.k_in, self.n_paths, self.c_mid = k_in, len(paths), c_mid
        self.pre = EquivariantLinear(c_in, c_mid)
        self.radial = nn.Sequential(
            nn.Linear(n_radial, radial_hidden),
            NormalizedSiLU(),
            nn.Linear(radial_hidden, c_mid * len(paths)),
        )
        self.post = nn.ParameterList(
            [
                nn.Parameter(torch.randn(c_mid * n, c_out) / math.sqrt(c_mid * n))
                for n in self.n_paths_l
            ]
        )
        self.post_bias = nn.Parameter(torch.zeros(c_out))
        self.post_gate = nn.Linear(c_mid * self.n_paths_l[0], 2 * c_out)
        self.skip = EquivariantLinear(c_skip, c_out, bias=False) if c_skip else None
        self.skip_gate = nn.Linear(c_skip, 2 * c_out, bias=False) if c_skip else None
        self.norm = 1.0 / math.sqrt(float(avg_neighbors))
        self.c_out = c_out
        init_linear(self)

    def forward(
        self, h_src: torch.Tensor, edges: EdgeFeatures, h_skip: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``h_src [N_j, c_in, k_in]`` → ``[N_i, c_out, 9]``."""
        E, c, N = edges.i.shape[0], self.c_mid, edges.n_dst
        x = torch.index_select(self.pre(h_src), 0, edges.j)  # [E, c_mid, k_in]
        w = self.radial(edges.rbf).view(E, c, self.n_paths) * edges.cutoff[:, None, None]
        out, gate_in, p0 = [], None, 0
        for l, n in enumerate(self.n_paths_l):
            d = 2 * l + 1
            Z = (edges.sh @ self.cg[l].like(edges.sh)).view(E, self.k_in, n * d)  # [E, k_in, n d]
            m = x * Z if self.k_in == 1 else torch.bmm(x, Z)  # [E, c, n d]
            m = m.view(E, c, n, d) * w[:, :, p0 : p0 + n, None]  # one weight per (channel, path)
            p0 += n
            agg = m.new_zeros(N, c * n * d).index_add_(0, edges.i, m.view(E, -1)) * self.norm
            # per-l channel mix as one GEMM with post[l] ⊗ I_d
            out.append((agg @ torch.kron(self.post[l], _EYES[l].like(agg))).view(N, self.c_out, d))
            if l == 0:
                gate_in = agg
        y = torch.cat(out, dim=-1)
        y = torch.cat([y[..., :1] + self.post_bias[:, None], y[..., 1:]], dim=-1)
        g = self.post_gate(gate_in)
        if self.skip is not None and h_skip is not None:
            s = self.skip(h_skip)
            y = y + (s if s.shape[-1] == 9 else torch.nn.functional.pad(s, (0, 8)))
            g = g + self.skip_gate(h_skip[..., 0])
        return gate(y, g.view(N, self.c_out, 2))


@dataclass
class SceneGraph:
    """Geometry of one scene (no learned parts): nested node sets and their radius graphs.

    Attributes:
        centroid: ``[3]`` mean of the scene points in W; positions below are relative to it.
        positions: ``[raw [N, 3], S_1, ..., S_L]`` positions relative to the centroid, metres.
        rgb: ``[N, 3]`` colours of the raw points.
        fps: ``fps[k]`` indexes level k+1 inside level k (k = 0..L-1).
        down: ``down[k]`` edges (dst in level k+1, src in level k) at ``conv_radii[k]``.
        mid: edges within level L at ``conv_radii[L]``.
        up: edges (dst in level k, src in level k+1) at ``conv_radii[k]`` for k = 1..L-1,
            stored at index k - 1.
    """

    centroid: torch.Tensor
    positions: list[torch.Tensor]
    rgb: torch.Tensor
    fps: list[torch.Tensor]
    down: list[tuple[torch.Tensor, torch.Tensor]]
    mid: tuple[torch.Tensor, torch.Tensor]
    up: list[tuple[torch.Tensor, torch.Tensor]]

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> SceneGraph:
        """Move to ``device`` and cast positions and colours to ``dtype``."""

        def e(pair: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
            return pair[0].to(device), pair[1].to(device)

        return SceneGraph(
            self.centroid.to(device, dtype),
            [p.to(device, dtype) for p in self.positions],
            self.rgb.to(device, dtype),
            [f.to(device) for f in self.fps],
            [e(d) for d in self.down],
            e(self.mid),
            [e(u) for u in self.up],
        )


@torch.no_grad()
def build_scene_graph(
    xyz: torch.Tensor,
    rgb: torch.Tensor,
    scale_points: tuple[int, ...],
    conv_radii: tuple[float, ...],
    *,
    generator: torch.Generator | None = None,
) -> SceneGraph:
    """Sample the nested node sets and build the radius graphs of the encoder.

    Args:
        xyz: ``[N, 3]`` scene points in W, metres.
        rgb: ``[N, 3]`` colours in [0, 1].
        scale_points: node counts of levels 1..L (clipped to the points available).
        conv_radii: L + 1 radii in metres (see :class:`SceneGraph`).
        generator: if given, every level's farthest-point sampling starts at a random point
            (training's sampling variants); otherwise the node sets are deterministic and follow
            rigid motions of the cloud.

    Returns:
        The scene graph, on the device and dtype of ``xyz``.
    """
    centroid = xyz.mean(dim=0)
    positions = [xyz - centroid]
    fps = []
    for n in scale_points:
        idx = farthest_point_sampling(positions[-1], n, generator=generator)
        fps.append(idx)
        positions.append(positions[-1][idx])
    L = len(scale_points)
    down = [radius(positions[k + 1], positions[k], conv_radii[k]) for k in range(L)]
    mid = radius(positions[L], positions[L], conv_radii[L])
    up = [radius(positions[k], positions[k + 1], conv_radii[k]) for k in range(1, L)]
    return SceneGraph(centroid, positions, rgb, fps, down, mid, up)


def point_features(rgb: torch.Tensor) -> torch.Tensor:
    """Input scalars of raw points ``[N, 4, 1]``: a constant and the centred colours."""
    return torch.cat([torch.ones_like(rgb[:, :1]), rgb - 0.5], dim=1)[..., None]


class SceneEncoder(nn.Module):
    """Multi-scale U-Net of :class:`PointConv` layers over a :class:`SceneGraph`.

    Args:
        channels: feature channels of every level.
        conv_radii: L + 1 radii in metres.
        n_radial: radial basis size.
        radial_hidden: radial MLP width.
        avg_neighbors: neighbour-sum normaliser.
    """

    def __init__(
        self,
        channels: int,
        conv_radii: tuple[float, ...],
        n_radial: int,
        radial_hidden: int,
        avg_neighbors: float,
    ) -> None:
        super().__init__()
        C = channels
        self.radii = tuple(float(r) for r in conv_radii)
        L = len(self.radii) - 1
        self.basis = RadialBasis(n_radial)
        args = (n_radial, radial_hidden, avg_neighbors)
        self.down = nn.ModuleList(
            [PointConv(4, 0, C, C, 4, *args)]
            + [PointConv(C, 2, C, C, C, *args) for _ in range(L - 1)]
        )
        self.mid = PointConv(C, 2, C, C, C, *args)
        self.up = nn.ModuleList([PointConv(C, 2, C, C, C, *args) for _ in range(L - 1)])
        self.n_levels = L
        self.channels = C

    def forward(self, graph: SceneGraph) -> list[torch.Tensor]:
        """Return the descriptors ``[S_1 [N_1, C, 9], ..., S_L [N_L, C, 9]]`` of every scale."""
        P, L = graph.positions, self.n_levels
        if len(P) != L + 1:
            raise ValueError(f"scene graph has {len(P) - 1} levels, encoder expects {L}")
        h = point_features(graph.rgb)
        skips = []
        for k in range(L):
            e = edge_features(P[k + 1], P[k], *graph.down[k], self.radii[k], self.basis)
            h = self.down[k](h, e, h[graph.fps[k]])
            skips.append(h)
        e = edge_features(P[L], P[L], *graph.mid, self.radii[L], self.basis)
        h = self.mid(h, e, h)
        out = [h]
        for k in range(L - 1, 0, -1):  # from level k+1 to level k
            e = edge_features(P[k], P[k + 1], *graph.up[k - 1], self.radii[k], self.basis)
            h = self.up[k - 1](h, e, skips[k - 1])
            out.append(h)
        return out[::-1]
