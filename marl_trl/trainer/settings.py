"""What a ``marl_trl.train`` call runs, decided before anything is built: the algorithm and its per-group plan,
the shipped preset (``presets.toml``) that applies, the validated config, the env and its arguments, the budget,
and what a resumed run keeps from its checkpoint.

>>> r = resolve_run("mappo", "navigation", {"observe_agents": True}, total_frames=None, seed=0, num_envs=None)
>>> r.preset.name, r.total_frames, r.num_envs, r.config.lr
('mappo-navigation-observe_agents', 1200000, 96, 0.003)
>>> resolve_run("mappo", "navigation", {}, total_frames=5000, seed=0, num_envs=None, preset=None).total_frames
6400
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torchrl.envs import EnvBase

from ..algorithms import default_config, get_spec, resolve_algorithm, resolve_preset
from ..algorithms.groups import checkpointable_plan
from ..algorithms.registry import merge_plan
from ..checkpoint import load_checkpoint
from ..environments import list_envs, make_env
from ..presets import Preset

__all__ = ["DEFAULT_NUM_ENVS", "DEFAULT_TOTAL_FRAMES", "ResolvedRun", "check_count", "resolve_env", "resolve_run"]

#: the budget and batch of a run without a preset
DEFAULT_TOTAL_FRAMES, DEFAULT_NUM_ENVS = 300_000, 64


def check_count(arg: str, value) -> int:
    """``value`` when it is an int >= 1, else a ``ValueError`` naming ``arg``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{arg} must be an int >= 1, got {value!r}.")
    return value


@dataclasses.dataclass
class ResolvedRun:
    """The settings of one run: see :func:`resolve_run`."""

    name: str
    plan: dict
    config: Any
    env: Any
    env_kwargs: dict
    seed: int
    num_envs: int
    total_frames: int
    requested_frames: int
    preset: Preset | None
    checkpoint: dict | None
    max_episode_steps: int | None
    log_dir: Any
    eval_every: int | None = None
    keep_best: bool = False

    def messages(self) -> list[str]:
        """What the user is told once, before training: the preset used, the budget's rounding."""
        out = []
        if self.preset is not None and self.checkpoint is not None:
            out.append(f"preset {self.preset.name}: its budget only (a resumed run keeps its checkpoint's config)")
        elif self.preset is not None:
            res = self.preset.result
            out.append(f"preset {self.preset.name}: {res.get('figure', 'no figure yet')} ({res.get('protocol', '')})"
                       f"; preset=None for the generic defaults")
        if self.requested_frames != self.total_frames:  # said once, rather than TorchRL's divisibility warning
            out.append(f"total_frames {self.requested_frames:,} rounded up to {self.total_frames:,}: whole batches "
                       f"of frames_per_batch={self.config.frames_per_batch:,}")
        return out


