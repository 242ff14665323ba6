"""Where MAPPO's update time goes, against TorchRL's own ``sota-implementations/multiagent/mappo_ippo.py``.

The update of one collected batch (VMAS ``navigation`` with BenchMARL's task arguments, continuous actions,
``--frames`` frames, ``--epochs`` passes of minibatches of ``--minibatch``, 256x256 tanh networks as the script's)
is timed four ways, all in one process on the same batch, round-robin (``--rounds`` rounds; the median and the
fastest round are kept):

- ``ours``: :func:`marl_trl.trainer.updates.update`, the trainer's path (our MAPPO parts and loss).
- ``ours_bare``: the same loss and optimiser driven by the sota script's loop (replay-buffer minibatches,
  ``loss(...)``, the three terms summed, backward, ``clip_grad_norm_``, step, zero_grad): the trainer's own cost is
  ``ours - ours_bare``.
- ``ours_plain_loss``: ``ours`` with the loss options the script does not use switched off (``value_norm``,
  ``clip_value``; advantages still normalised): what those options cost.
- ``sota``: the script's networks (``MultiAgentMLP`` actor with ``NormalParamExtractor`` and ``TanhNormal``,
  centralised ``MultiAgentMLP`` critic on the observations) and loss (``ClipPPOLoss``, no advantage
  normalisation) in its loop.

Prints ms per gradient step (median and fastest round, each also as a ratio to ``sota``) and, with ``--profile``, the
top of a cProfile of one ``ours`` and one ``sota`` update by own time. With ``--store`` the timings are a row of
benchmark ``update_overhead`` in the results store.

    python benchmarks/update_overhead.py                       # 6,000 frames, 45 x 400 (BenchMARL's gradient work)
    python benchmarks/update_overhead.py --profile --rounds 3
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import pstats
import shlex
import statistics
import sys
import time

import torch
from results_io import add_run  # benchmarks/ is on sys.path
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs.libs.vmas import VmasEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss

import marl_trl
from marl_trl.algorithms import build, make_optimizer
from marl_trl.trainer.state import RunState
from marl_trl.trainer.updates import update

#: BenchMARL 1.5.2's conf/task/vmas/navigation.yaml (benchmarks/peers/run.py TASKS)
NAVIGATION = {"max_steps": 100, "n_agents": 3, "collisions": True, "agents_with_same_goal": 1,
              "observe_all_goals": False, "shared_rew": False, "split_goals": False, "lidar_range": 0.35,
              "agent_radius": 0.1}
TERMS = ("loss_objective", "loss_critic", "loss_entropy")


def vmas(num_envs: int, seed: int) -> VmasEnv:
    return VmasEnv("navigation", num_envs=num_envs, continuous_actions=True, seed=seed, device="cpu",
                   categorical_actions=True, clamp_actions=True, **NAVIGATION)


def our_run(env, cfg) -> RunState:
    parts = build("mappo", env, cfg)
    return RunState("mappo", cfg, parts, make_optimizer(parts, cfg), env, None, {}, 0, env.batch_size[0])


def sota_loss(env) -> tuple[ClipPPOLoss, torch.optim.Optimizer]:
    """The networks and loss of TorchRL's mappo_ippo.py (MAPPO: centralised critic, shared parameters)."""
    obs = env.observation_spec["agents", "observation"].shape[-1]
    act = env.full_action_spec_unbatched[env.action_key].shape[-1]
    mlp = dict(n_agents=env.n_agents, share_params=True, depth=2, num_cells=256, activation_class=nn.Tanh)
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(MultiAgentMLP(obs, 2 * act, centralised=False, **mlp), NormalParamExtractor()),
                         in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")]),
        spec=env.full_action_spec_unbatched, in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key], distribution_class=TanhNormal, return_log_prob=True,
        distribution_kwargs={"low": env.full_action_spec_unbatched[env.action_key].space.low,
                             "high": env.full_action_spec_unbatched[env.action_key].space.high})
    critic = ValueOperator(MultiAgentMLP(obs, 1, centralised=True, **mlp), in_keys=[("agents", "observation")])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, normalize_advantage=False)
    loss.set_keys(reward=env.reward_key, action=env.action_key, sample_log_prob=("agents", "action_log_prob"),
                  advantage=("agents", "advantage"), value_target=("agents", "value_target"))
    return loss, torch.optim.Adam(loss.parameters(), 5e-5)


