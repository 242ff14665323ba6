"""What a training run carries from one iteration to the next (:class:`RunState`), and the two directions between
it and a checkpoint (:meth:`RunState.state_dict`, :meth:`RunState.restore`); the file format itself is
:mod:`marl_trl.checkpoint`."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase
from torchrl.envs.batched_envs import BatchedEnvBase

from ..checkpoint import config_dict, env_signature, load_losses, save_checkpoint
from ..environments import innermost
from ..selection import BestPolicy

__all__ = ["RunState"]


def _env_method(env: EnvBase, name: str):
    """``env.<name>`` where the env has it, else ``None``. A ``SerialEnv``/``ParallelEnv`` forwards attribute lookups
    to its workers (one result each, and only while started), so its workers' generators are not checkpointed."""
    if isinstance(innermost(env), BatchedEnvBase):
        return None
    return getattr(env, name, None)


@dataclasses.dataclass
class RunState:
    """A training run between two iterations: what it trains, on what, and how far it got.

    Attributes:
        algorithm: the registry name.
        config: the validated config.
        parts: the ``AlgorithmParts`` (losses, policies, exploration, target updater).
        optimizer: the optimiser over ``parts``.
        env: the training env (its layout and, through ``rng_state``/``set_rng_state``, its generator).
        env_name: the registered env name, or ``None`` for a given ``EnvBase``.
        env_kwargs: the registered env's arguments.
        seed: the run's seed.
        num_envs: the training env's batch size.
        buffer: the replay buffer (off-policy), else ``None``.
        frames: env frames collected so far.
        iteration: iterations done so far.
        history: one record per iteration.
        max_episode_steps: the episode cap the run was given (``None``: the env's own limit).
        best: the policy of the best periodic evaluation (:class:`~marl_trl.selection.BestPolicy`) of a run with
            ``keep_best``, else ``None``.
        save_replay: whether :meth:`state_dict` holds the replay buffer (``RunConfig.save_replay``).
    """

    algorithm: str
    config: Any
    parts: Any
    optimizer: torch.optim.Optimizer
    env: EnvBase
    env_name: str | None
    env_kwargs: dict
    seed: int
    num_envs: int
    buffer: Any | None = None
    frames: int = 0
    iteration: int = 0
    history: list = dataclasses.field(default_factory=list)
    max_episode_steps: int | None = None
    best: BestPolicy | None = None
    save_replay: bool = True

    def state_dict(self) -> dict:
        """The checkpoint of this run (plain values and tensors only)."""
        parts = self.parts
        rng_state = _env_method(self.env, "rng_state")
        state = {
            "algorithm": self.algorithm,
            "config": config_dict(self.config),
            "env_name": self.env_name,
            "env_kwargs": dict(self.env_kwargs),
            "env_signature": env_signature(self.env),
            "seed": self.seed,
            "num_envs": self.num_envs,
            "max_episode_steps": self.max_episode_steps,
            "frames": self.frames,
            "iteration": self.iteration,
            "history": self.history,
            "losses": {g: loss.state_dict() for g, loss in parts.losses().items()},
            "optimizer": self.optimizer.state_dict(),
            "exploration": parts.exploration_module.state_dict() if parts.exploration_module is not None else {},
            "target_counter": getattr(parts.target_updater, "counter", None),
            "torch_rng": torch.get_rng_state(),
            "env_rng": rng_state() if callable(rng_state) else None,
            "best": self.best.state_dict() if self.best is not None else None,
            "save_replay": self.save_replay,
        }
        if self.save_replay and self.buffer is not None and len(self.buffer):
            state["buffer"] = self.buffer.state_dict()
        return state

    def save(self, path: str | os.PathLike) -> Path:
        return save_checkpoint(path, self.state_dict())

    def restore(self, ckpt: dict, path="checkpoint") -> list[str]:
        """Continue from ``ckpt``: counters, history, networks, optimiser, schedules, RNGs, replay buffer; returns
        what the user is told once (a checkpoint written with ``save_replay=False``: the buffer starts empty)."""
        if env_signature(self.env) != ckpt["env_signature"]:
            raise ValueError(f"checkpoint {path} was trained on an env with layout {ckpt['env_signature']}, "
                             f"but this env has {env_signature(self.env)}.")
        self.frames, self.iteration, self.history = ckpt["frames"], ckpt["iteration"], list(ckpt["history"])
        parts = self.parts
        load_losses(parts, ckpt, path)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        if parts.exploration_module is not None and ckpt["exploration"]:
            parts.exploration_module.load_state_dict(ckpt["exploration"])
        if ckpt.get("target_counter") is not None and hasattr(parts.target_updater, "counter"):
            parts.target_updater.counter = ckpt["target_counter"]
        torch.set_rng_state(ckpt["torch_rng"])
        set_rng_state = _env_method(self.env, "set_rng_state")
        if ckpt.get("env_rng") is not None and callable(set_rng_state):
            set_rng_state(ckpt["env_rng"])
        notes = []
        if self.buffer is not None and "buffer" in ckpt:
            self.buffer.load_state_dict(ckpt["buffer"])
        elif self.buffer is not None and ckpt.get("save_replay") is False:
            notes.append(f"checkpoint {path} holds no replay buffer (written with save_replay=False): the replay "
                         f"buffer starts empty, and refills from the frames collected from now on")
        if self.best is not None and ckpt.get("best") is not None:  # a run that keeps its best goes on doing so
            self.best = BestPolicy.from_state_dict(ckpt["best"])
        return notes
