"""Env-steps per second with a random policy: our numpy cores, our EnvBase, VMAS through VmasEnv, mpe2 serially.

One env-step = one env of the batch advanced once. For each batch size, the contenders run interleaved, `--repeats`
times, and the median is kept (these machines are noisy), so the ratios printed are measured side by side.

    python benchmarks/env_throughput.py                    # full table (make bench)
    python benchmarks/env_throughput.py --num-envs 32 1024 --repeats 3
    python benchmarks/env_throughput.py --num-envs 1024 --envs simple_spread simple_spread_po simple_spread_po_masked \
        simple_tag simple_tag_po --name env_throughput_po     # partial observability vs full observation

Each (env, num_envs) is a row of benchmark ``env_throughput`` in the results store (``--name`` names the sweep);
the table is printed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from results_io import RESULTS, machine, save  # benchmarks/ is on sys.path

from marl_trl import envs, mpe2_module

#: benchmarked variants: label -> (registered env, kwargs). ``*_po`` rows are mpe2 1.2's partial observability, timed
#: beside the full-observation env they derive from (``FULL_OF``), whose throughput they are divided by.
VARIANTS = {
    "navigation": ("navigation", {}),
    "simple_spread": ("simple_spread", {}),
    "simple_spread_po": ("simple_spread", {"num_agent_neighbors": 1, "num_landmark_neighbors": 2, "radius": 0.8}),
    "simple_spread_po_masked": ("simple_spread", {"N": 3, "num_agent_neighbors": 1, "radius": 0.8,
                                                  "knn_mode": "masked"}),
    "simple_tag": ("simple_tag", {}),
    "simple_tag_po": ("simple_tag", {"num_agent_neighbors": 2, "radius": 0.8}),
}
FULL_OF = {"simple_spread_po": "simple_spread", "simple_spread_po_masked": "simple_spread",
           "simple_tag_po": "simple_tag"}


def make_variant(label: str, num_envs: int, torchrl: bool = True):
    name, kwargs = VARIANTS[label]
    maker = envs.make_env if torchrl else envs.make_core
    return maker(name, num_envs=num_envs, seed=0, **kwargs)


def time_raw_core(label: str, num_envs: int, steps: int) -> float:
    """(a) the numpy core alone: random actions, reset of finished rows, `steps` batched steps."""
    core = make_variant(label, num_envs, torchrl=False)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        core.step(core.random_actions(rng))
        done = core.done()
        if done.any():
            core.reset(done)
    return num_envs * steps / (time.perf_counter() - start)


def time_rollout(env, steps: int) -> float:
    """(b)/(c) any TorchRL env through `EnvBase.rollout` with its random policy, running through episode ends."""
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return env.batch_size.numel() * steps / (time.perf_counter() - start)


def time_envbase_step(env, steps: int) -> float:
    """(b') `EnvBase.step` alone on a fixed random action (the adapter's own cost, without rollout's bookkeeping)."""
    td = env.rand_action(env.reset())
    start = time.perf_counter()
    for _ in range(steps):
        env.step(td)
    return env.batch_size.numel() * steps / (time.perf_counter() - start)


def time_mpe2_serial(steps: int) -> float:
    """(d) mpe2's simple_spread (``simple_spread_v4`` on mpe2 1.2; 3 agents), one env stepped after the other."""
    env = mpe2_module("simple_spread").parallel_env(N=3, max_cycles=25)
    env.reset(seed=0)
    for a in env.possible_agents:
        env.action_space(a).seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            env.reset()
        env.step({a: env.action_space(a).sample() for a in env.agents})
    return steps / (time.perf_counter() - start)


def make_vmas(num_envs: int):
    try:
        from torchrl.envs import VmasEnv

        return VmasEnv("simple_spread", num_envs=num_envs, n_agents=3, continuous_actions=False, max_steps=25,
                       device="cpu", seed=0)
    except Exception as exc:  # vmas not installed or failing: reported, not fatal
        print(f"VMAS unavailable: {exc}")
        return None


def steps_for(num_envs: int) -> int:
    return int(np.clip(40_000 // num_envs, 40, 2000))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 32, 1024, 8192])
    parser.add_argument("--envs", nargs="+", default=["navigation", "simple_spread", "simple_spread_po"],
                        choices=sorted(VARIANTS), help="variants to time (a *_po row needs its full env too)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--name", default="env_throughput", help="results file stem under --out")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # same for every contender: the numpy cores are single-threaded

    try:
        import mpe2  # noqa: F401

        has_mpe2 = True
    except ImportError:
        has_mpe2 = False
        print("mpe2 not installed: column (d) skipped")

    rows = []
    for B in args.num_envs:
        steps = steps_for(B)
        missing = sorted({FULL_OF[v] for v in args.envs if v in FULL_OF} - set(args.envs))
        if missing:
            parser.error(f"partial-observability rows are divided by their full env's; add {missing} to --envs")
        ours = {label: make_variant(label, B) for label in args.envs}
        vmas = make_vmas(B)
        for env in [*ours.values(), vmas]:
            if env is not None:
                env.rollout(5, break_when_any_done=False)  # warm-up
        samples: dict[str, list[float]] = {}
        for _ in range(args.repeats):  # interleaved rounds
            for name, env in ours.items():
                samples.setdefault(f"{name}/raw", []).append(time_raw_core(name, B, steps))
                samples.setdefault(f"{name}/envbase", []).append(time_rollout(env, steps))
                samples.setdefault(f"{name}/step", []).append(time_envbase_step(env, steps))
            if vmas is not None:
                samples.setdefault("vmas", []).append(time_rollout(vmas, steps))
            if has_mpe2:  # serial mpe2 does not depend on B, but is timed in the same rounds for fair ratios
                samples.setdefault("mpe2", []).append(time_mpe2_serial(1000))
        med = {k: statistics.median(v) for k, v in samples.items()}
        mpe2_sps = med.get("mpe2")
        for name in args.envs:
            row = {"env": name, "num_envs": B, "steps": steps, "raw_sps": med[f"{name}/raw"],
                   "envbase_sps": med[f"{name}/envbase"],
                   "envbase_overhead": med[f"{name}/raw"] / med[f"{name}/envbase"] - 1.0,
                   "step_sps": med[f"{name}/step"], "step_overhead": med[f"{name}/raw"] / med[f"{name}/step"] - 1.0,
                   "vmas_sps": med.get("vmas"), "mpe2_serial_sps": mpe2_sps}
            row["x_vmas"] = row["envbase_sps"] / row["vmas_sps"] if row["vmas_sps"] else None
            row["x_mpe2"] = row["envbase_sps"] / mpe2_sps if mpe2_sps else None
            full = FULL_OF.get(name)
            row["kwargs"] = VARIANTS[name][1]
            # ratio of medians over the same interleaved rounds: this variant's rollout vs its full-observation env's
            row["x_full_obs"] = med[f"{name}/envbase"] / med[f"{full}/envbase"] if full else None
            rows.append(row)
            print(format_row(row), flush=True)

    result = {"machine": machine(), "torch_threads": 1, "repeats": args.repeats, "rows": rows}
    save(args.name, result, out=args.out, benchmark="env_throughput")
    print(markdown(result))
    return result


def _fmt(x, spec=",.0f"):
    return "n/a" if x is None else format(x, spec)


def format_row(r: dict) -> str:
    return (f"{r['env']:>14} B={r['num_envs']:>5}  raw {_fmt(r['raw_sps']):>11}/s  "
            f"EnvBase {_fmt(r['envbase_sps']):>11}/s (overhead {r['envbase_overhead']:+.0%}; "
            f"step alone {r['step_overhead']:+.0%})  VmasEnv {_fmt(r['vmas_sps']):>10}/s  "
            f"x{_fmt(r['x_vmas'], '.1f')}  mpe2 x{_fmt(r['x_mpe2'], ',.0f')}"
            + (f"  vs full obs x{r['x_full_obs']:.2f}" if r.get("x_full_obs") else ""))


def markdown(result: dict) -> str:
    lines = [f"Machine: {result['machine']}; torch threads 1; median of {result['repeats']} interleaved runs; "
             "random policy; env-steps/s (one env of the batch advanced once).", "",
             "| env | num_envs | (a) raw core | (b) EnvBase.rollout | rollout overhead over (a) | EnvBase.step "
             "overhead over (a) | (c) VmasEnv simple_spread | (b)/(c) | (d) mpe2 serial | (b)/(d) | (b) vs the "
             "full-observation env |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        lines.append(f"| {r['env']} | {r['num_envs']} | {_fmt(r['raw_sps'])} | {_fmt(r['envbase_sps'])} | "
                     f"{r['envbase_overhead']:+.0%} | {r['step_overhead']:+.0%} | {_fmt(r['vmas_sps'])} | "
                     f"{_fmt(r['x_vmas'], '.1f')}× | "
                     f"{_fmt(r['mpe2_serial_sps'])} | {_fmt(r['x_mpe2'], ',.0f')}× | "
                     f"{_fmt(r.get('x_full_obs'), '.2f')}{'×' if r.get('x_full_obs') else ''} |")
    variants = [f"`{label}` = {VARIANTS[label][0]}({', '.join(f'{k}={v!r}' for k, v in VARIANTS[label][1].items())})"
                for label in sorted({r["env"] for r in result["rows"]}) if VARIANTS.get(label, (0, {}))[1]]
    if variants:
        lines += ["", "Variants: " + "; ".join(variants) + "."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
