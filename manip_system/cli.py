"""The ``manip-system`` command. Thin ``main`` functions only: the logic lives in the package.

Run ``manip-system --help`` or ``manip-system COMMAND --help``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from manip_system.sim.tasks import SPLITS, TASKS  # light: no Drake import

#: ``manip-system bench NAME`` -> "module:function" returning a JSON-ready dict.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "sim": ("manip_system.sim.benchmark:run", "station real-time factor and scene-cloud timing"),
    "diffusion": ("manip_system.learning.bench_diffusion:run", "IGSO(3) sampling and batch building"),
    "model": ("manip_system.learning.bench_model:run", "score-model encode/score/train-step timing"),
    "planner": ("manip_system.planning.benchmark:run", "candidate filtering and full plan timing"),
    "propose": ("manip_system.eval.propose_bench:run", "offline top-1 accuracy of the shipped models"),
    "learner": ("manip_system.learning.pose_model:benchmark", "training and propose speed, fast vs full sampler"),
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
    kwargs = {}
    if args.name == "propose":
        kwargs = {"task": args.task or "mug_on_hanger", "scenes": args.scenes, "progress": not args.json}
        if args.split:
            kwargs["splits"] = (args.split,)
        if args.stage:
            kwargs["stages"] = (args.stage,)
        if args.checkpoints:
            if not Path(args.checkpoints).is_dir():
                raise CliError(f"--checkpoints {args.checkpoints} is not a folder")
            kwargs["checkpoints"] = args.checkpoints
        if args.threads is not None:
            if args.threads < 1:
                raise CliError(f"--threads must be >= 1, got {args.threads}")
            kwargs["threads"] = args.threads
        if args.as_stack:
            kwargs["as_stack"] = True
        if args.floor and args.no_support:
            raise CliError("--floor and --no-support exclude each other: a told floor is not looked for")
        if args.floor:
            kwargs["floor"] = True
        if args.no_support:
            kwargs["support"] = False
    elif (args.task or args.split or args.stage or args.scenes != 50 or args.checkpoints or args.threads
          or args.as_stack or args.floor or args.no_support):
        raise CliError(
            "--task, --split, --stage, --scenes, --checkpoints, --threads, --as-stack, --floor and --no-support "
            "apply to `bench propose` only"
        )
    result = _load(BENCHMARKS[args.name][0])(**kwargs)
    if args.name == "propose" and not args.json:
        from manip_system.eval.propose_bench import summary_table

        print(summary_table(result))
        return 0
    _print_result(result, args.json)
    return 0


_REFINE_HELP = ("pick proposals refined on the demonstrations' scene patches (pick checkpoints holding them): "
                "ranked by fit ('ranked', what the bare flag means), alternately with the sampler's own "
                "('alternate'), or the sampler's alone ('off'); without the flag, the task's default "
                "(mug_on_hanger: alternate, bottle_on_tray: alternate)")


_REFINE_PLACES_HELP = ("place proposals refined on the demonstrations' arrangements of held object and fixture "
                       "(place checkpoints holding them): 'ranked' (what the bare flag means), 'alternate' or "
                       "'off', as --refine-picks; without the flag, the task's default (off for both tasks)")


def _check_refine(args: argparse.Namespace) -> None:
    for flag in ("refine_picks", "refine_places"):
        if args.scripted and getattr(args, flag) is not None:
            raise CliError(f"--{flag.replace('_', '-')} needs the learned policy (drop --scripted)")


def cmd_run(args: argparse.Namespace) -> int:
    _check_refine(args)
    if args.scripted and args.object_file:
        raise CliError("--object-file needs the learned policy (drop --scripted): the scripted policy "
                       "grasps the procedural mug's rim or bottle's cap")
    meshcat = None
    if args.meshcat or args.record:
        meshcat = _load("manip_system.viz.meshcat_draw:start_meshcat")()
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    if args.scripted:
        run = _load("manip_system.demos.scripted:run_scripted_episode")
        result = run(task=args.task, seed=args.seed, split=args.split, meshcat=meshcat, record=args.record)
    else:
        run = _load("manip_system.systems.full_stack:run_learned_episode")
        result = run(args.task, args.seed, split=args.split, checkpoints=args.checkpoints,
                     meshcat=meshcat, record=args.record, object_file=args.object_file,
                     refine_picks=args.refine_picks, refine_places=args.refine_places)
    _print_result(result, args.json)
    return 0 if result.get("success") else 1


def cmd_collect(args: argparse.Namespace) -> int:
    if args.num_demos < 1:
        raise CliError(f"--num-demos must be at least 1, got {args.num_demos}")
    collect = _load("manip_system.demos.demonstrator:collect")
    report = collect(args.task, args.num_demos, args.out, seed=args.seed, progress=not args.json)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['num_demos']}/{report['requested']} demonstrations in {args.out} "
              f"({len(report['attempts'])} attempts, {report['seconds']:.0f} s)")
        for a in report["attempts"]:
            if a["reason"] != "success":
                print(f"  seed {a['seed']}: {a['reason']}")
    return 0 if report["num_demos"] == args.num_demos else 1


def _demos(folder: str, task: str | None) -> list:
    """The demonstrations in ``folder`` (all of ``task`` when given), or a CliError."""
    demos_dir = Path(folder)
    if not demos_dir.is_dir():
        raise CliError(f"--demos {demos_dir} is not a folder of demo_XXXX.npz files")
    demos = importlib.import_module("manip_system.learning.dataset").load_demos(demos_dir)
    if not demos:
        raise CliError(f"no demonstrations (*.npz) in {demos_dir}")
    tasks = {d.task for d in demos}
    if task is not None and tasks != {task}:
        raise CliError(f"{demos_dir} holds demonstrations of {sorted(tasks)}, not {task}")
    return demos


def cmd_train(args: argparse.Namespace) -> int:
    train_mod = importlib.import_module("manip_system.learning.train")
    demos = _demos(args.demos, args.task)
    overrides = {"seed": args.seed, "device": args.device}
    if args.steps is not None:
        overrides["steps"] = args.steps
    if args.scene_variants is not None:
        overrides["scene_variants"] = args.scene_variants
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise CliError("--device cuda asked for, but torch sees no CUDA device")
    config = train_mod.TrainConfig(**overrides)
    report = train_mod.train(
        demos, args.stage, args.out, config, resume=args.resume, progress=not args.json
    )
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "loss_curve"}, default=str))
    else:
        print(
            f"{args.task}/{args.stage}: {report['steps']} steps in {report['wall_s']:.0f} s "
            f"({report['steps_per_s']:.2f} steps/s), final loss {report['final_loss']:.4f} -> {args.out}"
        )
    return 0


def cmd_templates(args: argparse.Namespace) -> int:
    if not Path(args.checkpoint).is_file():
        raise CliError(f"--checkpoint {args.checkpoint} is not a file")
    attach = _load("manip_system.learning.train:attach_templates")
    n = attach(args.checkpoint, _demos(args.demos, None))
    print(f"{args.checkpoint}: {n} demonstration templates stored")
    return 0


def cmd_patches(args: argparse.Namespace) -> int:
    if not Path(args.checkpoint).is_file():
        raise CliError(f"--checkpoint {args.checkpoint} is not a file")
    attach = _load("manip_system.learning.train:attach_patches")
    n = attach(args.checkpoint, _demos(args.demos, None), other_demos=args.other_demos)
    what = "arrangements (held object and fixture)" if _load("manip_system.learning.checkpoint:load_checkpoint")(
        args.checkpoint).stage == "place" else "scene patches"
    print(f"{args.checkpoint}: {n} demonstration {what} stored")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    _check_refine(args)
    evaluate = _load("manip_system.eval.runner:evaluate")
    report = evaluate(args.task, args.split, args.episodes, args.out, workers=args.workers, seed=args.seed,
                      scripted=args.scripted, checkpoints=args.checkpoints, object_file=args.object_file,
                      refine_picks=args.refine_picks, refine_places=args.refine_places,
                      progress=not args.json)
    if args.json:
        print(json.dumps(report["summary"], default=float))
    else:
        print((Path(args.out) / "results.md").read_text())
    return 0


def cmd_diagram(args: argparse.Namespace) -> int:
    render = _load("manip_system.viz.diagrams:render_diagrams")
    for path in render(args.out) if args.out else render():
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="manip-system",
        description="Learning pick-and-place from a handful of demonstrations, in a Drake station.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run one pick-and-place episode and print its outcome")
    run.add_argument("--task", choices=TASKS, default="mug_on_hanger")
    run.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    run.add_argument("--split", choices=SPLITS, default="default", help="scene distribution")
    run.add_argument("--scripted", action="store_true", help="ground-truth scripted grasp and place")
    run.add_argument("--checkpoints", metavar="DIR", help="folder of {task}_{pick,place}.pt (default: models/checkpoints)")
    run.add_argument("--refine-picks", nargs="?", const="ranked", choices=("ranked", "alternate", "off"), help=_REFINE_HELP)
    run.add_argument("--refine-places", nargs="?", const="ranked", choices=("ranked", "alternate", "off"),
                     help=_REFINE_PLACES_HELP)
    run.add_argument("--meshcat", action="store_true", help="show the episode in Meshcat (localhost)")
    run.add_argument("--record", metavar="FILE.html", help="write a standalone Meshcat recording")
    run.add_argument("--object-file", metavar="PATH",
                     help="SDF/URDF/OBJ model that replaces the task's mug or bottle (learned policy only)")
    run.add_argument("--json", action="store_true", help="print one JSON object")
    run.set_defaults(func=cmd_run)

    collect = sub.add_parser("collect", help="record successful scripted demonstrations")
    collect.add_argument("--task", choices=TASKS, required=True)
    collect.add_argument("--num-demos", type=int, default=10, help="successful demos to keep (default 10)")
    collect.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    collect.add_argument("--out", required=True, metavar="DIR", help="folder for demo_XXXX.npz files")
    collect.add_argument("--json", action="store_true", help="print one JSON report")
    collect.set_defaults(func=cmd_collect)

    train = sub.add_parser("train", help="train a pick or place model from demonstrations")
    train.add_argument("--task", choices=TASKS, required=True)
    train.add_argument("--stage", choices=("pick", "place"), required=True)
    train.add_argument("--demos", required=True, metavar="DIR", help="folder written by `collect`")
    train.add_argument("--out", required=True, metavar="CKPT", help="checkpoint file to write")
    train.add_argument("--steps", type=int, default=None, help="optimizer steps (default: TrainConfig)")
    train.add_argument("--scene-variants", type=int, default=None, metavar="N",
                       help="sampling graphs per demonstration scene (default: TrainConfig, 8; 1 = "
                            "only the deterministic one)")
    train.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    train.add_argument("--json", action="store_true", help="print one JSON report")
    train.set_defaults(func=cmd_train)

    tpl = sub.add_parser(
        "templates",
        help="store demonstration templates in a checkpoint trained without them (train does it)",
    )
    tpl.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint to update")
    tpl.add_argument("--demos", required=True, metavar="DIR", help="the demos it was trained on")
    tpl.set_defaults(func=cmd_templates)

    pat = sub.add_parser(
        "patches",
        help="store the demonstrations' geometry in a checkpoint, to refine and rank its proposals on "
             "(train does it): a pick model's local scene patches, a place model's arrangements of held "
             "object and fixture",
    )
    pat.add_argument("--checkpoint", required=True, metavar="CKPT", help="pick or place checkpoint to update")
    pat.add_argument("--demos", required=True, metavar="DIR", help="demonstrations of its task")
    pat.add_argument("--other-demos", action="store_true",
                     help="allow demonstrations other than the ones it was trained on (their fingerprint is stored)")
    pat.set_defaults(func=cmd_patches)

    ev = sub.add_parser("eval", help="run many episodes and write a Table-1 style report")
    ev.add_argument("--task", choices=TASKS, required=True)
    ev.add_argument("--split", choices=SPLITS, default="default")
    ev.add_argument("--episodes", type=int, default=50)
    ev.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    ev.add_argument("--seed", type=int, default=0, help="first scene seed")
    ev.add_argument("--out", required=True, metavar="DIR", help="results.json, results.md (resumes)")
    ev.add_argument("--scripted", action="store_true", help="evaluate the ground-truth scripted policy")
    ev.add_argument("--checkpoints", metavar="DIR", help="learned policy checkpoints (default: shipped)")
    ev.add_argument("--refine-picks", nargs="?", const="ranked", choices=("ranked", "alternate", "off"), help=_REFINE_HELP)
    ev.add_argument("--refine-places", nargs="?", const="ranked", choices=("ranked", "alternate", "off"),
                    help=_REFINE_PLACES_HELP)
    ev.add_argument("--object-file", metavar="PATH",
                    help="SDF/URDF/OBJ model that replaces the task's mug or bottle (learned policy only)")
    ev.add_argument("--json", action="store_true", help="print the summary as JSON")
    ev.set_defaults(func=cmd_eval)

    diag = sub.add_parser("diagram", help="render every scenario's system diagram into diagrams/")
    diag.add_argument("--out", default=None, metavar="DIR", help="output folder (default: diagrams/)")
    diag.set_defaults(func=cmd_diagram)

    bench = sub.add_parser("bench", help="run a benchmark and print its report")
    bench.add_argument(
        "name", choices=sorted(BENCHMARKS), help="; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items())
    )
    bench.add_argument("--task", choices=TASKS, help="propose: the task (default mug_on_hanger)")
    bench.add_argument("--split", choices=SPLITS, help="propose: one split (default: all)")
    bench.add_argument("--stage", choices=("pick", "place"), help="propose: one stage (default: both)")
    bench.add_argument("--scenes", type=int, default=50, help="propose: held-out scenes per split")
    bench.add_argument("--checkpoints", metavar="DIR",
                       help="propose: folder of {task}_{pick,place}.pt (default: the shipped ones)")
    bench.add_argument("--threads", type=int, metavar="N",
                       help="propose: torch threads (default: one per core; give 1 beside other jobs)")
    bench.add_argument("--as-stack", action="store_true",
                       help="propose: also score the candidate the full stack would try first (seated, above "
                            "the table, from above first: stack_top1)")
    bench.add_argument("--floor", action="store_true",
                       help="propose: tell the models the table top's height (candidates through the table "
                            "turned over and ranked last); by default each finds the plane the scene stands "
                            "on in the scene cloud itself")
    bench.add_argument("--no-support", action="store_true",
                       help="propose: do not let the models look for the table in the scene cloud (the models "
                            "alone, blind to it)")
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
