"""Farthest-point sampling, radius graphs, kNN and voxel downsampling against brute force."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from manip_system.learning.neighbors import farthest_point_sampling, knn, radius, voxel_downsample


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """One intra-op thread here (restored after): on the shared 2-core CPU two threads spin-wait."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _cloud(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    return torch.rand(n, 3, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _brute_fps(p: np.ndarray, n: int, start: int) -> list[int]:
    chosen = [start]
    while len(chosen) < n:
        d = np.min(((p[:, None, :] - p[chosen][None]) ** 2).sum(-1), axis=1)
        d[chosen] = -1
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_brute_force_and_starts_far_from_centroid():
    x = _cloud(200)
    idx = farthest_point_sampling(x, 30)
    p = x.numpy()
    start = int(np.argmax(((p - p.mean(0)) ** 2).sum(1)))
    assert idx.tolist() == _brute_fps(p, 30, start)
    assert len(set(idx.tolist())) == 30


def test_fps_with_generator_is_deterministic():
    x = _cloud(500)
    a = farthest_point_sampling(x, 40, generator=torch.Generator().manual_seed(3))
    b = farthest_point_sampling(x, 40, generator=torch.Generator().manual_seed(3))
    c = farthest_point_sampling(x, 40, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    start = int(torch.randint(500, (1,), generator=torch.Generator().manual_seed(3)))
    assert a.tolist() == _brute_fps(x.numpy(), 40, start)


def test_fps_invariant_to_order_and_rigid_motion():
    x = _cloud(400, 1)
    perm = torch.randperm(400, generator=torch.Generator().manual_seed(0))
    a = x[farthest_point_sampling(x, 50)]
    b = x[perm][farthest_point_sampling(x[perm], 50)]
    assert torch.equal(a, b)
    R = torch.linalg.qr(
        torch.randn(3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    )[0]
    y = x @ R.T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    assert torch.equal(farthest_point_sampling(x, 50), farthest_point_sampling(y, 50))


def test_fps_more_than_available_and_coincident_points():
    x = torch.zeros(5, 3)
    idx = farthest_point_sampling(x, 10)
    assert sorted(idx.tolist()) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="n must be >= 1"):
        farthest_point_sampling(x, 0)
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        farthest_point_sampling(torch.zeros(5, 2), 2)


def test_radius_matches_brute_force():
    q, s = _cloud(300, 2), _cloud(700, 3)
    i, j = radius(q, s, 0.1)
    d = torch.cdist(q, s)
    expected = set(zip(*torch.nonzero(d < 0.1, as_tuple=True)))
    got = set(zip(i.tolist(), j.tolist()))
    assert got == {(int(a), int(b)) for a, b in expected}
    assert torch.all(i[1:] >= i[:-1])  # sorted by query


def test_radius_per_source_radii_and_cap():
    q, s = _cloud(100, 4), _cloud(300, 5)
    r = torch.where(torch.arange(300) % 2 == 0, 0.05, 0.2).to(torch.float64)
    i, j = radius(q, s, r)
    d = torch.cdist(q, s)
    assert torch.all(d[i, j] < r[j])
    assert len(i) == int((d < r[None]).sum())
    i, j = radius(q, s, 0.3, max_num_neighbors=5)
    counts = torch.bincount(i, minlength=100)
    assert int(counts.max()) <= 5
    for a in range(0, 100, 17):  # the kept neighbours are the nearest ones
        kept = d[a, j[i == a]]
        assert kept.max() <= torch.sort(d[a])[0][len(kept) - 1] + 1e-12
    with pytest.raises(ValueError, match="r must be > 0"):
        radius(q, s, 0.0)


def test_knn_matches_sorted_distances():
    q, s = _cloud(50, 6), _cloud(400, 7)
    idx, dist = knn(q, s, 8)
    d = torch.cdist(q, s)
    ref = torch.sort(d, dim=1)[0][:, :8]
    assert torch.allclose(dist, ref, atol=1e-12)
    assert torch.allclose(d.gather(1, idx), ref, atol=1e-12)
    with pytest.raises(ValueError, match="k must be in"):
        knn(q, s, 401)


def test_voxel_downsample_matches_brute_force():
    x = _cloud(2000, 8)
    rgb = _cloud(2000, 9)
    v, c = voxel_downsample(x, 0.25, rgb)
    keys = np.floor(x.numpy() / 0.25).astype(int)
    groups: dict[tuple, list[int]] = {}
    for n, k in enumerate(map(tuple, keys)):
        groups.setdefault(k, []).append(n)
    assert v.shape == (len(groups), 3)
    for row, k in enumerate(sorted(groups)):
        members = groups[k]
        assert np.allclose(v[row].numpy(), x.numpy()[members].mean(0), atol=1e-12)
        assert np.allclose(c[row].numpy(), rgb.numpy()[members].mean(0), atol=1e-12)
    with pytest.raises(ValueError, match="voxel_size must be > 0"):
        voxel_downsample(x, -1.0)


def test_fast_enough_for_5k_points():
    x = _cloud(5000, 10, torch.float32)
    t0 = time.perf_counter()
    farthest_point_sampling(x, 1024)
    radius(x, x, 0.03)
    knn(x, x, 16)
    voxel_downsample(x, 0.01)
    elapsed = time.perf_counter() - t0
    assert elapsed < 3.0, f"neighbourhood utilities took {elapsed:.2f} s for 5k points"
