"""Collection backends side by side: ``single`` vs ``multisync`` vs ``multiasync`` vs ``ray`` (TorchRL's
``Collector``, ``MultiSyncCollector``, ``MultiAsyncCollector``, ``RayCollector``), same algorithm, frames and seeds.

Every configuration trains ``marl_trl.train(algo, env="navigation", env_kwargs={"observe_agents": True})`` with the
shipped preset's recipe at ``--frames`` (per algorithm) and reports, per run: the loop's frames/s (collection +
updates, from the run's own history; start-up excluded), the start-up and shut-down seconds (worker processes,
imports, Ray), the weight-sync seconds per update, the policy lag (asynchronous backends) and the held-out
normalized score (2,000 episodes, random/oracle on the same episodes). Runs go one after another in this process,
so the ratios against ``single`` compare runs of one sweep on one machine state. Each finished run appends a JSON
row to benchmark ``collector_backends`` of the results store; ``--table`` prints the table of every stored run.

    python benchmarks/collector_backends.py mappo qmix --configs single multisync:1 multiasync:1 ray:1 --seeds 0
    python benchmarks/collector_backends.py --table
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch
from results_io import RESULTS, append_line, load, machine

import marl_trl

OUT = RESULTS / "collector_backends.jsonl"
FRAMES = {"mappo": 240_000, "qmix": 80_000}
#: frames per batch of the rows written before each row recorded its own (ppo_fast, value_large_batch)
FPB = {"mappo": 2400, "qmix": 1600}


def _cpu_seconds() -> tuple[float, float]:
    """User + system CPU seconds of this process and of its reaped child processes."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def run(algorithm: str, config: str, seed: int, frames: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    backend, _, workers = config.partition(":")
    kwargs = {} if backend == "single" else {"num_workers": int(workers or 2)}
    start, cpu = time.perf_counter(), _cpu_seconds()
    result = marl_trl.train(algorithm, env="navigation", env_kwargs={"observe_agents": True}, total_frames=frames,
                            seed=seed, collector=backend, progress=False, logger=None, **kwargs)
    total = time.perf_counter() - start
    own_cpu, workers_cpu = (after - before for after, before in zip(_cpu_seconds(), cpu))
    h = result.history
    loop = h[-1]["wall_time"]
    lags = [r["perf/policy_lag"] for r in h if "perf/policy_lag" in r]
    frames = [r["frames"] - (h[i - 1]["frames"] if i else 0) for i, r in enumerate(h)]
    # the learner's wait for each batch, and the rest of its iteration (update, exploration step, evaluation)
    wait = sum(n / r["perf/collect_fps"] for n, r in zip(frames, h))
    busy = sum(n / r["perf/fps"] for n, r in zip(frames, h)) - wait
    return {"algorithm": algorithm, "config": config, "backend": backend, "workers": kwargs.get("num_workers", 1),
            "seed": seed, "frames": h[-1]["frames"], "preset": result.preset, "threads": threads,
            "frames_per_batch": result.config.frames_per_batch,
            "loop_s": round(loop, 2), "fps": round(h[-1]["frames"] / loop, 1),
            "total_s": round(total, 2), "wait_s": round(wait, 2), "learn_s": round(busy, 2),
            # CPU seconds of this process and of its finished child processes (the multiprocessing workers; Ray's
            # workers are the raylet's children, not ours, so they do not show here)
            "own_cpu_s": round(own_cpu, 2), "children_cpu_s": round(workers_cpu, 2),
            "sync_ms": round(1000 * statistics.mean(r["perf/sync_s"] for r in h), 3),
            "policy_lag": round(statistics.mean(lags), 2) if lags else None,
            "policy_lag_max": max(r["perf/policy_lag_max"] for r in h if "perf/policy_lag_max" in r) if lags else None,
            "score": round(result.normalized_score, 4), "machine": machine(),
            "date": time.strftime("%Y-%m-%d %H:%M")}


