"""Fitting a built algorithm to a fixed data set (the QMIX paper's matrix-game protocol: uniform data, no collection).

>>> import marl_trl, torch
>>> env = marl_trl.make_env("two_step", num_envs=64, seed=0)
>>> parts = marl_trl.build("qmix", env, eps_init=1.0, eps_end=1.0, hidden_sizes=(16,), batch_size=32,
...                        buffer_size=128, mixing_embed_dim=4)
>>> data = uniform_data(parts, env, steps=2)
>>> data.shape
torch.Size([128])
>>> fit_offline(parts, data, updates=5) > 0
True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase

from ..algorithms import AlgorithmParts, make_optimizer, sum_losses

__all__ = ["fit_offline", "uniform_data"]


@torch.no_grad()
def uniform_data(parts: AlgorithmParts, env: EnvBase, steps: int) -> TensorDictBase:
    """``steps`` steps of ``parts.exploration_policy`` on every row of ``env``, processed and flattened for storage
    (with ``eps_init = eps_end = 1`` the actions are uniform, as in the QMIX paper's two-step experiment)."""
    return parts.process_batch(env.rollout(steps, parts.exploration_policy, break_when_any_done=False)).reshape(-1)


def fit_offline(parts: AlgorithmParts, data: TensorDictBase, updates: int, *, lr_decay: bool = False) -> float:
    """Take ``updates`` optimiser steps of ``parts.loss`` on batches of ``parts.config.batch_size`` sampled from
    ``data`` (gradient clipping and target updates as in training); returns the last loss.

    ``lr_decay`` decays the learning rate linearly to 0 over the updates (so value estimates settle).
    """
    cfg = parts.config
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(max(cfg.buffer_size, data.numel())),
                                    batch_size=cfg.batch_size)
    buffer.extend(data)
    optimizer = make_optimizer(parts, cfg)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda i: 1.0 - i / updates if lr_decay else 1.0)
    params = list(parts.parameters())
    loss = torch.zeros(())
    for _ in range(updates):
        loss = sum_losses(parts.loss(buffer.sample()), parts.loss_keys)
        optimizer.zero_grad()
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optimizer.step()
        schedule.step()
        if parts.target_updater is not None:
            parts.target_updater.step()
    return float(loss.detach())
