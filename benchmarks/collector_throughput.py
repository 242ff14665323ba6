"""Collection frames/s with the MAPPO policy in the loop (TorchRL ``Collector``), ours vs VMAS, and where a MAPPO
training iteration spends its time (env, policy, GAE, update).

Part 1: ``torchrl.collectors.Collector(env, parts.exploration_policy, frames_per_batch=B * 25, ...)`` with the
exploration policy of ``marl_trl.algorithms.build("mappo", env)`` (default config: 64x64 tanh MLPs) on
``marl_trl.make_env("navigation", num_envs=B)`` and on TorchRL's ``VmasEnv("simple_spread", num_envs=B, n_agents=3,
continuous_actions=False, max_steps=25)``. One frame = one env of the batch advanced once. Per batch size, the two
contenders run interleaved, ``--repeats`` rounds, and the median is kept. Inside each timed round the env's
``_step``/``_reset`` and the policy's ``forward`` are timed (instance-level wrappers), so the table also splits the
collection time into env, policy and the collector's own bookkeeping (``step_mdp``, spec checks, tensordict stacking).

Part 2: one ``marl_trl.train("mappo", env="navigation", **PPO_FAST)`` run with timers around
``BatchedCore.step``/``reset`` (the numpy core), ``MultiAgentCoreEnv._step``/``_reset`` (the EnvBase adapter),
the actor's forward without gradients (the collector's policy calls), ``ComputeAdvantages`` (GAE) and the trainer's
``_update`` (the PPO epochs); shares are summed over iterations 2..N-1 (the first warms up, the last evaluates).

    python benchmarks/collector_throughput.py                       # full table (B = 32, 1024, 8192)
    python benchmarks/collector_throughput.py --num-envs 32 1024 --repeats 3 --profile-iterations 8

Each collection row, and the training-iteration profile (``kind: profile``), is a row of benchmark
``collector_throughput`` in the results store; the tables are printed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from results_io import machine, patched, save  # benchmarks/ is on sys.path

import marl_trl
from marl_trl.presets import RECIPES

RESULTS = Path(__file__).resolve().parent / "results"
EPISODE = 25  # both envs: 25-step episodes; one batch = one episode of every env
#: MAPPO on navigation as benchmarks/train_actor_critic.py runs it
PPO_FAST = RECIPES["ppo_fast"]


class Timers:
    """Seconds spent in named wrapped callables; ``wrap`` returns a timing wrapper that adds to ``name``."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = {}

    def wrap(self, name: str, fn, when=None):
        self.spent.setdefault(name, 0.0)

        def wrapper(*args, **kwargs):
            if when is not None and not when():
                return fn(*args, **kwargs)
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.spent[name] += time.perf_counter() - start
        return wrapper

    def snapshot(self) -> dict[str, float]:
        return dict(self.spent)


# ---------------------------------------------------------------------------------------------- part 1: collection
def make_env(kind: str, num_envs: int):
    if kind == "ours":
        return marl_trl.make_env("navigation", num_envs=num_envs, seed=0)
    from torchrl.envs import VmasEnv

    return VmasEnv("simple_spread", num_envs=num_envs, n_agents=3, continuous_actions=False, max_steps=EPISODE,
                   device="cpu", seed=0)


class Contender:
    """An env, its MAPPO exploration policy and an endless ``Collector``, with env and policy timers."""

    def __init__(self, kind: str, num_envs: int) -> None:
        from torchrl.collectors import Collector

        self.kind, self.num_envs = kind, num_envs
        self.env = make_env(kind, num_envs)
        torch.manual_seed(0)
        parts = marl_trl.algorithms.build("mappo", self.env)
        self.critic_in_keys = parts.loss["agents"].critic_network.in_keys
        policy = parts.exploration_policy
        self.timers = Timers()
        # instance attributes shadow the class methods: EnvBase.step calls self._step, nn.Module.__call__ self.forward
        self.env._step = self.timers.wrap("env", self.env._step)
        self.env._reset = self.timers.wrap("env", self.env._reset)
        policy.forward = self.timers.wrap("policy", policy.forward)
        self.frames_per_batch = num_envs * EPISODE
        self.collector = Collector(self.env, policy, frames_per_batch=self.frames_per_batch, total_frames=-1,
                                   auto_register_policy_transforms=False)
        self.batches = iter(self.collector)
        next(self.batches)  # warm-up batch (first reset, lazy allocations)

    def time(self, frames: int) -> dict[str, float]:
        """Collect at least ``frames`` frames (whole batches); frames/s and the env/policy shares of that time."""
        n_batches = max(1, round(frames / self.frames_per_batch))
        before = self.timers.snapshot()
        start = time.perf_counter()
        n = 0
        for _ in range(n_batches):
            n += next(self.batches).numel()
        wall = time.perf_counter() - start
        after = self.timers.snapshot()
        env_s, pol_s = after["env"] - before["env"], after["policy"] - before["policy"]
        return {"fps": n / wall, "env_share": env_s / wall, "policy_share": pol_s / wall,
                "other_share": 1.0 - (env_s + pol_s) / wall, "frames": n}

    def close(self) -> None:
        self.collector.shutdown()
        self.env.close()


