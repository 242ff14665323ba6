"""Command line: ``marl-trl train|eval|league|envs|algorithms|presets|demo`` (``python -m marl_trl ...`` works too).

    marl-trl train mappo --env navigation --env-arg observe_agents=True    # the shipped preset of that triple
    marl-trl train qmix --env navigation --frames 300000 --seed 0 --log-dir runs/qmix-nav --set lr=1e-3
    marl-trl eval runs/qmix-nav/checkpoint.pt --episodes 2000
    marl-trl league --env simple_tag --generations 4 --log-dir runs/league   # main agents, exploiters, PFSP
    marl-trl envs
    marl-trl algorithms
    marl-trl presets
"""

from __future__ import annotations

import argparse
import ast
import json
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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="marl-trl", description="Multi-agent RL on TorchRL.")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train an algorithm on an env")
    t.add_argument("algorithm")
    t.add_argument("--env", default=None,
                   help="registered env (default: navigation, or the checkpoint's env with --resume)")
    t.add_argument("--frames", type=int, default=None,
                   help="total env frames (default: the preset's, else 300000)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--num-envs", type=int, default=None, help="batched envs (default: the preset's, else 64)")
    t.add_argument("--preset", default="auto",
                   help="'auto' (the measured preset of algorithm/env/env args, if any), 'none', or a preset name")
    t.add_argument("--log-dir", default=None)
    t.add_argument("--env-arg", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                   help="env argument (repeatable), e.g. --env-arg observe_agents=True")
    t.add_argument("--set", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                   help="algorithm config override (repeatable)")
    t.add_argument("--eval-episodes", type=int, default=100)
    t.add_argument("--eval-every", type=int, default=None,
                   help="frames between periodic evaluations (default: the preset's, else ten per run)")
    t.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=None,
                   help="return the policy of the best periodic evaluation, not the last (default: the preset's)")
    t.add_argument("--checkpoint-every", type=int, default=None)
    t.add_argument("--resume", default=None, help="checkpoint to continue from")
    t.add_argument("--logger", default="csv", choices=["csv", "tensorboard", "none"])
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--collector", default="single", choices=["single", "multisync", "multiasync", "ray"],
                   help="collection backend (TorchRL's Collector, MultiSync/MultiAsyncCollector, RayCollector)")
    t.add_argument("--num-workers", type=int, default=None, help="collector workers (multi-worker backends)")
    t.add_argument("--ray-address", default=None, help="Ray cluster address (default: a local instance)")
    t.add_argument("--device", default=None, help="learner device, e.g. cuda (default: cpu)")
    t.add_argument("--eval-exploration", default="deterministic",
                   help="how evaluations pick actions: deterministic (greedy, default) or random (sampled)")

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
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except (ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        if args.debug:
            raise
        parser.exit(2, f"{parser.prog}: error: {exc}\n")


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
    # train
    result = marl_trl.train(args.algorithm, env=args.env, total_frames=args.frames, seed=args.seed,
                            num_envs=args.num_envs, log_dir=args.log_dir, env_kwargs=dict(args.env_arg),
                            eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                            logger=None if args.logger == "none" else args.logger,
                            progress=not args.no_progress, resume=args.resume, collector=args.collector,
                            num_workers=args.num_workers, ray_address=args.ray_address, device=args.device,
                            preset=None if args.preset.lower() == "none" else args.preset,
                            eval_exploration=args.eval_exploration, eval_every=args.eval_every,
                            keep_best=args.keep_best, **dict(args.set))
    print(json.dumps({"eval_return": result.eval_return, "eval_std": result.eval_std,
                      "normalized_score": result.normalized_score, "preset": result.preset,
                      "heldout": result.heldout, "checkpoint": result.checkpoint,
                      "frames": result.history[-1]["frames"] if result.history else 0,
                      "selected_frames": result.selected_frames}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