def bare_update(loss, optim, data, epochs: int, minibatch: int) -> int:
    """The sota script's update of one batch; returns the gradient steps taken."""
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(data.numel()), sampler=SamplerWithoutReplacement(),
                                    batch_size=minibatch)
    buffer.extend(data.reshape(-1))
    steps = 0
    for _ in range(epochs):
        for _ in range(data.numel() // minibatch):
            vals = loss(buffer.sample())
            (vals["loss_objective"] + vals["loss_critic"] + vals["loss_entropy"]).backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
            optim.step()
            optim.zero_grad()
            steps += 1
    return steps


def profile_top(fn, n: int = 18) -> str:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(n)
    return out.getvalue()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=6000, help="frames of the collected batch (100-step episodes)")
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--minibatch", type=int, default=400)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--profile", action="store_true")
    p.add_argument("--store", action="store_true")
    p.add_argument("--note", default="")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    env = vmas(args.frames // NAVIGATION["max_steps"], 0)
    base = dict(hidden_sizes=(256, 256), activation="tanh", frames_per_batch=args.frames,
                minibatch_size=args.minibatch, num_epochs=args.epochs, lr=5e-5, gamma=0.99, gae_lambda=0.9)
    cfg = marl_trl.default_config("mappo", **base)
    runs = {"ours": our_run(env, cfg),
            "ours_plain_loss": our_run(env, dataclasses.replace(cfg, value_norm=False, clip_value=False))}
    collector = Collector(env, runs["ours"].parts.exploration_policy, frames_per_batch=args.frames,
                          total_frames=args.frames)
    batch = runs["ours"].parts.process_batch(next(iter(collector)))
    collector.shutdown()
    sloss, soptim = sota_loss(env)  # learns from the advantages and value targets our critic wrote into the batch
    ours = runs["ours"].parts.loss["agents"]
    variants = {
        "ours": lambda: update(runs["ours"], batch.clone(), "cpu"),
        "ours_bare": lambda: bare_update(ours, runs["ours"].optimizer, batch.clone(), args.epochs, args.minibatch),
        "ours_plain_loss": lambda: update(runs["ours_plain_loss"], batch.clone(), "cpu"),
        "sota": lambda: bare_update(sloss, soptim, batch.clone(), args.epochs, args.minibatch),
    }
    steps = args.epochs * (args.frames // args.minibatch)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds + 1):  # the first round warms up and is dropped
        for name, fn in variants.items():
            start = time.perf_counter()
            fn()
            times[name].append(1000 * (time.perf_counter() - start) / steps)
    ms = {k: statistics.median(v[1:]) for k, v in times.items()}
    fastest = {k: min(v[1:]) for k, v in times.items()}  # the round least disturbed by the rest of the machine
    print(f"ms per gradient step ({args.rounds} rounds, {steps} steps of {args.minibatch} each, {args.threads} "
          f"thread(s)): median (x sota) | fastest round (x sota)")
    for k in variants:
        print(f"  {k:16s} {ms[k]:6.2f} ({ms[k] / ms['sota']:.3f}x) | {fastest[k]:6.2f} "
              f"({fastest[k] / fastest['sota']:.3f}x)  rounds {[round(t, 2) for t in times[k][1:]]}")
    if args.profile:
        for name in ("ours", "sota"):
            print(f"--- cProfile of one {name} update (own time)\n{profile_top(variants[name])}")
    if args.store:
        add_run("update_overhead", {
            "algorithm": "mappo", "env": "navigation", "env_kwargs": NAVIGATION, "seed": 0, "frames": args.frames,
            "torch_threads": args.threads,
            "command": shlex.join(["python", "benchmarks/update_overhead.py", *sys.argv[1:]]),
            "epochs": args.epochs, "minibatch": args.minibatch, "rounds": args.rounds,
            **{f"ms_{k}": round(v, 2) for k, v in ms.items()}, "ours_over_sota": round(ms["ours"] / ms["sota"], 3),
            **{f"fastest_ms_{k}": round(v, 2) for k, v in fastest.items()},
            "fastest_ours_over_sota": round(fastest["ours"] / fastest["sota"], 3),
            "round_ms": {k: v[1:] for k, v in times.items()}, "note": args.note})


if __name__ == "__main__":
    main()
