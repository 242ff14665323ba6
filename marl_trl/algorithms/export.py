"""Policy files: the greedy policy of a run alone, small enough to keep, ship or load for play.

A policy file is a dict of tensors and plain values (no pickled objects, loaded with ``torch.load(weights_only=True)``)
tagged with :data:`POLICY_FORMAT` and :data:`POLICY_VERSION`. It holds the greedy policy's weights and what rebuilds
it for an env of the same layout: the algorithm's name, its config as a checkpoint stores it
(:func:`marl_trl.checkpoint.config_dict`), the env's layout (:func:`marl_trl.checkpoint.env_signature`) and, for a
registered env, its name and arguments. It holds no replay buffer, optimiser, critic or target network: it cannot be
resumed, only played (:func:`load_policy`). A full checkpoint (:mod:`marl_trl.checkpoint`) is what a run resumes from.

A group of a per-group plan held to a checkpoint (``{group: "run/checkpoint.pt"}``) is rebuilt from that file, which
must still exist (its weights are then the stored ones); a group held to a policy object cannot be rebuilt, so such a
policy is refused when it is saved.

>>> import marl_trl, tempfile, os
>>> env = marl_trl.make_env("navigation", num_envs=2, seed=0)
>>> parts = marl_trl.build("vdn", env, hidden_sizes=(8,))
>>> path = save_policy(os.path.join(tempfile.mkdtemp(), "policy.pt"), "vdn", parts.config, parts.policy, env)
>>> policy = load_policy(path, marl_trl.make_env("navigation", num_envs=4, seed=1))
>>> policy(marl_trl.make_env("navigation", num_envs=4).reset())["agents", "action"].shape
torch.Size([4, 3])
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..checkpoint import (
    CHECKPOINT_FILE,
    FORMAT,
    POLICY_PLACEHOLDER,
    atomic_file,
    config_dict,
    env_signature,
    load_checkpoint,
    run_checkpoint,
)
from ..environments import make_env
from .registry import build, config_from_checkpoint, get_spec, policy_from_checkpoint

__all__ = ["CHECKPOINT_FILE", "POLICY_FORMAT", "POLICY_VERSION", "export_checkpoint", "load_policy", "policy_state",
           "save_policy"]

POLICY_FORMAT = "marl-trl-policy"
POLICY_VERSION = 1
#: the checkpoint's name in a run folder


def policy_state(algorithm: str, config: Any, policy: TensorDictModuleBase, env: EnvBase | dict,
                 env_name: str | None = None, env_kwargs: dict | None = None) -> dict:
    """The content of a policy file: ``policy``'s weights (on the CPU) and what rebuilds it.

    Args:
        algorithm: the registry name of the algorithm that built ``policy``.
        config: its config (a config object, or the dict a checkpoint stores).
        policy: the greedy policy (``AlgorithmParts.policy``, ``TrainResult.policy``).
        env: the env it was trained on, or that env's :func:`~marl_trl.checkpoint.env_signature`.
        env_name: the registered env's name, else ``None``.
        env_kwargs: the registered env's arguments.
    """
    spec = get_spec(algorithm)
    stored = dict(config) if isinstance(config, dict) else config_dict(config)
    held = [g for g, a in (stored.get("group_algorithms") or {}).items() if a == POLICY_PLACEHOLDER]
    if held:
        raise ValueError(f"the policy of this run holds group(s) {held} to policy objects, which a policy file does "
                         f"not store, so it could not be rebuilt; keep the full checkpoint instead, or save the "
                         f"learning group's module with torch.save.")
    if not isinstance(policy, TensorDictModuleBase):
        raise TypeError(f"policy must be a TorchRL policy module (TensorDictModuleBase), got {type(policy).__name__}.")
    return {
        "algorithm": spec.name,
        "config": stored,
        "env_signature": dict(env) if isinstance(env, dict) else env_signature(env),
        "env_name": env_name,
        "env_kwargs": dict(env_kwargs or {}),
        "policy": {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()},
    }


def save_policy(path: str | os.PathLike, algorithm: str, config: Any, policy: TensorDictModuleBase,
                env: EnvBase | dict, env_name: str | None = None, env_kwargs: dict | None = None) -> Path:
    """Write the policy file of ``policy`` (:func:`policy_state`) to ``path`` atomically; returns the path."""
    path = Path(path)
    state = policy_state(algorithm, config, policy, env, env_name, env_kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        torch.save({"format": POLICY_FORMAT, "version": POLICY_VERSION, **state}, tmp)
    return path


def _read(path: Path) -> dict:
    """A policy file or a checkpoint, as loaded by ``torch.load(weights_only=True)``; a ``ValueError`` otherwise."""
    if not path.is_file():
        raise ValueError(f"{path} does not exist (expected a policy file written by TrainResult.save_policy or "
                         f"'marl-trl export', or a checkpoint written by marl_trl.train).")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ValueError(f"{path} is truncated or corrupt and cannot be read "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]}).") from None
    tag = data.get("format") if isinstance(data, dict) else None
    if tag not in (POLICY_FORMAT, FORMAT):
        raise ValueError(f"{path} is neither a marl-trl policy file ('{POLICY_FORMAT}') nor a checkpoint "
                         f"('{FORMAT}'): its format tag is {tag!r}; give a file written by TrainResult.save_policy, "
                         f"'marl-trl export' or marl_trl.train.")
    return data


def load_policy(path: str | os.PathLike, env: EnvBase) -> TensorDictModuleBase:
    """The greedy policy of a policy file (:func:`save_policy`, ``TrainResult.save_policy``, ``marl-trl export``) or
    of a full checkpoint (then :func:`~marl_trl.algorithms.registry.policy_from_checkpoint`), or of the run folder
    that holds one (as :func:`marl_trl.render` takes it), rebuilt for ``env``, an env of the layout it was trained on
    (another layout is a ``ValueError``).

    The policy is the same module ``train`` returned: use it as ``env.rollout(n, policy)`` (a recurrent one on
    ``marl_trl.recurrent_env(env, policy)``) or ``marl_trl.evaluate(policy, env)``.
    """
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a TorchRL EnvBase of the layout the policy was trained on (e.g. "
                        f"marl_trl.make_env(name)), got {type(env).__name__}.")
    path = run_checkpoint(path)
    data = _read(path)
    if data["format"] == FORMAT:
        return policy_from_checkpoint(path, env)[0]
    if data.get("version") != POLICY_VERSION:
        raise ValueError(f"policy file {path} has format version {data.get('version')}; this marl-trl reads "
                         f"{POLICY_VERSION}.")
    missing = [k for k in ("algorithm", "config", "env_signature", "policy") if k not in data]
    if missing:
        raise ValueError(f"policy file {path} lacks the entries {missing}.")
    sig = env_signature(env)
    if sig != data["env_signature"]:
        env_name, kwargs = data.get("env_name"), data.get("env_kwargs") or {}
        like = (f", e.g. marl_trl.make_env({env_name!r}" + "".join(f", {k}={v!r}" for k, v in kwargs.items()) + ")"
                if env_name else "")
        raise ValueError(f"policy file {path} was trained on an env with layout {data['env_signature']}, but this "
                         f"env has {sig} ({{group: [n_agents, obs_dim, action spec]}}); pass an env of the same "
                         f"layout{like}.")
    name = data["algorithm"]
    policy = build(name, env, config_from_checkpoint(name, data["config"])).policy
    want, got = policy.state_dict(), data["policy"]
    missing, unexpected = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    shapes = [k for k in want if k in got and want[k].shape != got[k].shape]
    if missing or unexpected or shapes:
        raise ValueError(f"policy file {path}: the stored weights of {name!r} do not fit the policy its config builds "
                         f"now (written by another marl-trl version?): missing {missing[:3]}, unexpected "
                         f"{unexpected[:3]}, other shapes {shapes[:3]}.")
    policy.load_state_dict(got)
    return policy


def export_checkpoint(source: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the policy file of a run's checkpoint (``source``: the checkpoint, or a run folder holding
    ``checkpoint.pt``) to ``out``; what ``marl-trl export`` runs. The checkpoint must be of a registered env (the
    policy is rebuilt on it); for a run on a given env, use ``TrainResult.save_policy`` or :func:`save_policy` with
    that env."""
    path = run_checkpoint(source)
    ckpt = load_checkpoint(path)
    env_name, env_kwargs = ckpt["env_name"], ckpt["env_kwargs"]
    if env_name is None:
        raise ValueError(f"checkpoint {path} is of a run on a given env (not a registered one), which the export "
                         f"cannot rebuild; in Python, marl_trl.algorithms.export.save_policy(out, algorithm, config, "
                         f"policy, env) with policy, parts = policy_from_checkpoint({str(path)!r}, env).")
    policy, parts = policy_from_checkpoint(ckpt, make_env(env_name, num_envs=1, **env_kwargs), path=path)
    return save_policy(out, parts.name, parts.config, policy, ckpt["env_signature"], env_name, env_kwargs)