def resolve_run(algorithm: str | Mapping, env, env_kwargs: dict | None, *, total_frames: int | None, seed: int,
                num_envs: int | None, resume: str | os.PathLike | None = None, preset: str | None = "auto",
                max_episode_steps: int | None = None, log_dir=None, overrides: dict | None = None,
                eval_every: int | None = None, keep_best: bool | None = None) -> ResolvedRun:
    """Everything ``train`` decides before building: explicit arguments first, then the preset of (algorithm, env
    name, env arguments) where one applies, then the generic defaults; a resumed run takes its config, env, seed
    and batch from the checkpoint (and only its budget and evaluation schedule from a preset; it keeps its best
    policy if its checkpoint holds one)."""
    overrides = dict(overrides or {})
    name, plan = resolve_algorithm(algorithm)
    ckpt = load_checkpoint(resume) if resume is not None else None
    env_kwargs = dict(env_kwargs or {})
    if plan and preset not in ("auto", None):
        raise ValueError(f"presets are for one algorithm on every group; drop preset={preset!r} for a per-group plan.")
    if ckpt is not None:
        cfg, env, env_kwargs, seed, num_envs = _resumed_settings(ckpt, resume, name, plan, env, env_kwargs, overrides)
        max_episode_steps = max_episode_steps or ckpt.get("max_episode_steps")
        log_dir = log_dir if log_dir is not None else str(Path(resume).parent)
    env = "navigation" if env is None else env
    # a resumed run: its budget only, from the preset its checkpointed config matches
    chosen = None if plan else resolve_preset(name, env, env_kwargs, preset,
                                              overrides if ckpt is None else dataclasses.asdict(cfg))
    if ckpt is None:
        cfg = default_config(name, **merge_plan(overrides, plan)) if plan else default_config(
            name, env=env, env_kwargs=env_kwargs, preset=chosen.name if chosen else None, **overrides)
    settings = chosen.run_settings() if chosen is not None else {}
    total_frames = check_count("total_frames", settings.get("total_frames", DEFAULT_TOTAL_FRAMES)
                               if total_frames is None else total_frames)
    num_envs = check_count("num_envs", settings.get("num_envs", DEFAULT_NUM_ENVS) if num_envs is None else num_envs)
    rounded = math.ceil(total_frames / cfg.frames_per_batch) * cfg.frames_per_batch
    eval_every = settings.get("eval_every") if eval_every is None else check_count("eval_every", eval_every)
    if keep_best is None:
        keep_best = ckpt.get("best") is not None if ckpt is not None else settings.get("keep_best", False)
    if not isinstance(keep_best, bool):
        raise TypeError(f"keep_best must be a bool (or None: the preset's), got {keep_best!r}.")
    return ResolvedRun(name, plan, cfg, env, env_kwargs, seed, num_envs, rounded, total_frames, chosen, ckpt,
                       max_episode_steps, log_dir, eval_every, keep_best)


def _resumed_settings(ckpt: dict, resume, name: str, plan: dict, env, env_kwargs: dict, overrides: dict):
    """``(config, env, env_kwargs, seed, num_envs)`` of a resumed run, refusing what contradicts the checkpoint."""
    if ckpt["algorithm"] != name:
        raise ValueError(f"checkpoint {resume} was written by algorithm {ckpt['algorithm']!r}, not {name!r}; "
                         f"resume it with marl_trl.train({ckpt['algorithm']!r}, resume=...).")
    if overrides:
        raise ValueError(f"a resumed run keeps its config; drop the overrides {sorted(overrides)}.")
    stored = ckpt["config"].get("group_algorithms")
    if plan and checkpointable_plan(plan) != stored:
        raise ValueError(f"checkpoint {resume} was trained with the per-group plan {stored}, not "
                         f"{checkpointable_plan(plan)}.")
    cfg = get_spec(name).config_cls(**{**ckpt["config"], **({"group_algorithms": plan} if plan else {})})
    if ckpt["env_name"] is not None and (env is None or isinstance(env, str)):
        if env is not None and env != ckpt["env_name"]:
            raise ValueError(f"checkpoint {resume} is for env {ckpt['env_name']!r}, not {env!r}.")
        env, env_kwargs = ckpt["env_name"], {**ckpt["env_kwargs"], **env_kwargs}
    return cfg, env, env_kwargs, ckpt["seed"], ckpt["num_envs"]


def resolve_env(env, num_envs: int, seed: int, env_kwargs: dict) -> tuple[EnvBase, str | None]:
    """``(training env, registered name or None)``; a given env is seeded here, a registered one at construction."""
    if isinstance(env, str):
        return make_env(env, num_envs=num_envs, seed=seed, **env_kwargs), env
    if env_kwargs:
        raise ValueError("env_kwargs only apply to a registered env name; configure an EnvBase before passing it.")
    if not isinstance(env, EnvBase) and callable(env):
        env = env()
        if not isinstance(env, EnvBase):
            raise TypeError(f"env factory must return a TorchRL EnvBase, got {type(env).__name__}.")
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a registered name ({list_envs()}), a TorchRL EnvBase or a factory of one; "
                        f"got {type(env).__name__}.")
    env.set_seed(seed)
    return env, None
