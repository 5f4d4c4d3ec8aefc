"""``manip-system eval``: many independent episodes in parallel, a results table like the paper's.

Episodes run in worker processes (each builds its own station); every finished episode is appended
to ``DIR/episodes.jsonl`` at once, so an interrupted run resumes where it stopped. At the end
``DIR/results.json`` holds the configuration and every episode, and ``DIR/results.md`` the table of
pick, place and total success with 95 % Wilson intervals, the failure reasons and timing percentiles.
With ``object_file`` every episode's grasped object comes from that model file (learned policy only),
and each episode's record names it.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from manip_system.sim.tasks import SPLITS, TASKS


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (``(0, 1)`` when ``n == 0``)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def _episode(job: dict) -> dict:
    """Run one episode (in a worker process); never raises."""
    t0 = time.perf_counter()
    try:
        if job["scripted"]:
            from manip_system.demos.scripted import run_scripted_episode

            out = run_scripted_episode(job["task"], job["seed"], split=job["split"])
            out.setdefault("outcome", "SUCCESS" if out["success"] else "FAILURE")
        else:
            from manip_system.systems.full_stack import run_learned_episode

            out = run_learned_episode(job["task"], job["seed"], split=job["split"], checkpoints=job["checkpoints"],
                                      object_file=job.get("object_file"), refine_picks=job.get("refine_picks"),
                                      refine_places=job.get("refine_places"))
    except Exception as e:  # one broken episode must not end the evaluation
        out = {"success": False, "pick_success": False, "place_success": False, "outcome": "ERROR",
               "reason": f"{type(e).__name__}: {e}", "timings": {}}
    out["seed"], out["split"], out["task"] = job["seed"], job["split"], job["task"]
    out["object_file"] = job.get("object_file")
    if not job["scripted"]:
        out["refine_picks_requested"] = job.get("refine_picks")
        out["refine_places_requested"] = job.get("refine_places")
    out["wall_seconds"] = time.perf_counter() - t0
    return out


def _error_summary(episodes: list[dict], key: str) -> dict[str, Any]:
    """Median ground-truth place errors under ``key`` of the placed and the not-placed episodes."""
    out = {}
    for name, want in (("placed", True), ("not_placed", False)):
        errs = [e[key] for e in episodes if e.get(key) and bool(e.get("place_success")) == want]
        if errs:
            out[name] = {"episodes": len(errs),
                         "position_m_p50": float(np.median([x["position_m"] for x in errs])),
                         "angle_deg_p50": float(np.median([x["angle_deg"] for x in errs])),
                         "within_tolerance": sum(bool(x["within_tolerance"]) for x in errs)}
    return out


def summarize(episodes: list[dict]) -> dict[str, Any]:
    """Success rates with intervals, failure reasons and timing percentiles of ``episodes``."""
    n = len(episodes)
    table = {}
    for key in ("pick_success", "place_success", "success"):
        k = sum(bool(e.get(key)) for e in episodes)
        lo, hi = wilson_interval(k, n)
        table[key] = {"rate": k / n if n else float("nan"), "successes": k, "ci95": [lo, hi]}
    reasons = Counter(e.get("reason", "") for e in episodes if not e.get("success"))
    timing_keys = sorted({k for e in episodes for k in e.get("timings", {})})
    timings = {}
    for k in timing_keys + ["wall_seconds"]:
        vals = [e["timings"][k] if k != "wall_seconds" else e[k] for e in episodes
                if (k == "wall_seconds" and k in e) or k in e.get("timings", {})]
        if vals:
            timings[k] = {f"p{q}": float(np.percentile(vals, q)) for q in (50, 90, 100)}
    errors = {key: _error_summary(episodes, key) for key in ("place_error", "executed_place_error")}
    return {"episodes": n, "success": table, "failure_reasons": dict(reasons.most_common()), "timings": timings,
            **errors}


def markdown(task: str, split: str, policy: str, summary: dict, object_file: str | None = None) -> str:
    """The results table in the shape of the paper's Table 1 (``object_file``: named in the title)."""
    s = summary["success"]

    def cell(key: str) -> str:
        r = s[key]
        return f"{r['rate']:.2f} [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}] ({r['successes']}/{summary['episodes']})"

    lines = [
        f"# {task}, split {split}, {policy} policy" + (f", object from {object_file}" if object_file else ""),
        "",
        "| task | split | pick | place | total |",
        "|---|---|---|---|---|",
        f"| {task} | {split} | {cell('pick_success')} | {cell('place_success')} | {cell('success')} |",
        "",
        "Success rate [95 % Wilson interval] (successes/episodes).",
        "",
        "## Failure reasons",
        "",
    ]
    lines += [f"- {count} x {reason}" for reason, count in summary["failure_reasons"].items()] or ["- none"]
    for key, title in (("place_error", "Released candidate, as proposed"),
                       ("executed_place_error", "Release as executed (threaded, turned, slid, flipped)")):
        if not summary.get(key):
            continue
        lines += ["", f"## {title}, against the nearest valid release (ground truth)", "",
                  "| episodes | released | median position error | median angle error | within 1 cm and 5 deg |",
                  "|---|---|---|---|---|"]
        for name, v in summary[key].items():
            lines.append(f"| {name.replace('_', ' ')} | {v['episodes']} | {100 * v['position_m_p50']:.1f} cm | "
                         f"{v['angle_deg_p50']:.1f} deg | {v['within_tolerance']} |")
    lines += ["", "## Timings (wall seconds)", "", "| phase | p50 | p90 | max |", "|---|---|---|---|"]
    for k, v in summary["timings"].items():
        lines.append(f"| {k} | {v['p50']:.2f} | {v['p90']:.2f} | {v['p100']:.2f} |")
    return "\n".join(lines) + "\n"


