"""Benchmark of the diffusion core: IGSO(3) sampling and training-batch building (``manip-system bench diffusion``).

Measures, as medians over repeats on the current machine (CPU unless CUDA is asked for):

- drawing 10k IGSO(3) rotations at one ε, with the inverse-CDF table already cached, and cold
  (the table built inside the timing);
- drawing 10k rotations with a distinct ε per draw (10k tables);
- building one training batch with :func:`manip_system.learning.diffusion.corrupt`: a 2k-point
  scene, a 500-point grasp cloud, 20 noisy poses over the default training intervals, float32;
  and its two parts (contact counts; noise draws and targets), and the batch with the contact
  counts computed once per demonstration beforehand.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable

import torch

from manip_system.core.config import to_dict
from manip_system.learning import diffusion, igso3, se3
from manip_system.learning.schedules import TrainTimeConfig, sample_train_times


def _median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return {
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "max_ms": max(times),
        "repeats": repeats,
    }


def _demo(n_scene: int, n_grasp: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pick-like demo: a grasp cloud (gripper-sized blob in G), a scene with a quarter of its
    points touching the grasp cloud at X₀ and the rest spread over a 1 m table area (float32)."""
    g = torch.Generator().manual_seed(seed)
    X0 = se3.make_pose(
        se3.random_rotation(1, g, dtype=torch.float64)[0],
        torch.tensor([0.5, 0.0, 0.2], dtype=torch.float64),
    )
    grasp = 0.04 * torch.randn(n_grasp, 3, generator=g, dtype=torch.float64)
    n_near = n_scene // 4
    near = grasp[torch.randint(n_grasp, (n_near,), generator=g)] + 0.01 * torch.randn(
        n_near, 3, generator=g, dtype=torch.float64
    )
    far = torch.rand(n_scene - n_near, 3, generator=g, dtype=torch.float64) * torch.tensor(
        [1.0, 1.0, 0.3], dtype=torch.float64
    )
    scene = torch.cat((se3.apply(X0, near), far))
    return X0.float(), scene.float(), grasp.float()


def run(repeats: int = 30, threads: int = 1, device: str = "cpu") -> dict:
    """Time IGSO(3) sampling and batch building.

    Args:
        repeats: timed repetitions per figure (the median is reported).
        threads: torch intra-op threads during the run (restored afterwards); 1 by default, as the
            ops are small and a second thread only adds contention on a shared 2-core machine.
        device: "cpu" or "cuda".

    Returns:
        A JSON-ready dict with machine info, torch version, settings and timings in milliseconds.
    """
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        dev = torch.device(device)
        g = torch.Generator(device=dev).manual_seed(0)
        eps = 0.5
        results: dict[str, dict] = {}
        results["igso3_sample_10k_cached"] = _median_ms(
            lambda: igso3.sample(eps, 10_000, g, device=dev), repeats
        )

        def cold() -> None:
            igso3._cached_table.cache_clear()
            igso3.sample(eps, 10_000, g, device=dev)

        results["igso3_sample_10k_cold"] = _median_ms(cold, repeats)
        eps_each = (
            torch.rand(10_000, generator=torch.Generator().manual_seed(1), dtype=torch.float64).to(
                dev
            )
            * 3.1
            + 1e-3
        )
        results["igso3_sample_10k_per_draw_eps"] = _median_ms(
            lambda: igso3.sample(eps_each, 10_000, g, device=dev), max(3, repeats // 10), warmup=1
        )

        cfg = diffusion.DiffusionConfig()
        times_cfg = TrainTimeConfig()
        X0, scene, grasp = (x.to(dev) for x in _demo(2000, 500, seed=2))
        t = sample_train_times(times_cfg, g, device=dev)

        def batch() -> None:
            diffusion.corrupt(X0, scene, grasp, t, cfg, g)

        results["training_batch"] = _median_ms(batch, repeats)
        counts = diffusion.contact_counts(X0, scene, grasp, cfg.contact_radius)
        results["training_batch_precomputed_counts"] = _median_ms(
            lambda: diffusion.corrupt(X0, scene, grasp, t, cfg, g, counts=counts), repeats
        )
        results["training_batch.contact_counts"] = _median_ms(
            lambda: diffusion.contact_counts(X0, scene, grasp, cfg.contact_radius), repeats
        )
        x_ref = grasp[:20]
        results["training_batch.noise_and_targets"] = _median_ms(
            lambda: diffusion.apply_noise(
                X0, x_ref, *diffusion.draw_noise(t, cfg.kernel, g), t, cfg.kernel
            ),
            repeats,
        )
        b = diffusion.corrupt(X0, scene, grasp, t, cfg, g)
        return {
            "benchmark": "diffusion",
            "machine": {
                "platform": platform.platform(),
                "processor": platform.processor() or platform.machine(),
                "cpu_count": os.cpu_count(),
                "python": platform.python_version(),
                "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
            },
            "torch": torch.__version__,
            "torch_threads": threads,
            "repeats": repeats,
            "settings": {
                "igso3_eps": eps,
                "igso3_table_points": igso3.TABLE_POINTS,
                "scene_points": int(scene.shape[0]),
                "grasp_points": int(grasp.shape[0]),
                "noisy_poses": int(t.shape[0]),
                "dtype": str(X0.dtype),
                "in_contact": b.in_contact,
                "diffusion_config": to_dict(cfg),
                "train_times": to_dict(times_cfg),
            },
            "timings_ms": {k: round(v["median_ms"], 3) for k, v in results.items()},
            "timings_detail": {
                k: {kk: round(vv, 3) if isinstance(vv, float) else vv for kk, vv in v.items()}
                for k, v in results.items()
            },
        }
    finally:
        torch.set_num_threads(old_threads)
