"""Point-cloud neighbourhoods in plain PyTorch: farthest-point sampling, radius graphs, kNN, voxels.

All functions take ``[N, 3]`` floating tensors in metres, work on CPU or CUDA, and never need
gradients (they return indices; callers recompute differentiable offsets from them).

>>> import torch
>>> xyz = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.1, 0, 0]])
>>> farthest_point_sampling(xyz, 2).tolist()
[1, 0]
>>> q, s = radius(xyz[:1], xyz, 0.5)
>>> s.tolist()
[0, 2]
"""

from __future__ import annotations

import numpy as np
import torch

#: Rows of the query cloud processed at once when forming dense distance blocks.
_CHUNK = 1024


def _check_xyz(name: str, xyz: torch.Tensor) -> None:
    if not isinstance(xyz, torch.Tensor) or xyz.ndim != 2 or xyz.shape[1] != 3:
        shape = tuple(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise ValueError(f"{name} must be a [N, 3] tensor, got {shape}")


def farthest_point_sampling(
    xyz: torch.Tensor, n: int, *, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Select ``min(n, N)`` points greedily, each farthest from those already chosen.

    Selection runs in float64 on the CPU so it does not depend on the model dtype. Without a
    generator the first point is the one farthest from the centroid, which makes the selected set
    independent of point order and of rigid motions of the cloud (up to exact ties).

    Args:
        xyz: ``[N, 3]`` positions (N >= 1).
        n: number of points to select (>= 1).
        generator: if given, the first point is drawn uniformly with it instead.

    Returns:
        ``[min(n, N)]`` int64 indices into ``xyz`` (on its device), in selection order, no repeats.
    """
    _check_xyz("xyz", xyz)
    if n < 1:
        raise ValueError(f"farthest_point_sampling: n must be >= 1, got {n}")
    N = xyz.shape[0]
    if N == 0:
        raise ValueError("farthest_point_sampling: empty cloud")
    m = min(int(n), N)
    p = xyz.detach().to("cpu", torch.float64).numpy()
    if generator is None:
        start = int(np.argmax(((p - p.mean(axis=0)) ** 2).sum(axis=1)))
    else:
        start = int(torch.randint(N, (1,), generator=generator).item())
    out = np.empty(m, dtype=np.int64)
    d = np.full(N, np.inf)
    x, y, z = (np.ascontiguousarray(p[:, c]) for c in range(3))
    t, t2 = np.empty(N), np.empty(N)
    i = start
    for k in range(m):  # in-place per-coordinate arithmetic: no temporaries in the loop
        out[k] = i
        np.subtract(x, x[i], out=t)
        np.multiply(t, t, out=t)
        np.subtract(y, y[i], out=t2)
        np.multiply(t2, t2, out=t2)
        t += t2
        np.subtract(z, z[i], out=t2)
        np.multiply(t2, t2, out=t2)
        t += t2
        np.minimum(d, t, out=d)
        d[i] = -1.0  # never pick a chosen point again, even among coincident ones
        i = int(d.argmax())
    return torch.from_numpy(out).to(xyz.device)


def radius(
    query: torch.Tensor,
    source: torch.Tensor,
    r: float | torch.Tensor,
    *,
    max_num_neighbors: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """All pairs ``(i, j)`` with ``|query[i] - source[j]| < r`` (or ``< r[j]``).

    Args:
        query: ``[Q, 3]`` positions.
        source: ``[S, 3]`` positions.
        r: radius in metres (> 0), or one radius per source point ``[S]``.
        max_num_neighbors: keep at most this many nearest sources per query (None: all).

    Returns:
        ``(i_query [E], j_source [E])`` int64, sorted by query index.
    """
    _check_xyz("query", query)
    _check_xyz("source", source)
    if isinstance(r, torch.Tensor):
        if tuple(r.shape) != (source.shape[0],) or not bool((r > 0).all()):
            raise ValueError(f"radius: per-source r must be [{source.shape[0]}] and > 0")
        r = r.detach().to(query.dtype)
    elif not r > 0:
        raise ValueError(f"radius: r must be > 0, got {r}")
    dev = query.device
    if query.shape[0] == 0 or source.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return empty, empty
    q, s = query.detach(), source.detach().to(query.dtype)
    qi, sj = [], []
    for a in range(0, q.shape[0], _CHUNK):
        d = torch.cdist(q[a : a + _CHUNK], s)
        if max_num_neighbors is not None and max_num_neighbors < s.shape[0]:
            dk, jk = torch.topk(d, max_num_neighbors, dim=1, largest=False)
            ii, kk = torch.nonzero(dk < r, as_tuple=True)
            qi.append(ii + a)
            sj.append(jk[ii, kk])
        else:
            ii, jj = torch.nonzero(d < r, as_tuple=True)
            qi.append(ii + a)
            sj.append(jj)
    return torch.cat(qi), torch.cat(sj)


def knn(query: torch.Tensor, source: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest source points of every query point.

    Args:
        query: ``[Q, 3]`` positions.
        source: ``[S, 3]`` positions, S >= k.
        k: neighbours per query (>= 1).

    Returns:
        ``(index [Q, k] int64, distance [Q, k])``, nearest first.
    """
    _check_xyz("query", query)
    _check_xyz("source", source)
    if k < 1 or k > source.shape[0]:
        raise ValueError(f"knn: k must be in [1, {source.shape[0]}] (source size), got {k}")
    q, s = query.detach(), source.detach().to(query.dtype)
    idx, dist = [], []
    for a in range(0, q.shape[0], _CHUNK):
        d, j = torch.topk(torch.cdist(q[a : a + _CHUNK], s), k, dim=1, largest=False)
        idx.append(j)
        dist.append(d)
    if not idx:
        return torch.zeros(0, k, dtype=torch.long, device=q.device), q.new_zeros(0, k)
    return torch.cat(idx), torch.cat(dist)


def voxel_downsample(
    xyz: torch.Tensor, voxel_size: float, rgb: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Replace the points of every occupied voxel by their mean (and mean colour).

    The voxel grid is aligned with the axes of the cloud's frame, so this is a preprocessing step
    (perception), not part of the equivariant model.

    Args:
        xyz: ``[N, 3]`` positions in metres.
        voxel_size: voxel edge in metres (> 0).
        rgb: optional ``[N, 3]`` colours averaged the same way.

    Returns:
        ``(xyz [M, 3], rgb [M, 3] or None)``, voxels in lexicographic order of their grid index.
    """
    _check_xyz("xyz", xyz)
    if not voxel_size > 0:
        raise ValueError(f"voxel_downsample: voxel_size must be > 0, got {voxel_size}")
    if rgb is not None and rgb.shape != xyz.shape:
        raise ValueError(
            f"voxel_downsample: rgb must be {tuple(xyz.shape)}, got {tuple(rgb.shape)}"
        )
    if xyz.shape[0] == 0:
        return xyz, rgb
    key = torch.floor(xyz.detach() / voxel_size).to(torch.long)
    _, inverse = torch.unique(key, dim=0, return_inverse=True)
    M = int(inverse.max()) + 1
    count = torch.zeros(M, dtype=xyz.dtype, device=xyz.device).index_add_(
        0, inverse, torch.ones_like(xyz[:, 0])
    )
    mean_xyz = torch.zeros(M, 3, dtype=xyz.dtype, device=xyz.device).index_add_(0, inverse, xyz)
    mean_xyz = mean_xyz / count[:, None]
    mean_rgb = None
    if rgb is not None:
        mean_rgb = torch.zeros(M, 3, dtype=rgb.dtype, device=rgb.device).index_add_(0, inverse, rgb)
        mean_rgb = mean_rgb / count[:, None].to(rgb.dtype)
    return mean_xyz, mean_rgb
