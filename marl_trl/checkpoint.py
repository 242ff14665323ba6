"""Checkpoints: the file format and the run state.

A checkpoint is a dict of tensors and plain Python values (no pickled objects), tagged with :data:`FORMAT` and
:data:`VERSION`, written atomically and loaded with ``torch.load(weights_only=True)``; a bad file is a
``ValueError`` that says what is wrong. It holds the algorithm name and config, the env's name, arguments and layout
(:func:`env_signature`), the loss modules' state (networks and target networks), the optimiser, the exploration
schedule, counters, the history, the RNG states (torch's, and the env's through its ``rng_state`` /
``set_rng_state`` methods where it has them), for off-policy algorithms the replay buffer's storage and, for a run
with ``keep_best``, the policy of its best periodic evaluation (what :func:`marl_trl.evaluate` of the checkpoint
plays; ``resume`` continues from the last networks).

:class:`RunState` is what a run carries from one iteration to the next; :meth:`RunState.state_dict` and
:meth:`RunState.restore` are the two directions between it and a checkpoint. Nothing here builds algorithms (that
is :mod:`marl_trl.algorithms.registry`, which reads checkpoints through this module).
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.batched_envs import BatchedEnvBase

from .environments import group_map, innermost
from .selection import BestPolicy

__all__ = ["FORMAT", "POLICY_PLACEHOLDER", "VERSION", "RunState", "checkpointable_plan", "config_dict", "env_signature",
           "load_checkpoint", "load_losses", "save_checkpoint"]

FORMAT = "marl-trl-checkpoint"
VERSION = 1
REQUIRED = ("algorithm", "config", "env_name", "env_kwargs", "env_signature", "frames", "iteration", "history",
            "losses", "optimizer")


def env_signature(env: EnvBase) -> dict:
    """The env layout a checkpoint depends on: ``{group: [n_agents, obs_dim, action spec]}`` plus the state size.

    >>> import marl_trl
    >>> env_signature(marl_trl.make_env("navigation"))
    {'agents': [3, 8, 'Categorical(5)'], 'state': 12}
    """
    sig: dict = {}
    obs_spec, act_spec = env.full_observation_spec_unbatched, env.full_action_spec_unbatched
    for g, agents in group_map(env).items():
        a = act_spec[g, "action"]
        kind = f"{type(a).__name__}({a.space.n})" if hasattr(a.space, "n") else f"{type(a).__name__}{list(a.shape[1:])}"
        sig[g] = [len(agents), int(obs_spec[g, "observation"].shape[-1]), kind]
    if "state" in obs_spec.keys():
        sig["state"] = int(obs_spec["state"].shape[-1])
    return sig


def save_checkpoint(path: str | os.PathLike, state: dict) -> Path:
    """Write ``state`` to ``path`` atomically (a temporary file, then a rename), so a kill never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "version": VERSION, **state}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint with ``weights_only=True``; raise a ``ValueError`` naming the problem for a bad file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist (expected a file written by marl_trl.train).")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ValueError(f"checkpoint {path} is truncated or corrupt and cannot be read "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]}).") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a marl-trl checkpoint (no '{FORMAT}' tag).")
    if data.get("version") != VERSION:
        raise ValueError(f"checkpoint {path} has format version {data.get('version')}; this marl-trl reads {VERSION}.")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ValueError(f"checkpoint {path} lacks the entries {missing}.")
    return data


def config_dict(cfg) -> dict:
    """The config as plain values for a checkpoint; policy modules in a per-group plan become a placeholder."""
    out = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    if out.get("group_algorithms"):
        out["group_algorithms"] = checkpointable_plan(out["group_algorithms"])
    return out


#: what a checkpoint's config stores for a group held to a policy object (modules are not checkpointed).
POLICY_PLACEHOLDER = "<policy object>"


def checkpointable_plan(plan) -> dict[str, str]:
    """A per-group plan with policy modules replaced by :data:`POLICY_PLACEHOLDER` (what a checkpoint stores)."""
    return {g: POLICY_PLACEHOLDER if isinstance(a, TensorDictModuleBase) else a for g, a in plan.items()}


def load_losses(parts, ckpt: dict, path="checkpoint") -> None:
    """Load every loss's networks of ``parts`` (an ``AlgorithmParts``) from ``ckpt``; a checkpoint whose networks
    do not fit the rebuilt ones is a ``ValueError``.

    The key sets and shapes are compared first: a TorchRL ``LossModule`` reports "all keys matched" for a state dict
    of differently named parameters and keeps its own.
    """
    for g, loss in parts.losses().items():
        want, got = loss.state_dict(), ckpt["losses"].get(g)
        problem = None
        if got is None:
            problem = f"it has no networks for group {g!r} (it has {sorted(ckpt['losses'])})"
        else:
            missing, unexpected = sorted(set(want) - set(got)), sorted(set(got) - set(want))
            shapes = [k for k in want if k in got and getattr(want[k], "shape", None) != getattr(got[k], "shape", None)]
            if missing or unexpected or shapes:
                problem = f"missing {missing[:3]}, unexpected {unexpected[:3]}, other shapes {shapes[:3]}"
        if problem is None:
            try:
                loss.load_state_dict(got)
            except (KeyError, RuntimeError) as exc:
                problem = str(exc).splitlines()[0][:300]
        if problem is not None:
            raise ValueError(f"checkpoint {path}: the stored networks of {ckpt['algorithm']!r} (group {g!r}) do not "
                             f"fit the ones its config builds now (written by another marl-trl version or config?): "
                             f"{problem}.")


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
        }
        if self.buffer is not None and len(self.buffer):
            state["buffer"] = self.buffer.state_dict()
        return state

    def save(self, path: str | os.PathLike) -> Path:
        return save_checkpoint(path, self.state_dict())

    def restore(self, ckpt: dict, path="checkpoint") -> None:
        """Continue from ``ckpt``: counters, history, networks, optimiser, schedules, RNGs, replay buffer."""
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
        if self.buffer is not None and "buffer" in ckpt:
            self.buffer.load_state_dict(ckpt["buffer"])
        if self.best is not None and ckpt.get("best") is not None:  # a run that keeps its best goes on doing so
            self.best = BestPolicy.from_state_dict(ckpt["best"])
