"""Checkpoints: the file format and the run state.

A checkpoint is a dict of tensors and plain Python values (no pickled objects), tagged with :data:`FORMAT` and
:data:`VERSION`, written atomically and loaded with ``torch.load(weights_only=True)``; a bad file is a
``ValueError`` that says what is wrong. It holds the algorithm name and config, the env's name, arguments and layout
(:func:`env_signature`), the loss modules' state (networks and target networks), the optimiser, the exploration
schedule, counters, the history, the RNG states (torch's, and the env's through its ``rng_state`` /
``set_rng_state`` methods where it has them), for off-policy algorithms the replay buffer's storage and, for a run
with ``keep_best``, the policy of its best periodic evaluation (what :func:`marl_trl.evaluate` of the checkpoint
plays; ``resume`` continues from the last networks).

What a run carries between iterations, and writes into and restores from a checkpoint, is
:class:`marl_trl.trainer.state.RunState`. Nothing here builds algorithms (that is :mod:`marl_trl.algorithms.registry`,
which reads checkpoints through this module).
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from .environments import group_map

__all__ = ["CHECKPOINT_FILE", "FORMAT", "POLICY_PLACEHOLDER", "VERSION", "checkpointable_plan", "config_dict",
           "env_signature", "load_checkpoint", "load_losses", "run_checkpoint", "save_checkpoint"]

FORMAT = "marl-trl-checkpoint"
#: a run folder's checkpoint
CHECKPOINT_FILE = "checkpoint.pt"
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
    with atomic_file(path) as tmp:
        torch.save({"format": FORMAT, "version": VERSION, **state}, tmp)
    return path


@contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path of this process beside ``path`` for the block to write; renamed onto ``path`` when the block
    ends without an error and removed when it raises, so a reader (or another writer) never sees half a file at
    ``path`` and a failed write leaves nothing behind.

    >>> import tempfile
    >>> target = Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_file(target) as tmp:
    ...     _ = tmp.write_text("whole")
    >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
    ('whole', ['out.txt'])
    """
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def run_checkpoint(path: str | os.PathLike) -> Path:
    """``path`` itself, or for a run folder the ``checkpoint.pt`` it holds (a ``ValueError`` if it holds none)."""
    path = Path(path)
    if path.is_dir():
        if not (path / CHECKPOINT_FILE).is_file():
            raise ValueError(f"run folder {path} holds no {CHECKPOINT_FILE}; give a checkpoint's (or policy file's) "
                             f"path, or the folder of a run trained with a log_dir.")
        return path / CHECKPOINT_FILE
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