def collection_table(num_envs: list[int], repeats: int, frames: int) -> list[dict]:
    rows = []
    for B in num_envs:
        contenders = {}
        for kind in ("ours", "vmas"):
            try:
                contenders[kind] = Contender(kind, B)
            except Exception as exc:  # vmas missing or failing: reported, not fatal
                print(f"{kind} B={B} unavailable: {type(exc).__name__}: {exc}")
        samples: dict[str, list[dict]] = {k: [] for k in contenders}
        for _ in range(repeats):  # interleaved rounds
            for kind, c in contenders.items():
                samples[kind].append(c.time(frames))
        med = {kind: {m: statistics.median(s[m] for s in ss) for m in ss[0]} for kind, ss in samples.items()}
        for kind, c in contenders.items():
            row = {"env": "navigation (ours)" if kind == "ours" else "VmasEnv simple_spread", "kind": kind,
                   "num_envs": B, "frames_per_batch": c.frames_per_batch, "frames_per_round": med[kind]["frames"],
                   "critic_in_keys": [list(k) if isinstance(k, tuple) else k for k in c.critic_in_keys],
                   **{k: v for k, v in med[kind].items() if k != "frames"},
                   "fps_samples": [s["fps"] for s in samples[kind]]}
            rows.append(row)
        if "ours" in med and "vmas" in med:
            ratio = med["ours"]["fps"] / med["vmas"]["fps"]
            for r in rows[-len(contenders):]:
                r["ours_over_vmas"] = ratio
        for r in rows[-len(contenders):]:
            print(format_row(r), flush=True)
        for c in contenders.values():
            c.close()
    return rows


# ----------------------------------------------------------------------------------- part 2: one training iteration
def profile_iteration(iterations: int, seed: int = 0) -> dict:
    """Where a MAPPO iteration on navigation (PPO_FAST) spends its time, summed over iterations 2..N-1."""
    from marl_trl.envs.core.base import BatchedCore
    from marl_trl.envs.torchrl_env import MultiAgentCoreEnv
    from torchrl.modules import ProbabilisticActor

    import marl_trl.trainer.training as training
    from marl_trl.algorithms.mappo import ComputeAdvantages

    timers = Timers()
    patches = [(BatchedCore, "step", "core"), (BatchedCore, "reset", "core"),
               (MultiAgentCoreEnv, "_step", "env"), (MultiAgentCoreEnv, "_reset", "env"),
               (ComputeAdvantages, "__call__", "gae"), (training, "update", "update")]
    replacements = [(owner, attr, timers.wrap(name, getattr(owner, attr))) for owner, attr, name in patches]
    # the actor's forward without gradients: the collector's policy calls (the losses run with gradients)
    replacements.append((ProbabilisticActor, "forward", timers.wrap("policy", ProbabilisticActor.forward,
                                                                    when=lambda: not torch.is_grad_enabled())))
    snaps: list[dict] = []
    with patched(replacements):
        frames = iterations * PPO_FAST["frames_per_batch"]
        start = time.perf_counter()
        result = marl_trl.train("mappo", env="navigation", seed=seed, total_frames=frames, progress=False,
                                logger=None, eval_every=10**12,
                                callback=lambda rec, run: snaps.append(timers.snapshot()),
                                **PPO_FAST)
        total = time.perf_counter() - start
    hist = result.history
    # counters between callback k-1 and k belong to iteration k (0-based); skip the first and the last (eval)
    keep = range(1, len(hist) - 1)
    wall = sum(hist[k]["frames"] - hist[k - 1]["frames"] for k in keep)  # frames
    n = {k: hist[k]["frames"] - hist[k - 1]["frames"] for k in keep}
    it_s = sum(n[k] / hist[k]["perf/fps"] for k in keep)
    collect_s = sum(n[k] / hist[k]["perf/collect_fps"] for k in keep)
    spent = {name: sum(snaps[k][name] - snaps[k - 1][name] for k in keep) for name in timers.spent}
    parts = {"env_core_s": spent["core"], "env_adapter_s": spent["env"] - spent["core"], "policy_s": spent["policy"],
             "collector_other_s": collect_s - spent["env"] - spent["policy"], "gae_s": spent["gae"],
             "update_s": spent["update"],
             "trainer_other_s": it_s - collect_s - spent["gae"] - spent["update"]}
    return {"algorithm": "mappo", "env": "navigation", "config": PPO_FAST, "seed": seed,
            "iterations_run": len(hist), "iterations_measured": len(keep), "frames_measured": wall,
            "run_wall_s": total, "iteration_s": it_s / len(keep), "collect_s": collect_s / len(keep),
            "loop_fps": wall / it_s, "collect_fps": wall / collect_s,
            "seconds_per_iteration": {k: v / len(keep) for k, v in parts.items()},
            "shares": {k[:-2]: v / it_s for k, v in parts.items()},
            "env_share": spent["env"] / it_s,
            "networks_share": (spent["policy"] + spent["gae"] + spent["update"]) / it_s}


