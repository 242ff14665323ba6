"""Where a value-based run's time goes: updates/s and samples/s of every value loss at several batch sizes, MLP and
GRU agents, and each update's time split into replay sampling, the loss's forward pass (agents, mixer, targets),
backward, gradient clipping, the optimiser step and the target-network update.

Each cell is a short ``marl_trl.train`` run (navigation ``observe_agents=True``, 64 envs, 1,600-frame batches = 64
whole episodes, ``updates_per_batch`` steps per batch) with timers wrapped around those calls, so the measured path
is the trainer's own. Runs go one after another on the threads given (``--threads``, default 2 = the whole machine:
run it alone). Each cell is a row of benchmark ``gradient_step`` in the results store, added as it finishes; the
table is printed at the end.

    python benchmarks/gradient_step.py                          # 7 losses x {128, 512, 2048} x {mlp, gru}
    python benchmarks/gradient_step.py --algorithms qmix --batch-sizes 512 --agent-nets mlp
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from contextlib import contextmanager

import torch
from results_io import machine, patched, save  # benchmarks/ is on sys.path
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import LossModule
from torchrl.objectives.utils import TargetNetUpdater

import marl_trl
from marl_trl.trainer import training

ALGORITHMS = ("iql", "vdn", "qmix", "qplex", "qtran", "ow_qmix", "cw_qmix")
PHASES = ("sample", "forward", "backward", "clip", "optimiser", "target")
BASE = dict(num_envs=64, frames_per_batch=1600, gamma=0.97, lr=1e-3, hidden_sizes=(128, 128))


@contextmanager
def timers():
    """Patch the calls one gradient step makes with accumulating timers; yields the totals (seconds, counts)."""
    spent: dict[str, float] = defaultdict(float)
    depth = {"loss": 0}

    def timed(phase, fn, guard=None):
        def wrapper(*args, **kwargs):
            if guard is not None and depth[guard]:  # a loss calling another loss: count the outer one only
                return fn(*args, **kwargs)
            if guard is not None:
                depth[guard] += 1
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[phase] += time.perf_counter() - start
                if guard is not None:
                    depth[guard] -= 1
        return wrapper

    patches = [(TensorDictReplayBuffer, "sample", "sample", None), (LossModule, "__call__", "forward", "loss"),
               (torch.Tensor, "backward", "backward", None), (torch.nn.utils, "clip_grad_norm_", "clip", None),
               (torch.optim.Adam, "step", "optimiser", None), (torch.optim.RMSprop, "step", "optimiser", None),
               (TargetNetUpdater, "step", "target", None), (training, "update", "update", None)]
    with patched([(obj, name, timed(phase, getattr(obj, name), guard)) for obj, name, phase, guard in patches]):
        yield spent


def cell(algorithm: str, batch_size: int, agent_net: str, batches: int, updates: int, seed: int = 0) -> dict:
    frames = batches * BASE["frames_per_batch"]
    overrides = dict(BASE, batch_size=batch_size, updates_per_batch=updates, agent_net=agent_net,
                     buffer_size=max(frames, batch_size), eval_every=10 * frames, heldout_episodes=64)
    with timers() as spent:
        start = time.perf_counter()
        r = marl_trl.train(algorithm, env="navigation", env_kwargs={"observe_agents": True}, total_frames=frames,
                           seed=seed, progress=False, logger=None, preset=None, **overrides)
        wall = time.perf_counter() - start
    n = batches * updates
    upd = spent["update"]
    shares = {p: spent[p] / upd for p in PHASES}
    shares["other"] = 1.0 - sum(shares.values())
    return {"algorithm": algorithm, "agent_net": agent_net, "batch_size": batch_size, "updates": n,
            "updates_per_s": n / upd, "samples_per_s": n * batch_size / upd, "ms_per_update": 1000 * upd / n,
            "update_share_of_wall": upd / wall, "wall_s": wall, "frames": r.history[-1]["frames"],
            "shares": shares}


def markdown(rows: list[dict], header: str) -> str:
    lines = [header, "", "| loss | agents | batch | updates/s | samples/s | ms/update | " + " | ".join(PHASES)
             + " | other |", "|" + "---|" * (7 + len(PHASES))]
    for r in rows:
        lines.append(f"| {r['algorithm']} | {r['agent_net']} | {r['batch_size']} | {r['updates_per_s']:.1f} | "
                     f"{r['samples_per_s']:,.0f} | {r['ms_per_update']:.1f} | "
                     + " | ".join(f"{100 * r['shares'][p]:.0f}%" for p in (*PHASES, "other")) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[128, 512, 2048])
    p.add_argument("--agent-nets", nargs="+", default=["mlp", "gru"])
    p.add_argument("--batches", type=int, default=6, help="collected batches of 1,600 frames per cell")
    p.add_argument("--updates", type=int, default=20, help="gradient steps per batch")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    header = (f"Gradient steps of the value losses (`python benchmarks/gradient_step.py`), navigation "
              f"observe_agents=True (3 agents), {args.batches} batches x {args.updates} updates per cell, "
              f"{args.threads} torch thread(s), one run at a time on a quiet machine; {machine()}. Batch = "
              f"transitions (GRU: batch/25 whole 25-step episodes). Phases are shares of the update time.")
    rows = []
    for net in args.agent_nets:
        for algorithm in args.algorithms:
            for bs in args.batch_sizes:
                rows.append(cell(algorithm, bs, net, args.batches, args.updates))
                r = rows[-1]
                print(f"{algorithm:8s} {net} batch {bs:5d}: {r['updates_per_s']:6.1f} updates/s "
                      f"{r['samples_per_s']:9,.0f} samples/s  " + " ".join(
                          f"{p} {100 * v:.0f}%" for p, v in r["shares"].items()), flush=True)
                save("gradient_step", {"machine": machine(), "threads": args.threads, "header": header, "rows": rows})
    print(markdown(rows, header))


if __name__ == "__main__":
    main()
