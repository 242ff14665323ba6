"""What an exploration schedule costs per collected frame once it has ended: TorchRL 0.14's ``EGreedyModule.step``
(one frame at a time, a no-op after the end) against the trainer's ``advance_schedule``, side by side in one run.
One row of benchmark ``exploration_schedule`` in the results store.

    python benchmarks/exploration_schedule.py --frames 200000 --threads 1
"""

from __future__ import annotations

import argparse
import time

import torch
from results_io import machine, save  # benchmarks/ is on sys.path
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule

from marl_trl.algorithms.base import advance_schedule


def per_frame_us(step, frames: int) -> float:
    module = EGreedyModule(Categorical(5), eps_init=1.0, eps_end=0.05, annealing_num_steps=50_000)
    module.step(50_001)  # at its end
    start = time.perf_counter()
    step(module, frames)
    return 1e6 * (time.perf_counter() - start) / frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torchrl = per_frame_us(lambda m, n: m.step(n), args.frames)
    ours = per_frame_us(advance_schedule, args.frames)
    row = {"frames": args.frames, "threads": args.threads, "torchrl_step_us_per_frame": torchrl,
           "advance_schedule_us_per_frame": ours, "ratio": torchrl / max(ours, 1e-12), "machine": machine()}
    print(f"after the schedule's end: TorchRL step {torchrl:.2f} us/frame, advance_schedule {ours:.4f} us/frame "
          f"({row['ratio']:.0f}x)")
    save("exploration_schedule", row)


if __name__ == "__main__":
    main()
