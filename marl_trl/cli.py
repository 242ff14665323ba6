"""Command line: ``marl-trl train|eval|envs|algorithms|demo`` (``python -m marl_trl ...`` works the same).

    marl-trl train qmix --env navigation --frames 300000 --seed 0 --log-dir runs/qmix-nav --set lr=1e-3
    marl-trl eval runs/qmix-nav/checkpoint.pt --episodes 100
    marl-trl envs
    marl-trl algorithms
"""

from __future__ import annotations

import argparse
import ast
import json
import sys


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
    t.add_argument("--frames", type=int, default=None, help="total env frames (default: the demo budget)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--num-envs", type=int, default=64)
    t.add_argument("--log-dir", default=None)
    t.add_argument("--env-arg", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                   help="env argument (repeatable), e.g. --env-arg observe_agents=True")
    t.add_argument("--set", action="append", default=[], type=parse_assignment, metavar="KEY=VALUE",
                   help="algorithm config override (repeatable)")
    t.add_argument("--eval-episodes", type=int, default=100)
    t.add_argument("--checkpoint-every", type=int, default=None)
    t.add_argument("--resume", default=None, help="checkpoint to continue from")
    t.add_argument("--logger", default="csv", choices=["csv", "tensorboard", "none"])
    t.add_argument("--no-progress", action="store_true")

    e = sub.add_parser("eval", help="evaluate a checkpoint's greedy policy")
    e.add_argument("checkpoint")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=123)

    sub.add_parser("envs", help="list the registered envs")
    sub.add_parser("algorithms", help="list the registered algorithms")
    d = sub.add_parser("demo", help="the main job: train QMIX on navigation and report")
    d.add_argument("--frames", type=int, default=None)
    d.add_argument("--log-dir", default="runs/demo-qmix-navigation")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; a user's mistake (a bad value, an unknown env or field, a corrupt checkpoint) prints
    ``marl-trl: error: <message>`` and exits 2, as argparse does for its own errors (``--debug``: the traceback)."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except (ValueError, TypeError, FileNotFoundError) as exc:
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
        from marl_trl.algorithms import get_spec

        for name in marl_trl.list_algorithms():
            s = get_spec(name)
            print(f"{name:8s} actions={sorted(s.action_spaces)} multi_group={s.multi_group} "
                  f"on_policy={s.on_policy}  {s.description}")
        return 0
    if args.command == "eval":
        out = marl_trl.evaluate(args.checkpoint, episodes=args.episodes, seed=args.seed)
        print(json.dumps(out, indent=2))
        return 0
    if args.command == "demo":
        from marl_trl.demo import run_demo

        run_demo(frames=args.frames, log_dir=args.log_dir)
        return 0
    # train
    from marl_trl.demo import DEMO_FRAMES, DEMO_OVERRIDES

    overrides = dict(args.set)
    if args.frames is None and args.resume is None and args.algorithm == "qmix" and args.env in (None, "navigation"):
        overrides = {**DEMO_OVERRIDES, **overrides}
    result = marl_trl.train(args.algorithm, env=args.env, total_frames=args.frames or DEMO_FRAMES, seed=args.seed,
                            num_envs=args.num_envs, log_dir=args.log_dir, env_kwargs=dict(args.env_arg),
                            eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                            logger=None if args.logger == "none" else args.logger,
                            progress=not args.no_progress, resume=args.resume, **overrides)
    print(json.dumps({"eval_return": result.eval_return, "eval_std": result.eval_std,
                      "normalized_score": result.normalized_score, "checkpoint": result.checkpoint,
                      "frames": result.history[-1]["frames"] if result.history else 0}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
