"""Level-Based Foraging (EPyMARL's cooperative suite) through TorchRL's ``LBForagingEnv``: IQL, VDN, QMIX, MAPPO
and IPPO at a budget that fits this machine, and what the external env costs next to our numpy envs.

    python benchmarks/level_based_foraging.py                                   # both tasks, 3 seeds, 5 algorithms
    python benchmarks/level_based_foraging.py --tasks Foraging-8x8-2p-2f-coop-v3 --seeds 0 --frames 20000
    python benchmarks/level_based_foraging.py --throughput-only
    python benchmarks/level_based_foraging.py --tasks Foraging-10x10-3p-3f-v3 --algorithms vdn --seeds 0 \
        --frames 200000 --workers 32 --eval-every 40000 --label denser-updates \
        --config '{"frames_per_batch": 1600, "batch_size": 2048, "updates_per_batch": 25, "eps_anneal_frames": 50000,
                   "target_update": 200, "double_q": true, "buffer_size": 200000, "standardise_rewards": true}'

Every run is ``marl_trl.train(algo, env=SerialEnv(8, LBForagingEnv(task)), eval_env=SerialEnv(8, ...), ...)`` with
the generic defaults (no preset exists for LBF) except the budget and, so that exploration ends inside it,
``eps_anneal_frames = total_frames / 2`` for the value family; ``--config`` (JSON config fields, which win),
``--workers`` (envs of the training ``SerialEnv``) and ``--eval-every`` (periodic greedy evaluations, their scores
kept as the row's ``curve``) try other recipes, each row labelled with ``--label``. QMIX's mixer reads the joint
observations (LBF has no global state). The final evaluation is greedy, on the held-out seed, over
``--eval-episodes`` episodes. The reported figure is the *team* return (the sum over agents; 1.0 = all food
collected), mean over seeds; beside it the same final policy with its actions sampled
(``marl_trl.evaluate(..., exploration="random")``, the same eval env and seed), since a greedy LBF policy can freeze
into a loop that sampling escapes (the value family's Q-policies stay greedy).

Throughput: random actions through ``EnvBase.rollout`` of ``SerialEnv(8, LBForagingEnv)`` and of our navigation and
simple_spread with 8 and 1,024 rows, interleaved in one run.

Each run, and each throughput figure (``kind: throughput``), is a row of benchmark ``level_based_foraging`` in the
results store, added as it finishes; the table is printed at the end.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
import warnings

import lbforaging  # noqa: F401  (registers the Foraging-* gymnasium ids)
import torch
from results_io import add_run, machine, save  # benchmarks/ is on sys.path
from torchrl.envs import LBForagingEnv, SerialEnv

import marl_trl

NAME = "level_based_foraging"
TASKS = ("Foraging-8x8-2p-2f-coop-v3", "Foraging-10x10-3p-3f-v3")
ALGORITHMS = ("iql", "vdn", "qmix", "mappo", "ippo")
STOCHASTIC = ("mappo", "ippo")  # actors that sample (a Q-policy is greedy whichever way it is evaluated)
WORKERS = 8


def lbf_env(task: str, workers: int = WORKERS) -> SerialEnv:
    return SerialEnv(workers, functools.partial(LBForagingEnv, task))


def run_one(algorithm: str, task: str, seed: int, frames: int, eval_episodes: int, *, config: dict | None = None,
            workers: int = WORKERS, eval_every: int | None = None, label: str = "defaults") -> dict:
    env, eval_env = lbf_env(task, workers), lbf_env(task)
    eval_env.set_seed(123)
    overrides = {"eps_anneal_frames": frames // 2} if algorithm in ("iql", "vdn", "qmix") else {}
    overrides.update(config or {})
    n_agents = int(task.split("-")[2][:-1])
    threads = torch.get_num_threads()
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = marl_trl.train(algorithm, env=env, eval_env=eval_env, total_frames=frames, seed=seed,
                                eval_episodes=eval_episodes, eval_every=eval_every or frames, progress=False,
                                logger=None, **overrides)
    wall = time.perf_counter() - start
    # the final policy again on the final evaluation's episodes (same env, same held-out seed), its actions sampled
    # as in training (greedy LBF policies can freeze into a loop that a sampled one escapes; a Q-policy stays greedy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sampled = marl_trl.evaluate(result.policy, eval_env, episodes=eval_episodes, seed=result.heldout["seed"],
                                    exploration="random")
    close_keeping_threads(env, eval_env)
    train_returns = [h["train/episode_return"] for h in result.history if "train/episode_return" in h]
    curve = [(h["frames"], h["eval/episode_return"] * n_agents) for h in result.history if "eval/episode_return" in h]
    return {"algorithm": algorithm, "task": task, "seed": seed, "frames": result.history[-1]["frames"],
            "label": label, "config": overrides, "workers": workers, "curve": curve, "machine": machine(),
            "wall_s": wall, "team_return": result.eval_return * n_agents, "team_return_std": result.eval_std * n_agents,
            "team_return_sampled": sampled["mean"] * n_agents, "sampled_seed": result.heldout["seed"],
            "last_train_team_return": train_returns[-1] * n_agents if train_returns else None,
            "eval_episodes": eval_episodes, "threads": threads}


def close_keeping_threads(*envs) -> None:
    """Close TorchRL envs and keep torch's thread count: closing a batched env sets it to ``min(the initial pool,
    threads + workers)`` (torchrl 0.14, ``BatchedEnvBase.close``), so after the first run of a sweep at
    ``--threads 1`` every later run would compute on 2 threads (two such sweeps side by side: 4 threads on 2 cores)."""
    threads = torch.get_num_threads()
    for e in envs:
        if not e.is_closed:
            e.close()
    torch.set_num_threads(threads)


def throughput(steps: int = 200, rounds: int = 3) -> list[dict]:
    """Env-steps/s with random actions through ``EnvBase.rollout``, the envs measured in turn in each round."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        envs = {f"SerialEnv(8, LBForagingEnv({t}))": lbf_env(t) for t in TASKS}
        for name in ("navigation", "simple_spread"):
            for n in (8, 1024):
                envs[f"ours: {name}, {n} rows"] = marl_trl.make_env(name, num_envs=n, seed=0)
        rates: dict[str, list[float]] = {k: [] for k in envs}
        for _ in range(rounds):
            for label, env in envs.items():
                env.rollout(2, break_when_any_done=False)
                t = time.perf_counter()
                env.rollout(steps, break_when_any_done=False)
                rates[label].append(env.batch_size.numel() * steps / (time.perf_counter() - t))
        close_keeping_threads(*envs.values())
    lbf = statistics.median(rates[f"SerialEnv(8, LBForagingEnv({TASKS[0]}))"])
    return [{"env": k, "steps_per_s": statistics.median(v), "vs_lbf_8x8": statistics.median(v) / lbf}
            for k, v in rates.items()]


