"""Command line: ``marl-trl train|eval|export|render|report|league|sweep|envs|algorithms|presets|demo``
(``python -m marl_trl ...`` works too).

    marl-trl train mappo --env navigation --env-arg observe_agents=True    # the shipped preset of that triple
    marl-trl train qmix --env navigation --frames 300000 --seed 0 --log-dir runs/qmix-nav --set lr=1e-3
    marl-trl eval runs/qmix-nav/checkpoint.pt --episodes 2000
    marl-trl export runs/qmix-nav --out qmix-nav-policy.pt     # the greedy policy alone: marl_trl.load_policy
    marl-trl render runs/qmix-nav --out qmix-nav.gif --episodes 3   # 'random' instead of the run: same episodes
    marl-trl report runs/qmix-nav                              # its report.md again
    marl-trl league --env simple_tag --generations 4 --log-dir runs/league   # main agents, exploiters, PFSP
    marl-trl sweep vdn qmix --env navigation --seeds 0 1 2 --frames 100000 --out runs/nav-sweep  # IQM, curves
    marl-trl envs
    marl-trl algorithms
    marl-trl presets
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
from pathlib import Path


def parse_assignment(text: str) -> tuple[str, object]:
    """``"key=value"`` -> ``(key, value)``, the value read as a Python literal when it is one, else as a string.

    >>> parse_assignment("lr=1e-3"), parse_assignment("hidden_sizes=(64,64)"), parse_assignment("optimizer=adam")
    (('lr', 0.001), ('hidden_sizes', (64, 64)), ('optimizer', 'adam'))
    """
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return key.strip(), value


def _train_epilog() -> str:
    from .algorithms import get_spec, list_algorithms

    rows = "\n".join(f"  {n:8s} {get_spec(n).description}" for n in list_algorithms())
    return (f"algorithms:\n{rows}\n\nmarl-trl config ALGORITHM [--env ENV] lists an algorithm's fields (--set "
            f"KEY=VALUE);\nthe run folder keeps config.json, the checkpoint, logs, the curve and result.json.")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="marl-trl", description="Multi-agent RL on TorchRL.")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only, no progress bar")
    noise.add_argument("--verbose", "-v", action="store_true", help="debug messages too")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train an algorithm on an env", argument_default=argparse.SUPPRESS,
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_train_epilog())
    t.add_argument("algorithm", nargs="?", help="a registered algorithm (below); optional with --config")
    t.add_argument("--config", help="a run's config.json (or its folder): train that run again")
    t.add_argument("--env", help="registered env (default: navigation, or the checkpoint's env with --resume)")
    t.add_argument("--frames", type=int, dest="total_frames",
                   help="total env frames (default: the preset's, else 300000)")
    t.add_argument("--seed", type=int, help="seed of torch, the env and the replay sampling (default 0)")
    t.add_argument("--num-envs", type=int, help="batched envs (default: the preset's, else 50)")
    t.add_argument("--preset", help="'auto' (default: the measured preset of algorithm/env/env args, if any), "
                                    "'none', or a preset name (marl-trl presets)")
    t.add_argument("--log-dir", help="the run folder (default: runs/<algorithm>-<env>-<time>-seed<s>; 'none' keeps "
                                     "nothing)")
    t.add_argument("--env-arg", action="append", type=parse_assignment, metavar="KEY=VALUE", dest="env_kwargs",
                   help="env argument (repeatable), e.g. --env-arg observe_agents=True")
    t.add_argument("--set", action="append", type=parse_assignment, metavar="KEY=VALUE", dest="overrides",
                   help="algorithm config field (repeatable; marl-trl config ALGORITHM lists them)")
    t.add_argument("--eval-episodes", type=int, help="episodes of every periodic evaluation (default 100)")
    t.add_argument("--eval-every", type=int,
                   help="frames between periodic evaluations (default: the preset's, else ten per run)")
    t.add_argument("--keep-best", action=argparse.BooleanOptionalAction,
                   help="return the policy of the best periodic evaluation, not the last (default: the preset's)")
    t.add_argument("--checkpoint-every", type=int, help="frames between checkpoints (default: five per run)")
    t.add_argument("--resume", help="checkpoint to continue from")
    t.add_argument("--logger", choices=["csv", "tensorboard", "wandb", "none"],
                   help="default csv; wandb: TorchRL's WandbLogger (WANDB_MODE=offline keeps it on disk)")
    t.add_argument("--no-progress", action="store_false", dest="progress", help="no progress bar")
    t.add_argument("--collector", choices=["single", "multisync", "multiasync", "ray"],
                   help="collection backend (TorchRL's Collector, MultiSync/MultiAsyncCollector, RayCollector)")
    t.add_argument("--num-workers", type=int, help="collector workers (multi-worker backends)")
    t.add_argument("--ray-address", help="Ray cluster address (default: a local instance)")
    t.add_argument("--device", help="learner device, e.g. cuda (default: cpu)")
    t.add_argument("--eval-exploration",
                   help="how evaluations pick actions: deterministic (greedy, default) or random (sampled)")

    c = sub.add_parser("config", help="an algorithm's config fields: type, default, the preset's value, meaning")
    c.add_argument("algorithm")
    c.add_argument("--env", default=None, help="a registered env: show the preset of (algorithm, env, env args)")
    c.add_argument("--env-arg", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE")
    c.add_argument("--json", action="store_true", help="as JSON")

    e = sub.add_parser("eval", help="evaluate a checkpoint's greedy policy")
    e.add_argument("checkpoint")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=123)
    e.add_argument("--exploration", default="deterministic",
                   help="deterministic (default): the greedy policy; random: a stochastic actor samples its actions "
                        "(also mode, mean, median: TorchRL's ExplorationType)")

    lg = sub.add_parser("league", help="league self-play on a two-group env (PFSP opponents, main exploiters)")
    lg.add_argument("--env", default="simple_tag")
    lg.add_argument("--learner", action="append", default=[], type=parse_assignment, metavar="GROUP=ALGORITHM",
                    help="a group's learner (repeatable; default mappo for every group)")
    lg.add_argument("--generations", type=int, default=4)
    lg.add_argument("--frames-per-generation", type=int, default=200_000)
    lg.add_argument("--exploiter-frames", type=int, default=None)
    lg.add_argument("--pfsp", default="hard", choices=["hard", "variance", "uniform"])
    lg.add_argument("--eval-episodes", type=int, default=200)
    lg.add_argument("--num-envs", type=int, default=96, help="batched envs of every learner's runs")
    lg.add_argument("--seed", type=int, default=0)
    lg.add_argument("--log-dir", default="runs/league")
    lg.add_argument("--resume", action="store_true", help="continue the league in --log-dir")
    lg.add_argument("--set", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                    help="config override of every learner (repeatable)")

    x = sub.add_parser("export", help="write a run's greedy policy alone (no replay buffer, optimiser or targets)")
    x.add_argument("source", metavar="RUN_DIR_OR_CHECKPOINT",
                   help="a run folder holding checkpoint.pt, or a checkpoint")
    x.add_argument("--out", required=True, help="the policy file to write (marl_trl.load_policy(path, env) reads it)")

    sw = sub.add_parser("sweep", help="train a grid of algorithms x envs x seeds, one run at a time, and summarize "
                                      "it (IQM with bootstrap intervals, curves over seeds, marl-eval JSON)")
    sw.add_argument("algorithms", nargs="+", metavar="ALGO")
    sw.add_argument("--env", dest="envs", action="append", required=True, metavar="ENV",
                    help="registered env (repeatable)")
    sw.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds (default: 0 1 2)")
    sw.add_argument("--out", default="runs/sweep",
                    help="folder of the run folders <algo>-<env>-seed<s>/ and summary.json, learning_curves.png, "
                         "marl_eval.json (default: runs/sweep)")
    sw.add_argument("--frames", type=int, default=None, help="total env frames of every run")
    sw.add_argument("--num-envs", type=int, default=None)
    sw.add_argument("--env-arg", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                    help="env argument of every run (repeatable)")
    sw.add_argument("--logger", default=None, choices=["csv", "tensorboard", "wandb", "none"], help="default csv")
    sw.add_argument("--no-progress", action="store_true")
    sw.add_argument("--set", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                    help="run setting or config field of every run (repeatable), e.g. --set eval_episodes=50")

    rd = sub.add_parser("render", help="an animated GIF of a policy's greedy episodes (particle envs)")
    rd.add_argument("source", metavar="CHECKPOINT_OR_RUN_DIR",
                    help="a run folder holding checkpoint.pt, a checkpoint, a policy file (marl-trl export), or "
                         "'random' (uniform random actions; needs --env)")
    rd.add_argument("--out", default="rollout.gif", help="the GIF to write (default: rollout.gif; its folder must "
                                                         "exist)")
    rd.add_argument("--env", default=None, help="registered env (default: the checkpoint's)")
    rd.add_argument("--env-arg", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                    help="env argument (repeatable), e.g. --env-arg n_agents=4")
    rd.add_argument("--episodes", type=int, default=1, help="episodes, one after the other (default 1)")
    rd.add_argument("--seed", type=int, default=0,
                    help="seed of the episodes (default 0): the same seed shows every policy the same episodes")
    rd.add_argument("--max-steps", type=int, default=None, help="the most steps shown of an episode (default: all)")
    rd.add_argument("--fps", type=float, default=None, help="frames per second (default 8)")

    report = sub.add_parser("report", help="write a run folder's report.md again (what train writes at its end)")
    report.add_argument("run_dir", metavar="RUN_DIR", help="a run folder holding config.json and result.json")

    sub.add_parser("envs", help="list the registered envs")
    sub.add_parser("algorithms", help="list the registered algorithms")
    pr = sub.add_parser("presets", help="list the shipped presets (what train uses by default)")
    pr.add_argument("--algorithm", default=None)
    pr.add_argument("--env", default=None)
    pr.add_argument("--json", action="store_true", help="every field, as JSON")
    d = sub.add_parser("demo", help="the main job: the headline preset, trained and scored on held-out episodes")
    d.add_argument("--frames", type=int, default=None)
    d.add_argument("--log-dir", default=None)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; a user's mistake (a bad value, an unknown env or field, a corrupt checkpoint) prints
    ``marl-trl: error: <message>`` and exits 2, as argparse does for its own errors (``--debug``: the traceback)."""
    parser = _parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    # --quiet / --verbose anywhere on the line (``marl-trl train qmix --quiet`` as well as ``marl-trl -q train qmix``)
    noise = [a for a in argv if a in _NOISE_FLAGS]
    args = parser.parse_args(noise + [a for a in argv if a not in _NOISE_FLAGS])
    _configure_logging(args)
    try:
        return _run(args)
    except BrokenPipeError:  # the reader went away (`| head`): no traceback, nothing more to write
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except (ValueError, TypeError, FileNotFoundError, ImportError, RuntimeError, AssertionError) as exc:
        if args.debug:
            raise
        message = str(exc).strip() or type(exc).__name__
        parser.exit(2, f"{parser.prog}: error: {message}\n")


