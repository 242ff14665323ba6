"""QMIX on navigation in a hand-written TorchRL loop, from marl-trl's public pieces.

    python examples/custom_loop.py --iterations 200

`marl_trl.algorithms.build` returns plain TorchRL objects (a QMixerLoss, the greedy and exploring policies, the target
updater); everything else here is stock TorchRL: Collector, TensorDictReplayBuffer, the optimiser loop.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

import marl_trl
from marl_trl.algorithms import make_optimizer


def probe_loss(parts, data) -> float:
    with torch.no_grad():
        return parts.loss(data.clone())["loss"].item()


def main(iterations: int = 100, num_envs: int = 32, seed: int = 0) -> dict:
    """Train; return ``marl_trl.evaluate``'s dict of the greedy policy, with ``probe_loss``: the loss on the first
    collected batch before and after training (the updates fit the data they learn from, so it falls)."""
    torch.manual_seed(seed)
    env = marl_trl.make_env("navigation", num_envs=num_envs, seed=seed)
    parts = marl_trl.algorithms.build("qmix", env, frames_per_batch=num_envs * 25, eps_anneal_frames=20_000)
    cfg = parts.config
    collector = Collector(env, parts.exploration_policy, frames_per_batch=cfg.frames_per_batch,
                          total_frames=iterations * cfg.frames_per_batch, auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
    optimizer = make_optimizer(parts)
    probe = None
    for i, batch in enumerate(collector):
        data = parts.process_batch(batch).reshape(-1)  # adds the team reward QMixerLoss reads
        if probe is None:
            probe, probe_before = data.clone(), probe_loss(parts, data)
        buffer.extend(data)
        for _ in range(4):
            loss = parts.loss(buffer.sample())["loss"]
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(parts.loss.parameters(), cfg.max_grad_norm)
            optimizer.step()
            parts.target_updater.step()
        parts.exploration_module.step(batch.numel())
        if i % 20 == 0:
            print(f"iter {i:4d}  loss {loss.item():8.3f}  eps {float(parts.exploration_module.eps):.2f}")
    collector.shutdown()
    result = marl_trl.evaluate(parts.policy, env="navigation", episodes=100)
    result["probe_loss"] = (probe_before, probe_loss(parts, probe))
    print(f"greedy return {result['mean']:.2f}, normalized score {result['normalized_score']:.3f}, "
          f"loss on the first batch {result['probe_loss'][0]:.3f} -> {result['probe_loss'][1]:.3f}")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.num_envs, args.seed)
