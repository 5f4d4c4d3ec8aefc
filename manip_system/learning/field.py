"""Descriptor fields: the time-conditioned scene field at query points and the grasp-side field.

Scene field. At a query point y (relative to the scene centroid) and time t, for every scale s the
nodes j of S_s within ``field_radii[s]`` contribute, with the soft cut-off c (so the field is
continuous in y) and an attention gate ``a_j = σ(k_j + ρ_a(|y - p_j|) + τ_s(t))``:

    node term      Σ_j c · a_j · h_j                             (the node's descriptor, l ≤ 2)
    geometry term  Σ_j c · (g_j ⊙ ρ_g(|y - p_j|)) ⊗ Y((y - p_j) / r_s)

``k_j``, ``g_j`` (linear in the node scalars) and the per-scale channel mix of ``h_j`` are
precomputed once per scene (:meth:`SceneField.precompute`), so a query costs a few gathers and
multiply-adds per edge; both neighbour sums are sparse (CSR) by dense matrix products. Node terms of
all scales sum into one descriptor; geometry terms are summed per scale, mixed per l and added; the
result is gated per channel by the time embedding.

Grasp field. The grasp cloud O_e (in G) is reduced by farthest-point sampling to ``grasp_points``
query points x_i; two convolutions (raw points → query points, query points → query points) give
descriptors f_i, and a scalar head gives non-negative weights ``w_i = softplus(·)``; both are modulated
by the time embedding at score time. Everything uses relative positions only, so f_i rotate with
O_e and are unchanged by its translation.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
from torch import nn

from manip_system.learning.encoder import (
    SLOT_INDEX,
    EquivariantLinear,
    PointConv,
    RadialBasis,
    edge_features,
    init_linear,
    point_features,
    soft_cutoff,
    spherical_harmonics9,
)
from manip_system.learning.neighbors import farthest_point_sampling, radius


def channel_gate(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Scale every (channel, l) block of ``x [..., C, 9]`` by ``1 + g``, ``g [..., C, 3]`` (equivariant)."""
    return x * (1.0 + torch.index_select(g, -1, SLOT_INDEX.like_index(g)))


def _crow(rows: torch.Tensor, n_rows: int) -> torch.Tensor:
    """CSR row offsets ``[n_rows + 1]`` of entries sorted by row."""
    crow = rows.new_zeros(n_rows + 1)
    torch.cumsum(torch.bincount(rows, minlength=n_rows), 0, out=crow[1:])
    return crow


