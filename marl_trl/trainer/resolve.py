"""What a ``marl_trl.train`` call runs, decided before anything is built: the algorithm and its per-group plan,
the shipped preset (``presets.toml``) that applies, the validated config, the env and its arguments, the budget,
what a resumed run keeps from its checkpoint, and what a replayed run takes from its ``config.json``
(:func:`resolve_run` → :class:`ResolvedRun`).

>>> r = resolve_run("mappo", "navigation", RunConfig(env_kwargs={"observe_agents": True}))
>>> r.preset.name, r.settings.total_frames, r.settings.num_envs, r.config.lr
('mappo-navigation-observe_agents', 1200000, 96, 0.003)
>>> resolve_run("mappo", "navigation", RunConfig(total_frames=5000, preset=None)).settings.total_frames
6400
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torchrl.envs import EnvBase

from ..algorithms import default_config, get_spec, resolve_algorithm, resolve_preset
from ..algorithms.groups import checkpointable_plan
from ..algorithms.registry import _check_overrides, config_from_checkpoint, merge_plan
from ..checkpoint import load_checkpoint
from ..environments import list_envs, make_env
from ..presets import Preset
from .runfolder import default_run_dir, read_run_config
from .settings import DEFAULT_NUM_ENVS, DEFAULT_TOTAL_FRAMES, RunConfig, check_count

__all__ = ["ResolvedRun", "replay_settings", "resolve_env", "resolve_run"]


@dataclasses.dataclass
class ResolvedRun:
    """What one ``train`` call runs (:func:`resolve_run`).

    Attributes:
        name: the algorithm's registry name.
        plan: its per-group plan (``{}`` for one algorithm on every group).
        config: the validated algorithm config.
        env: the env argument (a registered name, an ``EnvBase`` or a factory).
        settings: the run settings with every ``None`` the preset or default fills resolved: ``seed``,
            ``num_envs``, ``total_frames`` (rounded up to whole batches), ``env_kwargs``, ``max_episode_steps``,
            ``log_dir``, ``eval_every``, ``keep_best`` are the run's own.
        requested_frames: the ``total_frames`` asked for, before rounding.
        preset: the preset applied, else ``None``.
        checkpoint: the loaded checkpoint of a resumed run, else ``None``.
    """

    name: str
    plan: dict
    config: Any
    env: Any
    settings: RunConfig
    requested_frames: int
    preset: Preset | None = None
    checkpoint: dict | None = None

    overrides: dict = dataclasses.field(default_factory=dict)  # the config fields the caller set
    rounded_batch: tuple[int, int] | None = None  # (asked, used) frames_per_batch, rounded to whole env steps
    new_log_dir: bool = False  # settings.log_dir is the default name, to be claimed (runfolder.claim_run_dir)

    def messages(self) -> list[str]:
        """What the user is told once, before training: the preset applied and what the caller set over it (its
        measured figure: ``marl-trl presets``), the budget's rounding."""
        out = []
        given = f"; you set {sorted(self.overrides)}" if self.overrides else ""
        if self.preset is not None and self.checkpoint is not None:
            out.append(f"preset {self.preset.name}: its budget only (a resumed run keeps its checkpoint's config)")
        elif self.preset is not None:
            out.append(f"{self.name}: preset {self.preset.name}{given} (marl-trl presets shows its measured figure; "
                       f"preset=None for the generic defaults)")
        elif self.checkpoint is None:
            out.append(f"{self.name}: no preset, the generic defaults{given}")
        if self.rounded_batch is not None:  # said once, rather than TorchRL's divisibility warning every run
            out.append(f"frames_per_batch {self.rounded_batch[0]:,} rounded up to {self.rounded_batch[1]:,}: whole "
                       f"steps of num_envs={self.settings.num_envs}")
        if self.requested_frames != self.settings.total_frames:  # said once, rather than TorchRL's warning
            out.append(f"total_frames {self.requested_frames:,} rounded up to {self.settings.total_frames:,}: whole "
                       f"batches of frames_per_batch={self.config.frames_per_batch:,}")
        return out


