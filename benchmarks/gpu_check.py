"""The GPU learner against the CPU one: do they agree, and how much faster is the GPU?

1. Agreement: for MAPPO and QMIX on navigation ``observe_agents=True``, the same seed builds the same networks on the
   CPU; one batch is collected on the CPU (the numpy env and the collecting policy stay there), then the losses of
   the first ``--steps`` gradient steps on that batch are computed by a CPU learner and by a copy of it on
   ``--device``; they must agree within ``--rtol`` (float32 kernels differ in their last bits).
2. Speed: a short ``marl_trl.train(..., device=...)`` run of each algorithm on each device, updates/s and frames/s
   side by side in one process.

Without a GPU it says so and exits 0 (CI has none; the same copy-and-sync path runs there with ``device="cpu"`` in
the default test suite: tests/test_collection.py). Results: one row of benchmark ``gpu_check`` in the results store.

    python benchmarks/gpu_check.py                # cuda if there is one
    python benchmarks/gpu_check.py --device cpu   # the whole check, CPU against CPU
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import torch
from results_io import machine, save

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build, default_config
from marl_trl.algorithms.base import sum_losses

ENV_KWARGS = {"observe_agents": True}


def _config(algorithm: str):
    return default_config(algorithm, env="navigation", env_kwargs=ENV_KWARGS)  # the shipped preset's recipe


def first_losses(algorithm: str, device: str, steps: int, seed: int = 0) -> tuple[list[float], list[float]]:
    """Losses of ``steps`` Adam steps on one CPU-collected batch, by a CPU learner and by its copy on ``device``."""
    torch.manual_seed(seed)
    cfg = _config(algorithm)
    env = envs.make_env("navigation", num_envs=32, seed=seed, **ENV_KWARGS)
    parts = build(algorithm, env, cfg)
    with torch.no_grad():
        batch = parts.process_batch(env.rollout(50, parts.exploration_policy, break_when_any_done=False))
    batch = batch.reshape(-1)[: 4 * 256]  # a fixed minibatch: no sampling RNG in the comparison
    out = []
    for dev in ("cpu", device):
        losses = {g: copy.deepcopy(m).to(dev) for g, m in parts.losses().items()}
        params = [p for m in losses.values() for p in m.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=cfg.lr)
        data, curve = batch.to(dev), []
        for _ in range(steps):
            total = sum(sum_losses(m(data.clone()), parts.loss_keys) for m in losses.values())
            opt.zero_grad()
            total.backward()
            opt.step()
            curve.append(float(total.detach()))
        out.append(curve)
    return out[0], out[1]


def speed(algorithm: str, device: str, frames: int) -> dict:
    start = time.perf_counter()
    result = marl_trl.train(algorithm, env="navigation", env_kwargs=ENV_KWARGS, total_frames=frames, device=device,
                            progress=False, logger=None, heldout_episodes=200)
    cfg, h = result.config, result.history
    per_batch = (cfg.updates_per_batch if hasattr(cfg, "updates_per_batch")
                 else cfg.num_epochs * (cfg.frames_per_batch // cfg.minibatch_size))
    loop = h[-1]["wall_time"]
    return {"algorithm": algorithm, "device": device, "frames": h[-1]["frames"], "loop_s": round(loop, 2),
            "fps": round(h[-1]["frames"] / loop, 1), "updates_per_s": round(per_batch * len(h) / loop, 2),
            "total_s": round(time.perf_counter() - start, 2)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--rtol", type=float, default=1e-3)
    p.add_argument("--frames", type=int, nargs=2, default=[48_000, 16_000], metavar=("MAPPO", "QMIX"))
    args = p.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_check: no CUDA GPU on this machine (torch.cuda.is_available() is False); nothing to compare. "
              "The CPU side of the same code path runs in the default test suite (device='cpu').")
        return 0
    rows, ok = [], True
    for algorithm in ("mappo", "qmix"):
        cpu, dev = first_losses(algorithm, args.device, args.steps)
        agree = all(abs(a - b) <= args.rtol * max(1.0, abs(a)) for a, b in zip(cpu, dev))
        ok &= agree
        print(f"{algorithm}: first {args.steps} losses cpu {[round(x, 5) for x in cpu]}\n"
              f"{' ' * len(algorithm)}  {args.device:>23s} {[round(x, 5) for x in dev]}  agree={agree}")
        rows.append({"algorithm": algorithm, "cpu_losses": cpu, "device_losses": dev, "agree": agree})
    timing = []
    for algorithm in ("mappo", "qmix"):  # warm-up: the first run of a process pays for lazy initialisation
        for device in ("cpu", args.device):
            speed(algorithm, device, 1)
    for algorithm, frames in zip(("mappo", "qmix"), args.frames):
        for device in ("cpu", args.device):
            timing.append(speed(algorithm, device, frames))
            print(timing[-1], flush=True)
    md = ["# GPU learner check (`python benchmarks/gpu_check.py`)", "", f"Machine: {machine()}; device "
          f"{torch.cuda.get_device_name() if args.device.startswith('cuda') else args.device}.", "",
          f"| algorithm | losses agree (rtol {args.rtol:g}) | cpu updates/s | {args.device} updates/s | speed-up |",
          "|---|---|---:|---:|---:|"]
    for r in rows:
        c, d = (t for t in timing if t["algorithm"] == r["algorithm"])
        md.append(f"| {r['algorithm']} | {r['agree']} | {c['updates_per_s']} | {d['updates_per_s']} | "
                  f"{d['updates_per_s'] / c['updates_per_s']:.2f} |")
    save("gpu_check", {"machine": machine(), "agreement": rows, "timing": timing}, "\n".join(md) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
