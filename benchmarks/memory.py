"""Recurrent against feed-forward agents on the ``memory`` env: the end-to-end check that a hidden state is carried,
reset and replayed.

Each agent sees its private cue (one of 2) at the first step only; after 5 more steps the team is rewarded 1 if every
agent names its own cue. A memoryless policy succeeds with probability ``2 ** -2 = 0.25`` at most; a recurrent one can
reach 1. Every (algorithm, agent_net, seed) trains with the CI-sized settings of ``tests/test_recurrent.py``
(:data:`MEMORY_RUNS`, 32 envs) and is scored on ``--heldout`` held-out episodes (seed 1000003, one per env row),
greedy.

    python benchmarks/memory.py                 # IQL, VDN, QMIX, MAPPO x GRU/MLP x 3 seeds
    python benchmarks/memory.py --algos qmix --seeds 0 1 2 3 4

Each run is a row of benchmark ``memory`` in the results store; the table is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from results_io import machine, save  # benchmarks/ is on sys.path

import marl_trl

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_recurrent import MEMORY_RUNS  # noqa: E402  (the test's settings: one recipe, not a copy)


def run(algorithm: str, agent_net: str, seed: int, heldout: int) -> dict:
    t = time.perf_counter()
    result = marl_trl.train(algorithm, env="memory", agent_net=agent_net, num_envs=32, seed=seed, eval_episodes=100,
                            heldout_episodes=heldout, progress=False, logger=None, **MEMORY_RUNS[algorithm])
    first_solved = next((h["frames"] for h in result.history if h.get("eval/episode_return", 0) >= 0.95), None)
    return {"algorithm": algorithm, "agent_net": agent_net, "seed": seed, "success": result.eval_return,
            "frames": result.history[-1]["frames"], "first_eval_frames_at_0.95": first_solved,
            "wall_s": time.perf_counter() - t}


def markdown(meta: dict, rows: list[dict]) -> str:
    lines = ["# memory env: recurrent vs feed-forward agents", "",
             f"Machine: {meta['machine']}; torch threads {meta['threads']}; {meta['note']}", "",
             f"Greedy success rate on {meta['heldout']} held-out episodes (chance 0.25, oracle 1), settings of "
             "`tests/test_recurrent.py::MEMORY_RUNS` (32 envs).", "",
             "| algorithm | agent_net | seeds | frames | success mean ± std (per seed) | first eval ≥ 0.95 (frames) "
             "| wall s/run |", "|---|---|---:|---:|---|---|---:|"]
    for (a, net) in dict.fromkeys((r["algorithm"], r["agent_net"]) for r in rows):
        rs = [r for r in rows if r["algorithm"] == a and r["agent_net"] == net]
        s = np.array([r["success"] for r in rs])
        per_seed = ", ".join(f"{x:.3f}" for x in s)
        first = ", ".join(str(r["first_eval_frames_at_0.95"]) for r in rs)
        lines.append(f"| {a} | {net} | {len(rs)} | {rs[0]['frames']:,} | {s.mean():.3f} ± {s.std():.3f} ({per_seed}) "
                     f"| {first} | {np.mean([r['wall_s'] for r in rs]):.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", nargs="+", default=sorted(MEMORY_RUNS), choices=sorted(MEMORY_RUNS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--heldout", type=int, default=2000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--note", default="the machine otherwise quiet")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    meta = {"machine": machine(), "threads": args.threads, "note": args.note, "heldout": args.heldout}
    rows = []
    for a in args.algos:
        for net in ("gru", "mlp"):
            for seed in args.seeds:
                rows.append(run(a, net, seed, args.heldout))
                print(json.dumps(rows[-1]), flush=True)
                save("memory", {**meta, "rows": rows})  # each run kept as it finishes
    print(markdown(meta, rows))


if __name__ == "__main__":
    main()
