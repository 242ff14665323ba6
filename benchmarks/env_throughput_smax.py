"""Env-steps per second of our batched SMAX core against JaxMARL's SMAX, jitted and vmapped on this CPU, side by
side in one run; and the memory of one env's state in each.

    python benchmarks/env_throughput_smax.py                        # 3m and 2s3z, 1 / 64 / 1,024 envs, both modes
    python benchmarks/env_throughput_smax.py --maps 3m --num-envs 1024 --repeats 3

Contenders, with uniformly random *available* actions (the action mask) for every controlled unit, at each batch size
``B`` and for both modes — ``heuristic`` (the allies act, the built-in heuristic enemy answers: JaxMARL's
``HeuristicEnemySMAX``) and ``both_teams`` (every unit acts: JaxMARL's ``SMAX``):

- **ours**: ``marl_trl.make_env("smax", map_name=..., num_envs=B).rollout(T, break_when_any_done=False)`` (TorchRL's
  random policy, masked; finished episodes reset inside the rollout), torch threads 1.
- **jaxmarl**: ``jax.lax.scan`` over ``T`` steps of ``jax.vmap(env.step)`` (its step resets finished episodes) with
  masked random actions drawn in the same compiled function, compiled once before timing (compile time reported
  apart), run in its own process (``--jax-worker``) so JAX's threads and torch's do not share one; XLA's default
  CPU threading (all cores).

One env-step = one env of the batch advanced once. Each contender runs ``--repeats`` timed rounds (JaxMARL's after
its one compile, in its process), one after the other in the same run; the median is kept. Memory per env: the bytes
of the arrays that hold the batch's state (ours: the core's numpy arrays; JaxMARL: the leaves of its state pytree),
over ``B``. Each (map, mode, B) is a row of benchmark ``env_throughput`` (table ``smax_vs_jaxmarl``); ``x_jaxmarl``
is ours over JaxMARL's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np

NAME = "env_throughput"
MODES = ("heuristic", "both_teams")


def jax_worker(map_name: str, mode: str, num_envs: int, steps: int, repeats: int) -> dict:
    """JaxMARL's SMAX (in this process): compile, then ``repeats`` timed rollouts of ``steps`` steps."""
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.smax import SMAX, HeuristicEnemySMAX, map_name_to_scenario

    scenario = map_name_to_scenario(map_name)
    env = HeuristicEnemySMAX(scenario=scenario) if mode == "heuristic" else SMAX(scenario=scenario)
    agents = env.agents

    def act(key, state):
        avail = env.get_avail_actions(state)
        keys = jax.random.split(key, len(agents))
        return {a: jax.random.categorical(k, jnp.where(avail[a], 0.0, -jnp.inf)) for a, k in zip(agents, keys)}

    def one(carry, _):
        key, state = carry
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.vmap(act)(jax.random.split(k_act, num_envs), state)
        _, state, _, _, _ = jax.vmap(env.step)(jax.random.split(k_step, num_envs), state, actions)
        return (key, state), None

    @jax.jit
    def rollout(key, state):
        return jax.lax.scan(one, (key, state), None, length=steps)[0]

    key = jax.random.PRNGKey(0)
    _, state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, num_envs))
    start = time.perf_counter()
    jax.block_until_ready(rollout(key, state))
    compile_s = time.perf_counter() - start
    sps = []
    for r in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(rollout(jax.random.PRNGKey(r + 1), state))
        sps.append(num_envs * steps / (time.perf_counter() - start))
    state_bytes = sum(np.asarray(leaf).nbytes for leaf in jax.tree.leaves(state))
    return {"sps": sps, "compile_s": compile_s, "bytes_per_env": state_bytes / num_envs, "jax": jax.__version__}


def ours(map_name: str, mode: str, num_envs: int, steps: int, repeats: int) -> dict:
    import torch

    import marl_trl

    torch.set_num_threads(1)
    env = marl_trl.make_env("smax", map_name=map_name, num_envs=num_envs, seed=0,
                            heuristic_enemy=mode == "heuristic")
    env.rollout(3, break_when_any_done=False)  # warm-up
    sps = []
    for _ in range(repeats):
        start = time.perf_counter()
        env.rollout(steps, break_when_any_done=False)
        sps.append(num_envs * steps / (time.perf_counter() - start))
    core = env.core
    state_bytes = sum(v.nbytes for v in vars(core).values() if isinstance(v, np.ndarray) and v.ndim
                      and num_envs in v.shape)  # the per-env arrays (tables shared by the batch are left out)
    return {"sps": sps, "bytes_per_env": state_bytes / num_envs}


def measure(map_name: str, mode: str, num_envs: int, repeats: int) -> dict:
    steps = int(np.clip(100_000 // num_envs, 50, 2000))
    mine = ours(map_name, mode, num_envs, steps, repeats)
    out = subprocess.run([sys.executable, __file__, "--jax-worker", map_name, mode, str(num_envs), str(steps),
                          str(repeats)], check=True, capture_output=True, text=True).stdout
    theirs = json.loads(out.strip().splitlines()[-1])
    a, b = statistics.median(mine["sps"]), statistics.median(theirs["sps"])
    return {"env": "smax", "env_kwargs": {"map_name": map_name, "heuristic_enemy": mode == "heuristic"},
            "map": map_name, "mode": mode, "num_envs": num_envs, "steps": steps, "repeats": repeats,
            "ours_sps": a, "jaxmarl_sps": b, "x_jaxmarl": a / b, "jaxmarl_compile_s": theirs["compile_s"],
            "ours_bytes_per_env": mine["bytes_per_env"], "jaxmarl_bytes_per_env": theirs["bytes_per_env"],
            "jax": theirs["jax"]}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--maps", nargs="+", default=["3m", "2s3z"])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jax-worker", nargs=5, metavar=("MAP", "MODE", "B", "STEPS", "REPEATS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.jax_worker:
        m, mode, b, steps, repeats = args.jax_worker
        print(json.dumps(jax_worker(m, mode, int(b), int(steps), int(repeats))))
        return []
    from results_io import add_run  # benchmarks/ is on sys.path

    rows = []
    for map_name in args.maps:
        for mode in args.modes:
            for B in args.num_envs:
                row = measure(map_name, mode, B, args.repeats)
                add_run(NAME, {**row, "table": "smax_vs_jaxmarl", "torch_threads": 1},
                        key=("num_envs", "table", "mode", "map"))
                rows.append(row)
                print(f"{map_name:>5} {mode:>10} B={B:>5}  ours {row['ours_sps']:>10,.0f}/s  jaxmarl "
                      f"{row['jaxmarl_sps']:>10,.0f}/s  x{row['x_jaxmarl']:.2f}  bytes/env "
                      f"{row['ours_bytes_per_env']:.0f} vs {row['jaxmarl_bytes_per_env']:.0f}", flush=True)
    return rows


if __name__ == "__main__":
    main()