def resolve_run(algorithm: str | Mapping, env, run: RunConfig | None = None, overrides: dict | None = None,
                config: Any | None = None) -> ResolvedRun:
    """Everything ``train`` decides before building: explicit settings first, then the preset of (algorithm, env
    name, env arguments) where one applies, then the generic defaults; a resumed run takes its config, env, seed
    and batch from the checkpoint (and only its budget and evaluation schedule from a preset; it keeps its best
    policy if its checkpoint holds one). A given algorithm ``config`` is trained as it is (with ``overrides``): no
    preset applies to it."""
    run = run or RunConfig()
    overrides = dict(overrides or {})
    name, plan = resolve_algorithm(algorithm)
    ckpt = load_checkpoint(run.resume) if run.resume is not None else None
    env_kwargs, seed, num_envs = dict(run.env_kwargs), run.seed, run.num_envs
    max_episode_steps, log_dir, preset = run.max_episode_steps, run.log_dir, run.preset
    if plan and preset not in ("auto", None):
        raise ValueError(f"presets are for one algorithm on every group; drop preset={preset!r} for a per-group plan.")
    if config is not None and (ckpt is not None or preset not in ("auto", None)):
        raise ValueError("config= gives the whole algorithm config: it cannot be combined with resume= (a resumed "
                         "run keeps its own) or a named preset.")
    if ckpt is not None:
        cfg, env, env_kwargs, seed, num_envs = _resumed_settings(ckpt, run.resume, name, plan, env, env_kwargs,
                                                                 overrides)
        max_episode_steps = max_episode_steps or ckpt.get("max_episode_steps")
        log_dir = log_dir if log_dir is not None else str(Path(run.resume).parent)
    env = "navigation" if env is None else env
    new_log_dir = log_dir is None
    if new_log_dir:
        log_dir = str(default_run_dir(name, env if isinstance(env, str) else type(env).__name__.lower(), seed))
    elif log_dir is False:
        log_dir = None
    chosen = None
    if config is None and not plan:  # a resumed run: its budget only, from the preset its config matches
        chosen = resolve_preset(name, env, env_kwargs, preset, overrides if ckpt is None else dataclasses.asdict(cfg))
    if config is not None:
        cfg = _given_config(name, config, plan, overrides)
    elif ckpt is None:
        cfg = default_config(name, **merge_plan(overrides, plan)) if plan else default_config(
            name, env=env, env_kwargs=env_kwargs, preset=chosen.name if chosen else None, **overrides)
    preset_settings = chosen.run_settings() if chosen is not None else {}
    total_frames = run.total_frames or preset_settings.get("total_frames", DEFAULT_TOTAL_FRAMES)
    num_envs = check_count("num_envs", num_envs or preset_settings.get("num_envs", DEFAULT_NUM_ENVS))
    rounded_batch = None
    if isinstance(env, str) and ckpt is None and cfg.frames_per_batch % num_envs:  # whole steps of the batch
        rounded_batch = (cfg.frames_per_batch, math.ceil(cfg.frames_per_batch / num_envs) * num_envs)
        cfg = dataclasses.replace(cfg, frames_per_batch=rounded_batch[1])
    keep_best = run.keep_best
    if keep_best is None:
        keep_best = ckpt.get("best") is not None if ckpt is not None else preset_settings.get("keep_best", False)
    settings = run.replace(
        seed=seed, num_envs=num_envs, env_kwargs=env_kwargs, max_episode_steps=max_episode_steps, log_dir=log_dir,
        total_frames=math.ceil(total_frames / cfg.frames_per_batch) * cfg.frames_per_batch, keep_best=keep_best,
        eval_every=run.eval_every or preset_settings.get("eval_every"))
    return ResolvedRun(name, plan, cfg, env, settings, total_frames, chosen, ckpt, overrides, rounded_batch,
                       new_log_dir)


def _given_config(name: str, config: Any, plan: dict, overrides: dict) -> Any:
    """A config given to ``train(config=...)``, with ``overrides`` (and a per-group plan) applied."""
    spec = get_spec(name)
    if not isinstance(config, spec.config_cls):
        raise TypeError(f"config for {name!r} must be a {spec.config_cls.__name__} (marl_trl.default_config({name!r}) "
                        f"makes one), got {type(config).__name__}.")
    overrides = merge_plan(overrides, plan) if plan else overrides
    _check_overrides(name, spec.config_cls, overrides)
    return dataclasses.replace(config, **overrides) if overrides else config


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
    cfg = config_from_checkpoint(name, {**ckpt["config"], **({"group_algorithms": plan} if plan else {})})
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


def replay_settings(path, algorithm, env, run):
    """``(algorithm, env, config, run)`` of ``train(config=path)``: the run whose ``config.json`` is at ``path``, with
    what the call itself gives (``algorithm`` must be the file's; ``env`` may replace a given env, which a file does
    not hold; ``run`` replaces the file's settings). The settings are the file's resolved ones, so no preset applies
    again and the budget, batch and seeds are the same."""
    data = read_run_config(path)
    name = data["algorithm"]
    if algorithm is not None and resolve_algorithm(algorithm)[0] != name:
        raise ValueError(f"{path} is a run of {name!r}, not {algorithm!r}; drop the algorithm argument to replay it.")
    if env is None:
        if not data["registered_env"]:
            raise ValueError(f"{path} is a run on a given env ({data['env']}), which a config.json cannot hold; pass "
                             f"env= (an env like that one) to replay it.")
        env = data["env"]
    config = config_from_checkpoint(name, data["config"])
    if run is None:
        run = RunConfig(**{**data["run"], "preset": None}, env_kwargs=data["env_kwargs"])
    return name, env, config, run
