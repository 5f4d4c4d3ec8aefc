"""Descriptor fields: the time-conditioned scene field at query points and the grasp-side field.

Scene field. At a query point y (relative to the scene centroid) and time t, for every scale s the
nodes j of S_s within ``field_radii[s]`` contribute, with the soft cut-off c (so the field is
continuous in y) and an attention gate ``a_j = σ(k_j + ρ_a(|y - p_j|) + τ_s(t))``:

    node term      Σ_j c · a_j · h_j                             (the node's descriptor, l ≤ 2)
    geometry term  Σ_j c · (g_j ⊙ ρ_g(|y - p_j|)) ⊗ Y((y - p_j) / r_s)

``k_j`` and ``g_j`` are linear in the node scalars and precomputed once per scene
(:meth:`SceneField.precompute`), so a query costs one gather and a few multiply-adds per edge.
The scales are concatenated, mixed per l, and gated per channel by the time embedding.

Grasp field. The grasp cloud O_e (in G) is reduced by farthest-point sampling to ``grasp_points``
query points x_i; two convolutions (raw points → query points, query points → query points) give
descriptors f_i, and a scalar head gives non-negative weights ``w_i = softplus(·)``; both are modulated
by the time embedding at score time. Everything uses relative positions only, so f_i rotate with
O_e and are unchanged by its translation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from manip_system.learning.encoder import (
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
    g = 1.0 + g
    return torch.cat([x[..., :1] * g[..., :1], x[..., 1:4] * g[..., 1:2], x[..., 4:] * g[..., 2:]], dim=-1)


@dataclass
class SceneNodes:
    """Per-scale node data the field needs (precomputed once per scene).

    Attributes:
        positions: per scale ``[N_s, 3]`` relative to the scene centroid.
        features: per scale ``[N_s, C, 9]`` encoder descriptors.
        keys: per scale ``[N_s]`` attention logits.
        geo: per scale ``[N_s, n_geo]`` scalars of the geometry term.
    """

    positions: list[torch.Tensor]
    features: list[torch.Tensor]
    keys: list[torch.Tensor]
    geo: list[torch.Tensor]


class SceneField(nn.Module):
    """Time-conditioned equivariant descriptors of the scene at arbitrary query points.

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
        self.rad_att = nn.ModuleList([nn.Linear(n_radial, 1, bias=False) for _ in range(S)])
        self.rad_geo = nn.ModuleList([nn.Linear(n_radial, n_geo, bias=False) for _ in range(S)])
        self.time_att = nn.Linear(time_dim, S)
        self.mix = EquivariantLinear(S * (channels + n_geo), out_channels)
        self.time_gate = nn.Linear(time_dim, 3 * out_channels)
        self.norm = 1.0 / math.sqrt(float(avg_neighbors))
        self.out_channels = out_channels
        init_linear(self)

    def precompute(self, positions: list[torch.Tensor], features: list[torch.Tensor]) -> SceneNodes:
        """Attach attention keys and geometry scalars to the nodes of every scale."""
        if len(features) != len(self.radii):
            raise ValueError(f"field has {len(self.radii)} scales, got {len(features)} feature sets")
        keys = [k(h[..., 0]).squeeze(-1) for k, h in zip(self.key, features)]
        geo = [g(h[..., 0]) for g, h in zip(self.geo, features)]
        return SceneNodes(list(positions), list(features), keys, geo)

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
        Q = y.shape[0]
        t_att = self.time_att(temb)  # [B, S]
        parts = []
        for s, r in enumerate(self.radii):
            p, h = nodes.positions[s], nodes.features[s]
            i, j = radius(y, p, r)
            u = (y[i] - p[j]) / r
            norm = torch.sqrt((u * u).sum(dim=1))
            rbf, cut = self.basis(norm), soft_cutoff(norm)
            att = torch.sigmoid(
                nodes.keys[s][j] + self.rad_att[s](rbf).squeeze(-1) + t_att[batch[i], s]
            ) * cut
            node_msg = torch.index_select(h, 0, j) * att[:, None, None]
            g = torch.index_select(nodes.geo[s], 0, j) * self.rad_geo[s](rbf) * cut[:, None]
            geo_msg = g[:, :, None] * spherical_harmonics9(u)[:, None, :]
            msg = torch.cat([node_msg, geo_msg], dim=1)
            parts.append(msg.new_zeros((Q,) + msg.shape[1:]).index_add_(0, i, msg))
        x = self.mix(torch.cat(parts, dim=1) * self.norm)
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
