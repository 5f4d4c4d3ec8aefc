"""Benchmark of the score model (``manip-system bench model --json``).

On a synthetic 2k-point scene (a table with two objects, in W) and a 300-point gripper cloud (in G)
it times, as medians over repeats on the current machine (``min_times_s``: the fastest repeat;
``cpu_times_s``: median CPU time of this process, which with one thread approximates the wall
time of an idle machine when the CPU is shared with other jobs):

- ``prepare_scene``: farthest-point sampling and radius graphs (no learned parts);
- ``encode_scene``: the whole per-observation encoding, graph included;
- ``score_16``: one ``score`` call for 16 poses without gradients (grasp encoding cached, as in
  sampling), and ``score_16_with_grasp``: the same including the grasp encoding;
- ``train_step_20``: one training step for 20 noisy poses of one demo: corruption
  (:func:`manip_system.learning.diffusion.corrupt`), scene encoding from the prepared graph, score,
  loss, backward and an Adam update; ``train_step_20_with_graph`` also rebuilds the graph.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable

import torch

from manip_system.core.config import to_dict
from manip_system.learning import diffusion
from manip_system.learning.pointcloud import PointCloud
from manip_system.learning.score_model import ScoreModel, ScoreModelConfig

TARGETS_S = {"score_16": 0.010, "train_step_20": 0.15}


def synthetic_scene(n: int = 2000, seed: int = 0) -> PointCloud:
    """A 0.6 m × 0.6 m table top with a box and a cylinder on it, ``n`` points in W (metres)."""
    g = torch.Generator().manual_seed(seed)
    n_box, n_cyl = n // 5, n // 5
    n_table = n - n_box - n_cyl
    table = torch.rand(n_table, 3, generator=g, dtype=torch.float64) * torch.tensor([0.6, 0.6, 0.0])
    box = torch.rand(n_box, 3, generator=g, dtype=torch.float64) * torch.tensor([0.06, 0.1, 0.08])
    box += torch.tensor([0.2, 0.3, 0.0])
    a = torch.rand(n_cyl, generator=g, dtype=torch.float64) * 2 * torch.pi
    z = torch.rand(n_cyl, generator=g, dtype=torch.float64) * 0.12
    cyl = torch.stack([0.4 + 0.04 * torch.cos(a), 0.25 + 0.04 * torch.sin(a), z], dim=1)
    xyz = torch.cat([table, box, cyl])
    rgb = torch.cat(
        [
            torch.full((n_table, 3), 0.6, dtype=torch.float64),
            torch.tensor([0.8, 0.2, 0.1], dtype=torch.float64).expand(n_box, 3),
            torch.tensor([0.1, 0.3, 0.8], dtype=torch.float64).expand(n_cyl, 3),
        ]
    )
    rgb = (rgb + 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)).clamp(0, 1)
    return PointCloud(xyz.float(), rgb.float())


def synthetic_gripper(n: int = 300, seed: int = 1) -> PointCloud:
    """Two finger pads and a palm of a parallel gripper, ``n`` points in G (approach axis +z)."""
    g = torch.Generator().manual_seed(seed)
    k = n // 3
    sizes = torch.tensor([0.01, 0.02, 0.05], dtype=torch.float64)
    left = torch.rand(k, 3, generator=g, dtype=torch.float64) * sizes + torch.tensor(
        [-0.05, -0.01, -0.03]
    )
    right = torch.rand(k, 3, generator=g, dtype=torch.float64) * sizes + torch.tensor(
        [0.04, -0.01, -0.03]
    )
    palm_size = torch.tensor([0.1, 0.02, 0.01], dtype=torch.float64)
    palm = torch.rand(n - 2 * k, 3, generator=g, dtype=torch.float64) * palm_size
    palm += torch.tensor([-0.05, -0.01, -0.04])
    xyz = torch.cat([left, right, palm])
    return PointCloud(xyz.float(), torch.full((n, 3), 0.3))


def _time(fn: Callable[[], object], repeats: int, warmup: int) -> tuple[float, float, float]:
    """(median wall, minimum wall, median process CPU) time of ``fn`` over ``repeats`` calls."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), min(wall), statistics.median(cpu)