def table(rows: list[dict]) -> str:
    out = ["# Collection backends (`python benchmarks/collector_backends.py`)", "",
           "navigation `observe_agents=True`, the shipped preset's recipe, held-out score (2,000 episodes). fps: "
           "frames per second of the training loop (collection + updates; start-up excluded); total s: the whole "
           "train() call (worker start-up, shut-down and the final evaluation included); ratio: fps over "
           "`single`'s in the same sweep and seed (the latest `single` run before it, so interleaved repeats pair "
           "up); fpb: frames per batch; CPU s: user + system seconds of the learner process / of its "
           "multiprocessing workers (not Ray's). Machine: " + (rows[0].get("machine") or rows[0].get("cpu") or "?"
                                                               if rows else "?") + ".", "",
           "| algorithm | frames | fpb | backend | workers | seed | fps | ratio vs single | loop s | total s | sync ms "
           "| lag (mean / max) | CPU s | score |",
           "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    single: dict[tuple, float] = {}
    for r in rows:
        key = (r["algorithm"], r["seed"], r["frames"], r["sweep"])
        if r["config"] == "single":
            single[key] = r["fps"]
        base = single.get(key)
        ratio = f"{r['fps'] / base:.2f}" if base else "—"
        lag = f"{r['policy_lag']} / {r['policy_lag_max']:.0f}" if r["policy_lag"] is not None else "—"
        cpu = f"{r['own_cpu_s']:.0f} / {r['children_cpu_s']:.0f}" if "own_cpu_s" in r else "—"
        fpb = r.get("frames_per_batch", FPB.get(r["algorithm"]))
        out.append(f"| {r['algorithm']} | {r['frames']:,} | {fpb:,} | {r['backend']} | {r['workers']} | {r['seed']} | "
                   f"{r['fps']:,.0f} | {ratio} | {r['loop_s']:.1f} | {r['total_s']:.1f} | {r['sync_ms']:.2f} | "
                   f"{lag} | {cpu} | {r['score']:.3f} |")
    out += ["", *model(rows)]
    return "\n".join(out) + "\n"


def model(rows: list[dict]) -> list[str]:
    """A scaling model per algorithm from the newest sweep that has the wait/learn split: an in-process collector
    delivers ``c = frames / wait_s`` frames/s, the learner consumes ``L = frames / learn_s`` frames/s, a weight sync
    costs ``sync_ms`` (the multi-worker backends' mean). With ``N`` workers on ``N`` free cores a synchronous
    backend runs at ``frames / (wait_s / N + learn_s + iterations * sync)``; an asynchronous one at
    ``min(N * c, frames / (learn_s + iterations * sync))``: the learner saturates at ``N* = L / c`` workers."""
    out = ["## Scaling model", "", "| algorithm | collector c (fr/s, 1 worker) | learner L (fr/s) | sync ms | N* = L/c "
           "| sync fps at N = 1, 2, 4, 8 | async fps at N = 1, 2, 4, 8 |", "|---|---:|---:|---:|---:|---|---|"]
    for algorithm in sorted({r["algorithm"] for r in rows}):
        mine = [r for r in rows if r["algorithm"] == algorithm and "wait_s" in r]
        singles = [r for r in mine if r["config"] == "single"]
        if not singles:
            continue
        base = singles[-1]
        frames, wait, learn = base["frames"], base["wait_s"], base["learn_s"]
        syncs = [r["sync_ms"] for r in mine if r["backend"] != "single" and r["sweep"] == base["sweep"]]
        sync = statistics.mean(syncs) / 1000 if syncs else 0.0
        iters = frames / base.get("frames_per_batch", FPB.get(algorithm, frames))
        c, lrn = frames / wait, frames / learn
        sync_fps = [frames / (wait / n + learn + iters * sync) for n in (1, 2, 4, 8)]
        async_fps = [min(n * c, frames / (learn + iters * sync)) for n in (1, 2, 4, 8)]
        out.append(f"| {algorithm} | {c:,.0f} | {lrn:,.0f} | {1000 * sync:.1f} | {lrn / c:.2f} | "
                   f"{' / '.join(f'{x:,.0f}' for x in sync_fps)} | {' / '.join(f'{x:,.0f}' for x in async_fps)} |")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("algorithms", nargs="*", default=["mappo", "qmix"])
    p.add_argument("--configs", nargs="+", default=["single", "multisync:2", "multiasync:2", "ray:2"],
                   help="backend[:workers]")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--frames", type=int, default=None, help="frames per run (default: mappo 240k, qmix 80k)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the learner (workers use 1)")
    p.add_argument("--table", action="store_true", help="print the table of every run in the store")
    args = p.parse_args()
    if not args.table:
        sweep = time.strftime("%Y%m%d-%H%M%S")
        for seed in args.seeds:
            for algorithm in args.algorithms:
                for config in args.configs:
                    row = run(algorithm, config, seed, args.frames or FRAMES[algorithm], args.threads)
                    row["sweep"] = sweep
                    append_line(OUT, row, echo=True)
    print(table(load(OUT.stem, superseded=True)))


if __name__ == "__main__":
    main()