def evaluate(
    task: str,
    split: str,
    episodes: int,
    out_dir: str | Path,
    *,
    workers: int = 1,
    seed: int = 0,
    scripted: bool = False,
    checkpoints: str | None = None,
    object_file: str | Path | None = None,
    refine_picks: bool | str | None = None,
    refine_places: bool | str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``task`` on ``split`` (scene seeds ``seed .. seed+episodes-1``).

    Args:
        scripted: use the ground-truth scripted policy instead of the learned full stack.
        checkpoints: folder of the learned policy's checkpoints (default: the shipped ones).
        object_file: a model file (SDF/URDF/OBJ/...) that replaces the task's object in every
            episode (``sample_task_scenario``); checked before any episode runs.
        refine_picks: refine the pick proposals on the demonstrations' scene patches
            (``run_learned_episode``; None: the task's default). Each episode records the mode it
            asked for (``refine_picks_requested``), and resuming a folder with another is refused.
        refine_places: the same for the place proposals, on the demonstrations' arrangements
            (``refine_places_requested``; None: the task's default).

    Returns:
        The ``results.json`` content.

    Raises:
        FileNotFoundError: ``object_file`` does not exist.
        ValueError: bad arguments; ``object_file`` unreadable, or given with ``scripted`` (the
            scripted policy grasps the procedural mug's rim and bottle's cap); ``out_dir`` holds
            episodes of another object file, pick or place refinement.
    """
    from tqdm import tqdm

    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if episodes < 1 or workers < 1:
        raise ValueError("episodes and workers must be >= 1")
    if object_file is not None:
        if scripted:
            raise ValueError("an object file needs the learned policy: the scripted policy grasps the "
                             "procedural mug's rim or bottle's cap")
        from manip_system.sim.tasks import check_object_file

        object_file = str(check_object_file(object_file))
    requested = {}
    if not scripted:
        from manip_system.systems.full_stack import pick_refinement, place_refinement

        requested = {"picks": pick_refinement(task, refine_picks), "places": place_refinement(task, refine_places)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "episodes.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if line.strip():
                e = json.loads(line)
                if e.get("object_file") != object_file:
                    raise ValueError(f"{log} holds episodes with object file {e.get('object_file')!r}, "
                                     f"not {object_file!r}: use another --out folder")
                for what, mode in requested.items():
                    had = e.get(f"refine_{what}_requested", e.get(f"refine_{what}"))
                    if what == "places" and had is None:
                        had = "off"  # episodes from before place refinement existed
                    if had is not None and had != mode:
                        raise ValueError(f"{log} holds episodes whose {what} were refined {had!r}, not {mode!r}: "
                                         f"use another --out folder, or --refine-{what} {had}")
                done[e["seed"]] = e
    seeds = [seed + i for i in range(episodes)]
    jobs = [{"task": task, "split": split, "seed": s, "scripted": scripted, "checkpoints": checkpoints,
             "object_file": object_file, "refine_picks": requested.get("picks"),
             "refine_places": requested.get("places")} for s in seeds if s not in done]
    bar = tqdm(total=episodes, initial=episodes - len(jobs), desc=f"eval {task}/{split}", unit="ep",
               disable=not progress)
    with log.open("a") as f:
        if workers == 1:
            results = map(_episode, jobs)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(workers)
            results = pool.imap_unordered(_episode, jobs)
        try:
            for r in results:
                done[r["seed"]] = r
                f.write(json.dumps(r, default=float) + "\n")
                f.flush()
                bar.update(1)
                bar.set_postfix(success=sum(bool(e.get("success")) for e in done.values()))
        finally:
            if pool is not None:
                pool.close()
                pool.join()
    bar.close()
    eps = [done[s] for s in seeds]
    summary = summarize(eps)
    policy = "scripted" if scripted else "learned"
    report = {"task": task, "split": split, "policy": policy, "seed": seed, "workers": workers,
              "object_file": object_file, "summary": summary, "episodes": eps}
    (out / "results.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "results.md").write_text(markdown(task, split, policy, summary, object_file))
    return report
