"""QMIX, VDN and IQL on navigation (3 agents, 3 landmarks; default observation and observe_agents=True) and QMIX on
simple_spread: normalized score / return, mean ± std over seeds, wall time, learning curves.

    python benchmarks/train_value_decomposition.py                      # full table (3 seeds)
    python benchmarks/train_value_decomposition.py --quick              # one seed, small budget (smoke)
    python benchmarks/train_value_decomposition.py --only qmix:navigation

Each run is `marl_trl.train(...)` with the budget and overrides in RUNS; each is a row of benchmark
``value_decomposition`` in the results store (its eval curve in the row), the sweep's table is printed at the end,
the curve pictures go to runs/curves/value_decomposition/<run>.png (runs/ stays out of git).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch
from results_io import save  # benchmarks/ is on sys.path

import marl_trl
from marl_trl.presets import RECIPES

CURVES = Path(__file__).resolve().parents[1] / "runs" / "curves" / "value_decomposition"

#: budget and overrides of every value-based run (frames chosen so a run stays under 5 minutes on 2 cores).
#: the navigation recipe of marl_trl/presets.py (what each setting bought is written there)
NAV = dict(total_frames=200_000, **RECIPES["value_navigation"])
RUNS = {
    "qmix:navigation": ("qmix", "navigation", {}, NAV),
    "vdn:navigation": ("vdn", "navigation", {}, NAV),
    "iql:navigation": ("iql", "navigation", {}, NAV),
    "qmix:navigation+observe_agents": ("qmix", "navigation", {"observe_agents": True}, NAV),
    "vdn:navigation+observe_agents": ("vdn", "navigation", {"observe_agents": True}, NAV),
    "iql:navigation+observe_agents": ("iql", "navigation", {"observe_agents": True}, NAV),
    "qmix:simple_spread": ("qmix", "simple_spread", {}, NAV),
    # one run alone on the machine (--threads 2): the frames QMIX gets through in about 5 minutes
    "qmix:navigation+observe_agents@360k": ("qmix", "navigation", {"observe_agents": True},
                                            {**NAV, "total_frames": 360_000}),
}


def run_one(key: str, seed: int, quick: bool) -> dict:
    algorithm, env_name, env_kwargs, budget = RUNS[key]
    budget = dict(budget)
    if quick:
        budget["total_frames"] = 20 * budget["frames_per_batch"]
    log_dir = Path(tempfile.mkdtemp(prefix="marl-trl-bench-"))
    start = time.perf_counter()
    result = marl_trl.train(algorithm, env=env_name, seed=seed, env_kwargs=env_kwargs, log_dir=log_dir,
                            progress=False, **budget)
    wall = time.perf_counter() - start
    CURVES.mkdir(parents=True, exist_ok=True)
    shutil.copy(log_dir / "learning_curve.png", CURVES / f"{key.replace(':', '-').replace('+', '-')}-seed{seed}.png")
    shutil.rmtree(log_dir, ignore_errors=True)
    collect = [h["perf/collect_fps"] for h in result.history]
    loop = [h["perf/fps"] for h in result.history]
    return {"run": key, "seed": seed, "algorithm": algorithm, "env": env_name, "env_kwargs": env_kwargs,
            "frames": result.history[-1]["frames"], "wall_s": wall, "eval_return": result.eval_return,
            "eval_std": result.eval_std, "normalized_score": result.normalized_score,
            "collect_fps": statistics.median(collect), "loop_fps": statistics.median(loop),
            "curve": [(h["frames"], h.get("eval/normalized_score", h.get("eval/episode_return")))
                      for h in result.history if "eval/episode_return" in h]}


def profile_share(key: str, frames: int = 50_000) -> dict:
    """Share of a training run's wall time spent inside the numpy env (every core's ``step`` and ``reset``)."""
    from marl_trl.envs.core.base import BatchedCore

    spent = {"env": 0.0}
    originals = {name: getattr(BatchedCore, name) for name in ("step", "reset")}

    def timed(fn):
        def wrapper(self, *args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(self, *args, **kwargs)
            finally:
                spent["env"] += time.perf_counter() - start
        return wrapper

    for name, fn in originals.items():
        setattr(BatchedCore, name, timed(fn))
    try:
        algorithm, env_name, env_kwargs, budget = RUNS[key]
        start = time.perf_counter()
        marl_trl.train(algorithm, env=env_name, env_kwargs=env_kwargs, progress=False,
                       **{**budget, "total_frames": frames})
        total = time.perf_counter() - start
    finally:
        for name, fn in originals.items():
            setattr(BatchedCore, name, fn)
    return {"run": key, "frames": frames, "wall_s": total, "env_s": spent["env"], "env_share": spent["env"] / total}


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for key in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == key]
        scores = [r["normalized_score"] for r in rs if r["normalized_score"] is not None]
        rets = [r["eval_return"] for r in rs]
        out.append({"run": key, "seeds": len(rs), "frames": rs[0]["frames"],
                    "return_mean": statistics.mean(rets), "return_std": statistics.pstdev(rets),
                    "score_mean": statistics.mean(scores) if scores else None,
                    "score_std": statistics.pstdev(scores) if scores else None,
                    "score_median": statistics.median(scores) if scores else None,
                    "wall_s_mean": statistics.mean(r["wall_s"] for r in rs),
                    "wall_s_max": max(r["wall_s"] for r in rs),
                    "collect_fps": statistics.mean(r["collect_fps"] for r in rs),
                    "loop_fps": statistics.mean(r["loop_fps"] for r in rs)})
    return out


def markdown(summary: list[dict], command: str, threads: int = 1) -> str:
    lines = [f"Command: `{command}` (2-core CPU, torch threads {threads}). Greedy eval: 100 episodes, eval seed "
             f"123.", "",
             "| run | seeds | frames | eval return (mean ± std) | normalized score (mean ± std) | median score | "
             "wall s (mean / max) | collect fps | loop fps |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in summary:
        score = "n/a" if s["score_mean"] is None else f"{s['score_mean']:.3f} ± {s['score_std']:.3f}"
        med = "n/a" if s["score_median"] is None else f"{s['score_median']:.3f}"
        lines.append(f"| {s['run']} | {s['seeds']} | {s['frames']:,} | {s['return_mean']:.2f} ± {s['return_std']:.2f} "
                     f"| {score} | {med} | {s['wall_s_mean']:.0f} / {s['wall_s_max']:.0f} | "
                     f"{s['collect_fps']:,.0f} | {s['loop_fps']:,.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--only", nargs="+", default=list(RUNS), choices=list(RUNS))
    parser.add_argument("--quick", action="store_true", help="one seed, 20 iterations per run")
    parser.add_argument("--out", default="value_decomposition", help="sweep name")
    parser.add_argument("--profile", action="store_true", help="only measure the env's share of a training run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (2: one run alone on the machine)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.profile:
        prof = [profile_share(key) for key in args.only]
        for p in prof:
            print(f"{p['run']}: {p['env_share']:.1%} of {p['wall_s']:.1f} s in the env ({p['frames']:,} frames)")
        save("value_decomposition_profile", {"rows": [{**p, "kind": "profile"} for p in prof]},
             benchmark="value_decomposition")
        return
    seeds = args.seeds[:1] if args.quick else args.seeds
    rows = []
    for key in args.only:
        for seed in seeds:
            row = run_one(key, seed, args.quick)
            rows.append(row)
            print(f"{key:34s} seed {seed}: return {row['eval_return']:8.2f}  score "
                  f"{row['normalized_score'] if row['normalized_score'] is None else round(row['normalized_score'], 3)}"
                  f"  wall {row['wall_s']:.0f}s", flush=True)
            save(args.out, {"rows": rows}, benchmark="value_decomposition")  # each run kept as it finishes
    command = "python benchmarks/train_value_decomposition.py " + " ".join(argv or [])
    print(markdown(summarize(rows), command.strip(), args.threads))


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
