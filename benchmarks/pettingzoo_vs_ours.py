"""The same MAPPO run on our batched simple_spread and on mpe2's (``simple_spread_v4`` on mpe2 1.2) through
``marl_trl.wrap_pettingzoo``: final greedy return (per-agent) and wall-clock.

Both runs are ``marl_trl.train("mappo", ...)`` with the same config (benchmarks/train_actor_critic.py's PPO_FAST:
2,400 frames per batch in minibatches of 800, 10 epochs, lr 3e-3, gamma = lambda = 0.9, no value clipping), the same
frames and the same seed; ours collects the 2,400 frames as 96 envs x 25 steps, the wrapped PettingZoo env (a single,
unbatched env) as 2,400 serial steps (96 episodes). Evaluation: greedy, 100 episodes, eval seed 123 (ours: a separate
batched eval env; the wrapped env: the training env itself, reseeded, after training, since ``marl_trl.train`` has no
eval env for an ``EnvBase`` it is handed). For context, the random/oracle returns of
``marl_trl.evaluation.baselines.baseline_returns("simple_spread")`` (on our env) and a random-policy return on the
wrapped env (reward parity of the two implementations).

    python benchmarks/pettingzoo_vs_ours.py                      # 31,200 frames (13 batches), seeds 0 1 2
    python benchmarks/pettingzoo_vs_ours.py --frames 24000 --seeds 1

Each (seed, contender) is a row of benchmark ``pettingzoo_vs_ours`` in the results store; the table is printed.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings
from pathlib import Path

import torch
from results_io import machine, save  # benchmarks/ is on sys.path
from results_store import DEFAULT_KEY as KEY

import marl_trl
from marl_trl.evaluation.protocol import episode_returns
from marl_trl.presets import RECIPES

RESULTS = Path(__file__).resolve().parent / "results"
#: MAPPO as benchmarks/train_actor_critic.py runs it; num_envs only applies to our env
PPO_FAST = RECIPES["ppo_fast"]
EVAL_SEED = 123


def make_wrapped(seed: int):
    env = marl_trl.wrap_pettingzoo(marl_trl.mpe2_module("simple_spread").parallel_env(N=3, max_cycles=25))
    env.set_seed(seed)
    return env


def run(contender: str, frames: int, seed: int, eval_episodes: int) -> dict:
    env = "simple_spread" if contender == "ours" else make_wrapped(seed)
    start = time.perf_counter()
    result = marl_trl.train("mappo", env=env, total_frames=frames, seed=seed, progress=False, logger=None,
                            eval_every=frames, eval_episodes=eval_episodes, eval_seed=EVAL_SEED, **PPO_FAST)
    wall = time.perf_counter() - start
    hist = result.history
    prev = [0] + [h["frames"] for h in hist[:-1]]
    loop_s = sum((h["frames"] - p) / h["perf/fps"] for h, p in zip(hist, prev))  # collection + update, no evaluation
    collect_s = sum((h["frames"] - p) / h["perf/collect_fps"] for h, p in zip(hist, prev))
    train_returns = [h["train/episode_return"] for h in hist if "train/episode_return" in h]
    return {"contender": contender, "env": "marl_trl.make_env('simple_spread', num_envs=96)" if contender == "ours"
            else f"marl_trl.wrap_pettingzoo({marl_trl.mpe2_module('simple_spread').__name__}.parallel_env(N=3, "
                 "max_cycles=25))",
            "frames": hist[-1]["frames"], "iterations": len(hist), "seed": seed,
            "eval_return": result.eval_return, "eval_std": result.eval_std,
            "eval_sem": result.eval_std / math.sqrt(eval_episodes),
            "train_return_last": train_returns[-1] if train_returns else None,
            "train_curve": [(h["frames"], h["train/episode_return"]) for h in hist if "train/episode_return" in h],
            "wall_s": wall, "loop_s": loop_s, "collect_s": collect_s, "update_s": loop_s - collect_s,
            "loop_fps": hist[-1]["frames"] / loop_s, "collect_fps": hist[-1]["frames"] / collect_s}


def random_on_wrapped(episodes: int) -> dict:
    torch.manual_seed(0)
    r = episode_returns(make_wrapped(0), None, episodes, seed=EVAL_SEED)["agents"]
    return {"episodes": episodes, "mean": float(r.mean()), "std": float(r.std(unbiased=False))}


def _score(r: dict, b: dict) -> float:
    return (r["eval_return"] - b["random"]) / (b["oracle"] - b["random"])


def markdown(res: dict) -> str:
    b, rnd, seeds = res["baselines"], res["random_on_wrapped"], res["seeds"]
    first = res["runs"][0]["ours"]
    lines = [f"Machine: {res['machine']}; torch threads 1; 2-core CPU shared with other jobs (wall-clock is noisy; "
             f"the runs go one after the other).", "",
             f"`marl_trl.train(\"mappo\", ...)` (default MAPPO critic: the agent-specific state), seeds {seeds}, "
             f"{first['frames']:,} frames ({first['iterations']} batches of {res['config']['frames_per_batch']:,}), "
             f"config `{ {k: v for k, v in res['config'].items() if k != 'num_envs'} }` (PPO_FAST of "
             f"benchmarks/train_actor_critic.py). Ours collects each batch as 96 envs x 25 steps; the wrapped "
             f"PettingZoo env is a single env, so the same 2,400 frames are 2,400 serial steps. Greedy eval: "
             f"{res['eval_episodes']} episodes, eval seed {EVAL_SEED} (ours on a separate batched eval env; the "
             f"wrapped env on its training env after training). Returns are per-agent (agents' mean reward summed "
             f"over the 25-step episode).", "",
             "| seed | env | final eval return (mean ± std over episodes) | normalized score | wall s (total) | "
             "loop s (collect + update) | collect s | update s | collect frames/s |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for seed, runs in zip(seeds, res["runs"]):
        for name, r in (("ours", runs["ours"]), ("mpe2 via `wrap_pettingzoo`", runs["pettingzoo"])):
            lines.append(f"| {seed} | {name} | {r['eval_return']:.2f} ± {r['eval_std']:.2f} | {_score(r, b):.3f} | "
                         f"{r['wall_s']:.1f} | {r['loop_s']:.1f} | {r['collect_s']:.1f} | {r['update_s']:.1f} | "
                         f"{r['collect_fps']:,.0f} |")
    ours = [r["ours"]["eval_return"] for r in res["runs"]]
    pz = [r["pettingzoo"]["eval_return"] for r in res["runs"]]
    ratio = [r["pettingzoo"]["wall_s"] / r["ours"]["wall_s"] for r in res["runs"]]
    collect = [r["pettingzoo"]["collect_s"] / r["ours"]["collect_s"] for r in res["runs"]]
    diff = statistics.mean(ours) - statistics.mean(pz)
    spread = statistics.pstdev(ours + pz) if len(ours) > 1 else float("nan")
    lines += ["", f"Final eval return over the seeds: ours {statistics.mean(ours):.2f} ± "
              f"{statistics.pstdev(ours):.2f}, wrapped mpe2 {statistics.mean(pz):.2f} ± {statistics.pstdev(pz):.2f} "
              f"(difference of the means {diff:+.2f}; seed-to-seed std of all runs {spread:.2f}). Wall-clock ratio "
              f"wrapped / ours per seed: " + ", ".join(f"{x:.1f}×" for x in ratio) + " in total (train + final "
              "eval); collection alone " + ", ".join(f"{x:.0f}×" for x in collect) + ".", "",
              f"Context (per-agent return, our env, 1000 episodes): random {b['random']:.2f}, oracle "
              f"{b['oracle']:.2f}. Random policy on the wrapped mpe2 env, {rnd['episodes']} episodes: "
              f"{rnd['mean']:.2f} ± {rnd['std']:.2f} (reward parity of the two implementations)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=31_200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--random-episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message=".*PettingZoo.*")
    baselines = marl_trl.evaluation.baselines.baseline_returns("simple_spread")
    all_runs = []
    for seed in args.seeds:
        runs = {}
        for contender in ("ours", "pettingzoo"):
            runs[contender] = r = run(contender, args.frames, seed, args.eval_episodes)
            print(f"seed {seed} {contender:>10}: eval {r['eval_return']:.2f} ± {r['eval_std']:.2f}  wall "
                  f"{r['wall_s']:.1f}s (loop {r['loop_s']:.1f}s, collect {r['collect_fps']:,.0f} frames/s)",
                  flush=True)
        all_runs.append(runs)
    res = {"machine": machine(), "torch_threads": 1, "seeds": args.seeds, "config": PPO_FAST,
           "eval_episodes": args.eval_episodes, "eval_seed": EVAL_SEED, "baselines": baselines,
           "random_on_wrapped": random_on_wrapped(args.random_episodes), "runs": all_runs}
    shared = {k: v for k, v in res.items() if k != "runs"}  # one store row per (seed, contender)
    save("pettingzoo_vs_ours", {**shared, "random": baselines["random"], "oracle": baselines["oracle"],
                                "rows": [r[c] for r in all_runs for c in r]}, out=args.out, key=(*KEY, "contender"))
    print(markdown(res))
    return res


if __name__ == "__main__":
    main()
