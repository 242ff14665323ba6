"""Time to score: the frames and seconds each algorithm takes to first reach a normalized score (default 0.8) on
navigation ``observe_agents=True``, within a wall-clock cap (default 300 s, the issue's 5 minutes).

A run evaluates its greedy policy every ``--eval-every`` frames on ``--eval-episodes`` episodes of the eval seed
(random and oracle baselines on those same episodes) and stops at the first evaluation at or above the threshold, or
when its wall time passes the cap; seconds include those evaluations. The value family runs the ``value_navigation``
recipe of ``marl_trl/presets.toml`` (``--recipe`` picks another), MAPPO/IPPO their shipped preset. Every finished run
is a row of benchmark ``time_to_score`` in the results store; the table of the stored runs is printed at the end
(``--table``: only that).

    python benchmarks/time_to_score.py qmix vdn --seeds 0 --threads 1
    python benchmarks/time_to_score.py --table
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from results_io import RESULTS, append_line, load, machine

import marl_trl
from marl_trl.algorithms import config_fields
from marl_trl.presets import RECIPES

OUT = RESULTS / "time_to_score.jsonl"


class _Stop(Exception):
    """Raised by the callback to end a run (threshold reached or wall cap passed)."""


def run(algorithm: str, seed: int, threshold: float, cap_s: float, eval_every: int, eval_episodes: int,
        recipe: str, total_frames: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    kwargs = {} if algorithm in ("mappo", "ippo") else dict(
        {k: v for k, v in RECIPES[recipe].items() if k in (*config_fields(algorithm), "num_envs")}, preset=None)
    curve: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def watch(record, _run):
        if "eval/normalized_score" in record:
            curve.append((record["frames"], round(time.perf_counter() - start, 1),
                          round(record["eval/normalized_score"], 3)))
            if curve[-1][2] >= threshold:
                raise _Stop
        if time.perf_counter() - start > cap_s:
            raise _Stop

    try:
        marl_trl.train(algorithm, env="navigation", env_kwargs={"observe_agents": True}, seed=seed,
                       total_frames=total_frames, eval_every=eval_every, eval_episodes=eval_episodes,
                       progress=False, logger=None, callback=watch, **kwargs)
    except _Stop:
        pass
    hit = next((c for c in curve if c[2] >= threshold), None)
    best = max(curve, key=lambda c: c[2]) if curve else None
    row = {"algorithm": algorithm, "seed": seed, "recipe": None if algorithm in ("mappo", "ippo") else recipe,
           "threshold": threshold, "cap_s": cap_s, "threads": threads, "eval_every": eval_every,
           "eval_episodes": eval_episodes, "reached": hit is not None,
           "frames_to_score": hit[0] if hit else None, "seconds_to_score": hit[1] if hit else None,
           "best": best[2] if best else None, "best_at_frames": best[0] if best else None,
           "frames_seen": curve[-1][0] if curve else 0, "curve": curve, "machine": machine()}
    return append_line(OUT, row)


def table(threshold: float) -> str:
    rows = [r for r in load(OUT.stem) if r["threshold"] == threshold]
    if not rows:
        return f"no stored time_to_score runs at threshold {threshold}\n"
    lines = [f"Frames and seconds to first reach normalized {threshold} on navigation observe_agents=True "
             f"(`python benchmarks/time_to_score.py`; a greedy evaluation every {rows[0]['eval_every']:,} frames on "
             f"{rows[0]['eval_episodes']} episodes of the eval seed, seconds include evaluations; cap "
             f"{rows[0]['cap_s']:.0f} s per run). {rows[0].get('machine') or rows[0]['cpu']}; "
             f"threads per run: {sorted({r['torch_threads'] for r in rows})}.", "",
             "| algorithm | recipe | seeds | reached | frames to score (median) | seconds to score (median) | "
             "best score in the cap (median) | frames seen in the cap (median) |", "|---|---|---|---|---|---|---|---|"]
    for algorithm, recipe in dict.fromkeys((r["algorithm"], r["recipe"]) for r in rows):
        rs = [r for r in rows if (r["algorithm"], r["recipe"]) == (algorithm, recipe)]
        hits = [r for r in rs if r["reached"]]
        med = (lambda key, xs: f"{statistics.median(r[key] for r in xs):,.0f}" if xs else "—")  # noqa: E731
        lines.append(f"| {algorithm} | {recipe or 'preset'} | {len(rs)} | {len(hits)}/{len(rs)} | "
                     f"{med('frames_to_score', hits)} | {med('seconds_to_score', hits)} | "
                     f"{statistics.median(r['best'] for r in rs):.3f} | {med('frames_seen', rs)} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("algorithms", nargs="*", default=[])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--threshold", type=float, default=0.8)
    p.add_argument("--cap-s", type=float, default=300.0)
    p.add_argument("--eval-every", type=int, default=20_000)
    p.add_argument("--eval-episodes", type=int, default=200)
    p.add_argument("--recipe", default="value_navigation")
    p.add_argument("--total-frames", type=int, default=3_000_000, help="upper bound; the cap usually ends a run")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--table", action="store_true", help="only print the table of the stored runs")
    args = p.parse_args()
    for algorithm in args.algorithms:
        for seed in args.seeds:
            r = run(algorithm, seed, args.threshold, args.cap_s, args.eval_every, args.eval_episodes, args.recipe,
                    args.total_frames, args.threads)
            print(json.dumps({k: v for k, v in r.items() if k not in ("curve", "machine")}), flush=True)
    print(table(args.threshold))


if __name__ == "__main__":
    main()
