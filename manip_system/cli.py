"""The ``manip-system`` command. Thin ``main`` functions only: the logic lives in the package.

Run ``manip-system --help`` or ``manip-system COMMAND --help``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence

#: ``manip-system bench NAME`` -> "module:function" returning a JSON-ready dict.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "sim": ("manip_system.sim.benchmark:run", "station real-time factor and scene-cloud timing"),
    "diffusion": ("manip_system.learning.bench_diffusion:run", "IGSO(3) sampling and batch building"),
    "model": ("manip_system.learning.bench_model:run", "score-model encode/score/train-step timing"),
    "planner": ("manip_system.planning.benchmark:run", "candidate filtering and full plan timing"),
}


class CliError(Exception):
    """An error the CLI reports in one line (exit status 2) instead of a traceback."""


def _load(target: str) -> Callable:
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def _print_result(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=None, default=float))
        return
    for key, value in result.items():
        print(f"{key}: {value}")


def cmd_bench(args: argparse.Namespace) -> int:
    result = _load(BENCHMARKS[args.name][0])()
    _print_result(result, args.json)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    if not args.scripted:
        raise CliError("the learned pipeline is not available yet; use --scripted")
    run_scripted_episode = _load("manip_system.demos.scripted:run_scripted_episode")
    result = run_scripted_episode(task=args.task, seed=args.seed, meshcat=args.meshcat, record=args.record)
    _print_result(result, args.json)
    return 0 if result.get("success") else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="manip-system",
        description="Learning pick-and-place from a handful of demonstrations, in a Drake station.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run one pick-and-place episode and print its outcome")
    run.add_argument("--task", choices=["mug_on_hanger", "bottle_on_tray"], default="mug_on_hanger")
    run.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    run.add_argument("--scripted", action="store_true", help="ground-truth scripted grasp and place")
    run.add_argument("--meshcat", action="store_true", help="show the episode in Meshcat (localhost)")
    run.add_argument("--record", metavar="FILE.html", help="write a standalone Meshcat recording")
    run.add_argument("--json", action="store_true", help="print one JSON object")
    run.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="run a benchmark and print its report")
    bench.add_argument(
        "name", choices=sorted(BENCHMARKS), help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items())
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("manip-system: interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, FileNotFoundError) as e:
        print(f"manip-system {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