# ------------------------------------------------------------------------------------------------------- output
def _fmt(x, spec=",.0f"):
    return "n/a" if x is None else format(x, spec)


def format_row(r: dict) -> str:
    return (f"{r['env']:>22} B={r['num_envs']:>5}  {_fmt(r['fps']):>10} frames/s  env {r['env_share']:.0%}  "
            f"policy {r['policy_share']:.0%}  collector {r['other_share']:.0%}"
            + (f"  ours/vmas x{r['ours_over_vmas']:.1f}" if "ours_over_vmas" in r else ""))


def markdown(result: dict) -> str:
    lines = [f"Machine: {result['machine']}; torch threads 1; 2-core CPU shared with other jobs; median of "
             f"{result['repeats']} interleaved rounds.", "",
             "**Collection with the MAPPO policy in the loop**: `torchrl.collectors.Collector(env, "
             "parts.exploration_policy, frames_per_batch=B*25, auto_register_policy_transforms=False)`, policy of "
             "`marl_trl.algorithms.build(\"mappo\", env)` (default config, 64x64 tanh, stochastic actions). Frames/s "
             "= env-steps/s of the batch (one env advanced once). Shares are of the collection wall time: env = "
             "inside the env's `_step`/`_reset` (ours: numpy core + EnvBase adapter; VMAS: its torch simulation "
             "and wrapper), policy = the actor's forward, collector = the rest (step_mdp, spec checks, "
             "tensordict stacking and copies). Ours is navigation (obs 8, 5 actions); VMAS is simple_spread "
             "(obs 14, 9 actions), so the policy nets differ slightly in size.", "",
             "| env | num_envs | frames/batch | frames/s | env share | policy share | collector share | ours / VMAS |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        lines.append(f"| {r['env']} | {r['num_envs']} | {r['frames_per_batch']:,} | {_fmt(r['fps'])} | "
                     f"{r['env_share']:.0%} | {r['policy_share']:.0%} | {r['other_share']:.0%} | "
                     f"{_fmt(r.get('ours_over_vmas'), '.1f')}× |")
    p = result.get("profile")
    if p:
        s, sec = p["shares"], p["seconds_per_iteration"]
        lines += ["", f"**One MAPPO training iteration** (`marl_trl.train(\"mappo\", env=\"navigation\", **PPO_FAST)`: "
                  f"{p['config']['num_envs']} envs, {p['config']['frames_per_batch']:,} frames/batch, minibatches of "
                  f"{p['config']['minibatch_size']}, 10 epochs; mean over iterations 2..{p['iterations_run'] - 1} "
                  f"of {p['iterations_run']}): {p['iteration_s'] * 1000:.0f} ms per iteration, loop "
                  f"{p['loop_fps']:,.0f} frames/s, collection alone {p['collect_fps']:,.0f} frames/s. "
                  f"Env: {p['env_share']:.0%} of the iteration; networks (policy forward + GAE + PPO update): "
                  f"{p['networks_share']:.0%}.", "",
                  "| part | ms / iteration | share |", "|---|---:|---:|"]
        names = {"env_core": "env: numpy core (`BatchedCore.step`/`reset`)",
                 "env_adapter": "env: EnvBase adapter (`MultiAgentCoreEnv._step`/`_reset` minus core)",
                 "policy": "policy forward in the collector (no grad)",
                 "collector_other": "collector bookkeeping (rest of collection)",
                 "gae": "GAE (`ComputeAdvantages`, critic forward)",
                 "update": "PPO update (`_update`: epochs x minibatches, fwd+bwd+Adam)",
                 "trainer_other": "trainer bookkeeping (episode tracker, records)"}
        for k, label in names.items():
            lines.append(f"| {label} | {sec[k + '_s'] * 1000:.1f} | {s[k]:.1%} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[32, 1024, 8192])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--frames", type=int, default=20_000, help="frames per timed round (at least one batch)")
    parser.add_argument("--profile-iterations", type=int, default=12, help="0 skips the training-iteration profile")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = collection_table(args.num_envs, args.repeats, args.frames)
    result = {"machine": machine(), "torch_threads": 1, "repeats": args.repeats, "rows": rows}
    if args.profile_iterations:
        result["profile"] = profile_iteration(max(3, args.profile_iterations))
        print(f"training iteration: env {result['profile']['env_share']:.0%}, networks "
              f"{result['profile']['networks_share']:.0%}", flush=True)
    shared = {k: v for k, v in result.items() if k not in ("rows", "profile")}
    profile = [{**result["profile"], "kind": "profile"}] if "profile" in result else []
    save("collector_throughput", {**shared, "rows": result["rows"] + profile}, out=args.out)
    print(markdown(result))
    return result


if __name__ == "__main__":
    main()