def table(rows: list[dict], speed: list[dict], frames_note: str, speed_machine: str | None = None) -> str:
    out = ["Greedy team return (sum over agents, 1.0 = all food collected) on held-out episodes, mean ± std over "
           "seeds; *sampled actions*: the same final policies on the same eval env with their actions sampled "
           "(`marl_trl.evaluate(..., exploration=\"random\")`), for the PPO family (a Q-policy is greedy either way), "
           "mean over the seeds that measured it (how many); how each recipe's rows were made is below the table.",
           ""]
    out += ["| task | recipe | algorithm | seeds | frames | team return | per seed | sampled actions | "
            "wall s per run (mean / max) |", "|---|---|---|---:|---:|---:|---|---:|---:|"]
    labels = list(dict.fromkeys(r.get("label", "defaults") for r in rows))
    for task in TASKS:
        for label in labels:
            for algo in ALGORITHMS:
                rs = [r for r in rows if r["task"] == task and r["algorithm"] == algo
                      and r.get("label", "defaults") == label]
                if not rs:
                    continue
                v = [r["team_return"] for r in rs]
                w = [r["wall_s"] for r in rs]
                sd = statistics.stdev(v) if len(v) > 1 else 0.0
                sv = [r["team_return_sampled"] for r in rs if "team_return_sampled" in r and algo in STOCHASTIC]
                sampled = f"{statistics.mean(sv):.3f} ({len(sv)})" if sv else "—"
                out.append(f"| {task} | {label} | {algo} | {len(rs)} | {rs[0]['frames']:,} | "
                           f"{statistics.mean(v):.3f} ± {sd:.3f} | {', '.join(f'{x:.2f}' for x in v)} | {sampled} | "
                           f"{statistics.mean(w):.0f} / {max(w):.0f} |")
    for label in labels:
        rs = [r for r in rows if r.get("label", "defaults") == label]
        runs = dict.fromkeys((r.get("command", frames_note), r.get("machine", machine()), r["threads"],
                              r.get("note") or "alone") for r in rs)
        out.append(f"\n`{label}`: " + "; ".join(f"`python benchmarks/level_based_foraging.py {c}` ({m}; torch "
                                                f"threads {t}; {n})" for c, m, t, n in runs) + ".")
        for r in rs:
            if r.get("curve"):
                curve = ", ".join(f"{f // 1000}k: {x:.3f}" for f, x in r["curve"])
                out.append(f"Greedy team return during the run ({r['algorithm']}, {r['task']}, seed {r['seed']}, "
                           f"{r['workers']} training envs): {curve}.")
    if speed:
        out += ["", f"Throughput ({speed_machine or machine()}):", "",
                "| env (random actions, `EnvBase.rollout`) | env-steps/s | × SerialEnv(8, LBF 8x8) |",
                "|---|---:|---:|"]
        out += [f"| {s['env']} | {s['steps_per_s']:,.0f} | {s['vs_lbf_8x8']:.1f}× |" for s in speed]
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=24_000)
    ap.add_argument("--eval-episodes", type=int, default=48)
    ap.add_argument("--throughput-only", action="store_true")
    ap.add_argument("--config", type=json.loads, default=None, help="JSON config fields that override the recipe")
    ap.add_argument("--workers", type=int, default=WORKERS, help="envs in the training SerialEnv")
    ap.add_argument("--eval-every", type=int, default=None, help="frames between periodic evaluations")
    ap.add_argument("--label", default="defaults", help="the recipe's name in the table")
    ap.add_argument("--skip-throughput", action="store_true", help="keep the stored throughput rows")
    ap.add_argument("--note", default=None, help="how the runs ran (load beside them), kept with each row")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows, speed = [], []
    note = f"--frames {args.frames} --eval-episodes {args.eval_episodes}"
    if not args.throughput_only:
        for task in args.tasks:
            for seed in args.seeds:
                for algo in args.algorithms:
                    row = run_one(algo, task, seed, args.frames, args.eval_episodes, config=args.config,
                                  workers=args.workers, eval_every=args.eval_every, label=args.label)
                    rows.append(add_run(NAME, {**row, "note": args.note}, echo=True))
    if not args.skip_throughput:
        speed = throughput()
        save(NAME, {"machine": machine(), "rows": [{**s, "kind": "throughput"} for s in speed]})
    print(table(rows, speed, note, machine()))


if __name__ == "__main__":
    main()