def _csr(crow: torch.Tensor, cols: torch.Tensor, values: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """A CSR matrix from row offsets (:func:`_crow`) and entries sorted by row (differentiable in
    ``values``)."""
    with warnings.catch_warnings():  # torch flags CSR as beta once per process
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(crow, cols, values, shape, check_invariants=False)


@dataclass
class SceneNodes:
    """The nodes of all scales, concatenated, with what the field needs (precomputed per scene).

    Attributes:
        positions: ``[N, 3]`` relative to the scene centroid (scale 1 first, then 2, ...).
        features: ``[N, C_out, 9]`` encoder descriptors already mixed by their scale's linear map
            (the mix commutes with the neighbour sum, so it is applied once per node).
        keys: ``[N]`` attention logits.
        geo: ``[N, n_geo]`` scalars of the geometry term.
        scale: ``[N]`` int64 scale index of every node.
        radius: ``[N]`` field radius of every node's scale, metres.
    """

    positions: torch.Tensor
    features: torch.Tensor
    keys: torch.Tensor
    geo: torch.Tensor
    scale: torch.Tensor
    radius: torch.Tensor

    def scale_positions(self, s: int) -> torch.Tensor:
        """``[N_s, 3]`` node positions of scale s."""
        return self.positions[self.scale == s]


class SceneField(nn.Module):
    """Time-conditioned equivariant descriptors of the scene at arbitrary query points.

    All scales are handled in one pass: every node carries its scale's radius; node terms are
    mixed per scale before the sum (at encoding time), geometry terms are summed per scale and
    mixed after.

    Args:
        channels: encoder channels C.
        out_channels: descriptor channels.
        field_radii: one radius per scale, metres.
        n_radial: radial basis size.
        n_geo: channels of the geometry term.
        time_dim: size of the time embedding.
        avg_neighbors: neighbour-sum normaliser.
    """

    def __init__(
        self,
        channels: int,
        out_channels: int,
        field_radii: tuple[float, ...],
        n_radial: int,
        n_geo: int,
        time_dim: int,
        avg_neighbors: float,
    ) -> None:
        super().__init__()
        S = len(field_radii)
        self.radii = tuple(float(r) for r in field_radii)
        self.basis = RadialBasis(n_radial)
        self.key = nn.ModuleList([nn.Linear(channels, 1) for _ in range(S)])
        self.geo = nn.ModuleList([nn.Linear(channels, n_geo) for _ in range(S)])
        self.rad_att = nn.Parameter(torch.randn(S, n_radial) / math.sqrt(n_radial))
        self.rad_geo = nn.Parameter(torch.randn(n_radial, S * n_geo) / math.sqrt(n_radial))
        self.time_att = nn.Linear(time_dim, S)
        self.node_mix = nn.ModuleList(
            [EquivariantLinear(channels, out_channels, bias=False) for _ in range(S)]
        )
        self.geo_mix = EquivariantLinear(S * n_geo, out_channels)
        self.time_gate = nn.Linear(time_dim, 3 * out_channels)
        self.norm = 1.0 / math.sqrt(float(avg_neighbors))
        self.out_channels, self.n_geo, self.n_scales = out_channels, n_geo, S
        init_linear(self)

    def precompute(self, positions: list[torch.Tensor], features: list[torch.Tensor]) -> SceneNodes:
        """Concatenate the scales and attach attention keys and geometry scalars to their nodes."""
        if len(features) != self.n_scales or len(positions) != self.n_scales:
            raise ValueError(f"field has {self.n_scales} scales, got {len(features)} feature sets")
        keys = torch.cat([k(h[..., 0]).squeeze(-1) for k, h in zip(self.key, features)])
        geo = torch.cat([g(h[..., 0]) for g, h in zip(self.geo, features)])
        p = positions[0]
        scale = torch.cat(
            [
                torch.full((x.shape[0],), s, dtype=torch.long, device=p.device)
                for s, x in enumerate(positions)
            ]
        )
        radii = torch.tensor(self.radii, dtype=p.dtype, device=p.device)[scale]
        mixed = torch.cat([m(h) for m, h in zip(self.node_mix, features)])
        return SceneNodes(torch.cat(positions), mixed, keys, geo, scale, radii)

    def forward(
        self, y: torch.Tensor, batch: torch.Tensor, temb: torch.Tensor, nodes: SceneNodes
    ) -> torch.Tensor:
        """Evaluate the field.

        Args:
            y: ``[Q, 3]`` query points relative to the scene centroid, metres.
            batch: ``[Q]`` index of the time (pose) each query belongs to.
            temb: ``[B, time_dim]`` time embeddings.
            nodes: the scene's precomputed nodes.

        Returns:
            ``[Q, out_channels, 9]`` descriptors in the world frame's orientation.
        """
        Q, S, G = y.shape[0], self.n_scales, self.n_geo
        # Edges come sorted by query, then node; nodes are stored scale by scale, so the edges of
        # one (query, scale) pair are contiguous: both sums below are CSR products, no scatter.
        i, j = radius(y, nodes.positions, nodes.radius)
        s = torch.index_select(nodes.scale, 0, j)
        u = (torch.index_select(y, 0, i) - torch.index_select(nodes.positions, 0, j)) / (
            torch.index_select(nodes.radius, 0, j)[:, None]
        )
        norm = torch.sqrt((u * u).sum(dim=1))
        rbf, cut = self.basis(norm), soft_cutoff(norm)
        # radial attention and geometry weights of all scales in one product, then the edge's own
        W = torch.cat([self.rad_att.T[:, :, None], self.rad_geo.view(-1, S, G)], 2)
        E = j.shape[0]
        edge_scale = torch.arange(E, device=j.device) * S + s  # row of (edge, its scale)
        radial = torch.index_select((rbf @ W.view(-1, S * (1 + G))).view(E * S, 1 + G), 0, edge_scale)
        t_att = self.time_att(temb).reshape(-1)  # [B * S]
        t_edge = torch.index_select(t_att, 0, torch.index_select(batch, 0, i) * S + s)
        att = torch.sigmoid(torch.index_select(nodes.keys, 0, j) + radial[:, 0] + t_edge) * cut
        g = torch.index_select(nodes.geo, 0, j) * radial[:, 1:] * cut[:, None]
        C, N = self.out_channels, nodes.features.shape[0]
        # node term Σ_j a_qj h_j: sparse [Q, N] × dense [N, C·9]
        x = (_csr(_crow(i, Q), j, att, (Q, N)) @ nodes.features.view(N, C * 9)).view(Q, C, 9)
        # geometry term: per (query, scale), Σ_edges g ⊗ Y, one sparse [Q·S, E] product per
        # harmonic with Y_m as its values (the [E, G, 9] outer product is never formed)
        Y = spherical_harmonics9(u, by_row=True)
        crow, edges = _crow(i * S + s, Q * S), torch.arange(E, device=j.device)
        geo = torch.stack([_csr(crow, edges, Y[m], (Q * S, E)) @ g for m in range(9)], dim=2)
        x = (x + self.geo_mix(geo.view(Q, S * G, 9))) * self.norm
        g = self.time_gate(temb).view(-1, self.out_channels, 3)[batch]
        return channel_gate(x, g)


@dataclass
class GraspEncoding:
    """Time-independent part of the grasp field (computed once per grasp cloud).

    Attributes:
        points: ``[M, 3]`` query points x_i in G, metres.
        features: ``[M, C_g, 9]`` descriptors f_i (G orientation).
        weight_logits: ``[M]`` pre-activation weights.
    """

    points: torch.Tensor
    features: torch.Tensor
    weight_logits: torch.Tensor

    def __len__(self) -> int:
        return int(self.points.shape[0])


class GraspField(nn.Module):
    """Descriptors and non-negative weights at query points of the grasp cloud O_e.

    Args:
        channels: hidden channels.
        out_channels: descriptor channels C_g.
        n_points: query points per grasp cloud (farthest-point sampled).
        radii: ``(raw → query, query → query)`` convolution radii, metres.
        n_radial: radial basis size.
        radial_hidden: radial MLP width.
        time_dim: size of the time embedding.
        avg_neighbors: neighbour-sum normaliser.
    """

    def __init__(
        self,
        channels: int,
        out_channels: int,
        n_points: int,
        radii: tuple[float, float],
        n_radial: int,
        radial_hidden: int,
        time_dim: int,
        avg_neighbors: float,
    ) -> None:
        super().__init__()
        args = (n_radial, radial_hidden, avg_neighbors)
        self.n_points = int(n_points)
        self.radii = (float(radii[0]), float(radii[1]))
        self.basis = RadialBasis(n_radial)
        self.conv0 = PointConv(4, 0, channels, channels, 4, *args)
        self.conv1 = PointConv(channels, 2, channels, channels, channels, *args)
        self.out = EquivariantLinear(channels, out_channels)
        self.weight_head = nn.Linear(channels, 1)
        self.time_gate = nn.Linear(time_dim, 3 * out_channels)
        self.time_weight = nn.Linear(time_dim, 1)
        self.out_channels = out_channels
        init_linear(self)

    def encode(self, xyz: torch.Tensor, rgb: torch.Tensor) -> GraspEncoding:
        """Encode a grasp cloud ``xyz [N, 3]`` (in G, metres), ``rgb [N, 3]``."""
        idx = farthest_point_sampling(xyz, self.n_points)
        q = xyz[idx]
        with torch.no_grad():
            e0 = radius(q, xyz, self.radii[0])
            e1 = radius(q, q, self.radii[1])
        f_raw = point_features(rgb)
        h = self.conv0(f_raw, edge_features(q, xyz, *e0, self.radii[0], self.basis), f_raw[idx])
        h = self.conv1(h, edge_features(q, q, *e1, self.radii[1], self.basis), h)
        return GraspEncoding(q, self.out(h), self.weight_head(h[..., 0]).squeeze(-1))

    def forward(self, enc: GraspEncoding, temb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Time-modulated descriptors ``[B, M, C_g, 9]`` and weights ``[B, M]`` (>= 0)."""
        g = self.time_gate(temb).view(-1, 1, self.out_channels, 3)
        f = channel_gate(enc.features[None], g)
        w = torch.nn.functional.softplus(enc.weight_logits[None, :] + self.time_weight(temb))
        return f, w