def run(
    config: ScoreModelConfig | None = None,
    *,
    repeats: int = 15,
    seed: int = 0,
    threads: int = 1,
    compare_threads: bool = True,
) -> dict:
    """Run the benchmark; returns a JSON-ready report (times in seconds, medians).

    Args:
        config: model sizes (None: the defaults).
        repeats: timed repeats per measurement (score calls: three times as many).
        seed: seeds the model initialisation, the clouds and the noise.
        threads: torch intra-op threads for the main measurements; the score call and the
            training step are repeated with the other count (1 or 2) in ``times_<n>_threads_s``.
            The caller's thread setting is restored afterwards.
        compare_threads: whether to take that second measurement.
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    model = ScoreModel(config)
    scene, grasp = synthetic_scene(seed=seed), synthetic_gripper(seed=seed + 1)
    gen = torch.Generator().manual_seed(seed)
    X_demo = torch.eye(4)
    X_demo[:3, 3] = torch.tensor([0.23, 0.35, 0.12])
    X_demo[:3, :3] = torch.tensor(
        [[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]
    )  # approach straight down
    t16 = torch.linspace(0.02, 1.0, 16)
    X16 = diffusion.corrupt(X_demo, scene.xyz, grasp.xyz, t16, generator=gen).X
    dcfg = diffusion.DiffusionConfig()

    graph = model.prepare_scene(scene)
    with torch.no_grad():
        enc = model.encode_scene(graph)
        genc = model.encode_grasp(grasp)
    times: dict[str, float] = {}
    fastest: dict[str, float] = {}
    cpu: dict[str, float] = {}

    def measure(name: str, fn: Callable[[], object], repeats: int, warmup: int) -> None:
        times[name], fastest[name], cpu[name] = _time(fn, repeats, warmup)

    measure("prepare_scene", lambda: model.prepare_scene(scene), repeats, 2)
    with torch.no_grad():
        measure("encode_scene", lambda: model.encode_scene(scene), repeats, 2)
        measure("encode_scene_from_graph", lambda: model.encode_scene(graph), repeats, 2)
        measure("encode_grasp", lambda: model.encode_grasp(grasp), repeats, 2)
        measure("score_16", lambda: model.score(X16, t16, enc, genc), 3 * repeats, 5)
        measure(
            "score_16_with_grasp",
            lambda: model.score(X16, t16, enc, model.encode_grasp(grasp)),
            repeats,
            2,
        )
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, foreach=True)

    def train_step(rebuild_graph: bool) -> float:
        t = torch.rand(20, generator=gen) * 0.99 + 0.01
        batch = diffusion.corrupt(X_demo, scene.xyz, grasp.xyz, t, dcfg, generator=gen)
        e = model.encode_scene(scene if rebuild_graph else graph)
        s_omega, s_v = model.score(batch.X, batch.t, e, grasp)
        loss = batch.loss(s_omega, s_v, dcfg.loss_length_unit)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return float(loss.detach())

    measure("train_step_20", lambda: train_step(False), repeats, 3)
    measure("train_step_20_with_graph", lambda: train_step(True), repeats, 2)

    # The other thread count: on a CPU shared with other jobs two intra-op threads wait on a
    # descheduled worker at every kernel (often 10x slower); on an idle machine they help a little.
    other_threads = 2 if threads == 1 else 1
    other: dict[str, float] = {}
    if compare_threads:
        torch.set_num_threads(other_threads)
        with torch.no_grad():
            other["score_16"] = _time(lambda: model.score(X16, t16, enc, genc), 3 * repeats, 5)[0]
        other["train_step_20"] = _time(lambda: train_step(False), repeats, 2)[0]
    torch.set_num_threads(previous_threads)

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "model.safetensors")
        model.save(path)
        file_bytes = os.path.getsize(path)
    n_params = model.num_parameters()
    return {
        "benchmark": "model",
        "seed": seed,
        "config": to_dict(model.config),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": threads,
            "device": "cpu",
        },
        "sizes": {
            "scene_points": len(scene),
            "grasp_points": len(grasp),
            "grasp_query_points": len(genc),
            "scale_nodes": torch.bincount(enc.nodes.scale).tolist(),
            "score_poses": 16,
            "train_poses": 20,
        },
        "times_s": times,
        "min_times_s": fastest,
        "cpu_times_s": cpu,
        f"times_{other_threads}_threads_s": other,
        "targets_s": TARGETS_S,
        "meets_targets": {k: times[k] <= v for k, v in TARGETS_S.items()},
        "parameters": n_params,
        "model_bytes_float32": 4 * n_params,
        "checkpoint_bytes": file_bytes,
        "repeats": repeats,
    }