_NOISE_FLAGS = ("--quiet", "-q", "--verbose", "-v")


def _configure_logging(args: argparse.Namespace) -> None:
    """marl-trl's messages to stderr, one line each (stdout is the command's result only); once per process."""
    import logging

    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logger = logging.getLogger("marl_trl")
    if not any(getattr(h, "_marl_trl_cli", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler._marl_trl_cli = True
        logger.addHandler(handler)
        logger.propagate = False
    logger.setLevel(level)


def _run(args: argparse.Namespace) -> int:
    import marl_trl

    if args.command == "envs":
        for name in marl_trl.list_envs():
            print(name)
        return 0
    if args.command == "algorithms":
        from .algorithms import get_spec

        for name in marl_trl.list_algorithms():
            s = get_spec(name)
            print(f"{name:8s} actions={sorted(s.action_spaces)} multi_group={s.multi_group} "
                  f"on_policy={s.on_policy}  {s.description}")
        return 0
    if args.command == "presets":
        rows = marl_trl.list_presets(args.algorithm, args.env)
        if args.json:
            print(json.dumps(rows, indent=2, default=list))
            return 0
        for p in rows:
            kwargs = "".join(f" {k}={v}" for k, v in p["env_kwargs"].items())
            when = "".join(f", when {k}={v!r}" for k, v in p.get("when", {}).items())
            print(f"{p['name']}\n  train {p['algorithm']} on {p['env']}{kwargs}{when}, "
                  f"{p['settings'].get('total_frames', 'default'):,} frames\n"
                  f"  {p['result'].get('figure', '-')} [{p['result'].get('protocol', '')}]\n"
                  f"  measured by: {p['result'].get('command', '-')}")
        return 0
    if args.command == "export":
        from .algorithms.export import export_checkpoint

        out = export_checkpoint(args.source, args.out)
        print(json.dumps({"policy": str(out), "bytes": out.stat().st_size}))
        return 0
    if args.command == "render":
        from PIL import Image

        from .animation import DEFAULT_FPS

        out = marl_trl.render(args.source, args.env, args.out, episodes=args.episodes, seed=args.seed,
                              max_steps=args.max_steps, fps=args.fps if args.fps is not None else DEFAULT_FPS,
                              env_kwargs=dict(args.env_arg))
        with Image.open(out) as gif:
            frames = gif.n_frames
        print(json.dumps({"gif": str(out), "frames": frames, "episodes": args.episodes, "bytes": out.stat().st_size}))
        return 0
    if args.command == "report":
        from .trainer.run_report import write_report

        print(json.dumps({"report": str(write_report(args.run_dir))}))
        return 0
    if args.command == "eval":
        out = marl_trl.evaluate(args.checkpoint, episodes=args.episodes, seed=args.seed,
                                exploration=args.exploration)
        print(json.dumps(out, indent=2))
        return 0
    if args.command == "league":
        out = marl_trl.league(env=args.env, learners=dict(args.learner) or None, generations=args.generations,
                              frames_per_generation=args.frames_per_generation,
                              exploiter_frames=args.exploiter_frames, pfsp=args.pfsp,
                              eval_episodes=args.eval_episodes, seed=args.seed, log_dir=args.log_dir,
                              num_envs=args.num_envs,
                              resume=args.resume, overrides=dict(args.set), progress=True)
        print((Path(out.log_dir) / "payoff.md").read_text())
        print(json.dumps(out.checks, indent=2))
        return 0
    if args.command == "demo":
        from .demo import run_demo

        run_demo(frames=args.frames, log_dir=args.log_dir)
        return 0
    if args.command == "sweep":
        return _sweep(args)
    if args.command == "config":
        print(marl_trl.describe(args.algorithm, env=args.env, env_kwargs=dict(args.env_arg),
                                as_json=args.json))
        return 0
    # train: only what the command line gave (the rest: train()'s defaults, or the replayed run's)
    given = vars(args)
    kwargs = {k: given[k] for k in ("total_frames", "seed", "num_envs", "eval_episodes", "eval_every", "keep_best",
                                    "checkpoint_every", "resume", "progress", "collector", "num_workers",
                                    "ray_address", "device", "eval_exploration", "config") if k in given}
    if "preset" in given:
        kwargs["preset"] = None if given["preset"].lower() == "none" else given["preset"]
    if "log_dir" in given:
        kwargs["log_dir"] = False if given["log_dir"].lower() == "none" else given["log_dir"]
    if "logger" in given:
        kwargs["logger"] = None if given["logger"] == "none" else given["logger"]
    if "env_kwargs" in given:
        kwargs["env_kwargs"] = dict(given["env_kwargs"])
    if args.quiet:
        kwargs["progress"] = False
    result = marl_trl.train(given.get("algorithm"), env=given.get("env"), **kwargs,
                            **dict(given.get("overrides", [])))
    print(json.dumps({"eval_return": result.eval_return, "eval_std": result.eval_std,
                      "normalized_score": result.normalized_score, "preset": result.preset,
                      "heldout": result.heldout, "checkpoint": result.checkpoint, "log_dir": result.log_dir,
                      "frames": result.history[-1]["frames"] if result.history else 0,
                      "selected_frames": result.selected_frames}, indent=2))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    """``marl_trl.sweep`` with what the command line gave; the summary is stdout's one JSON document (the runs'
    own lines go to stderr)."""
    import contextlib

    import marl_trl

    kwargs = {k: v for k, v in (("total_frames", args.frames), ("num_envs", args.num_envs)) if v is not None}
    if args.env_arg:
        kwargs["env_kwargs"] = dict(args.env_arg)
    if args.logger is not None:
        kwargs["logger"] = None if args.logger == "none" else args.logger
    if args.no_progress or args.quiet:
        kwargs["progress"] = False
    with contextlib.redirect_stdout(sys.stderr):
        summary = marl_trl.sweep(args.algorithms, args.envs, args.seeds, out_dir=args.out,
                                 **{**kwargs, **dict(args.set)})
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
