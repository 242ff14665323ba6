"""What a ``marl_trl.train`` call runs, decided before anything is built: the run settings (:class:`RunConfig`, every
option of a run in one validated object), the algorithm and its per-group plan, the shipped preset
(``presets.toml``) that applies, the validated algorithm config, the env and its arguments, the budget, and what a
resumed run keeps from its checkpoint (:func:`resolve_run` → :class:`ResolvedRun`).

>>> r = resolve_run("mappo", "navigation", RunConfig(env_kwargs={"observe_agents": True}))
>>> r.preset.name, r.settings.total_frames, r.settings.num_envs, r.config.lr
('mappo-navigation-observe_agents', 1200000, 96, 0.003)
>>> resolve_run("mappo", "navigation", RunConfig(total_frames=5000, preset=None)).settings.total_frames
6400
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torchrl.envs import EnvBase

from ..algorithms import ALGORITHMS, default_config, get_spec, resolve_algorithm, resolve_preset
from ..algorithms.groups import checkpointable_plan
from ..algorithms.registry import _check_overrides, config_from_checkpoint, merge_plan
from ..checkpoint import load_checkpoint
from ..environments import list_envs, make_env
from ..evaluation.episodes import exploration_type
from ..evaluation.protocol import HELDOUT_EPISODES, HELDOUT_SEED
from ..presets import Preset

__all__ = ["BACKENDS", "DEFAULT_NUM_ENVS", "DEFAULT_TOTAL_FRAMES", "LOGGERS", "ResolvedRun", "RunConfig", "check_count",
           "resolve_env", "resolve_run", "split_overrides"]

#: the budget and batch of a run without a preset
DEFAULT_TOTAL_FRAMES, DEFAULT_NUM_ENVS = 300_000, 64
#: the ``logger`` choices
LOGGERS = ("csv", "tensorboard", None)
#: the collection backends of ``marl_trl.train(collector=...)`` (:mod:`marl_trl.trainer.collection`)
BACKENDS = ("single", "multisync", "multiasync", "ray")


def check_count(arg: str, value) -> int:
    """``value`` when it is an int >= 1, else a ``ValueError`` naming ``arg``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{arg} must be an int >= 1, got {value!r}.")
    return value


def _check_optional_count(name: str, value) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"{name} must be an int >= 1 or None, got {value!r}.")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Every option of a training run besides the algorithm's own config; validated on construction.

    ``marl_trl.train(algorithm, env, run=RunConfig(...))`` and ``marl_trl.train(algorithm, env, total_frames=...,
    seed=...)`` are the same call: the keywords of ``train`` that name a field here fill it. ``None`` in a field
    that allows it means "the preset's, else the generic default" (resolved by :func:`resolve_run`).

    >>> RunConfig(total_frames=10_000, seed=3).replace(seed=4).seed
    4
    >>> RunConfig(eval_episodes=0)
    Traceback (most recent call last):
    ...
    ValueError: eval_episodes must be an int >= 1, got 0.
    """

    #: env transitions to collect in total (one step of ``num_envs`` envs is ``num_envs`` frames), rounded up to whole
    #: batches of ``frames_per_batch``; ``None``: the preset's, else 300,000
    total_frames: int | None = None
    #: seeds torch, the env and the replay-buffer sampling; same seed on the same CPU, same history
    seed: int = 0
    #: batch size of a registered env; ``None``: the preset's, else 64
    num_envs: int | None = None
    #: where the CSV/TensorBoard logs, checkpoints and the learning-curve PNG go; ``None`` keeps nothing
    log_dir: str | os.PathLike | None = None
    #: arguments of a registered env (its card lists them)
    env_kwargs: Mapping = dataclasses.field(default_factory=dict)
    #: frames between greedy evaluations; ``None``: the preset's, else ten evaluations per run
    eval_every: int | None = None
    #: episodes of every periodic evaluation, all run at once on a batched eval env
    eval_episodes: int = 100
    #: seed of the eval env (separate from the training env)
    eval_seed: int = 123
    #: env for the periodic evaluations when ``env`` is not a registered name; without it only the final
    #: evaluation runs, on the training env after collection ends
    eval_env: EnvBase | None = None
    #: frames between checkpoints (``None``: five per run); the last one is always written
    checkpoint_every: int | None = None
    #: ``"csv"``, ``"tensorboard"`` or ``None``
    logger: str | None = "csv"
    #: show a tqdm progress bar
    progress: bool = True
    #: a checkpoint path: continue that run (frames, epsilon, networks, optimiser, RNG, curve) up to ``total_frames``;
    #: the algorithm, config and env come from the checkpoint
    resume: str | os.PathLike | None = None
    #: device of the networks, losses, replay storage and updates (e.g. ``"cuda"``); the numpy envs and the
    #: collecting copy of the policy stay on the CPU. ``None``: the CPU, the collector stepping the learner's own
    #: policy; ``"cpu"`` given explicitly runs the copy-and-sync path of other devices on the CPU
    device: Any = None
    #: ``"single"``, ``"multisync"``, ``"multiasync"`` or ``"ray"`` (:mod:`marl_trl.trainer.collection`)
    collector: str = "single"
    #: collector processes of the multi-worker backends (``None``: 2)
    num_workers: int | None = None
    #: the Ray cluster to collect on; ``None`` starts a local instance for the run
    ray_address: str | None = None
    #: ``callback(record, run)`` after every iteration (and its checkpoint, if one was due); raise in it to stop
    callback: Callable | None = None
    #: the longest episode of training and evaluation (``marl_trl.cap_episodes``); ``None``: the env's own limit,
    #: else 1,000 steps with one warning
    max_episode_steps: int | None = None
    #: ``"auto"`` (the shipped recipe of (algorithm, env name, env_kwargs) where one exists), ``None`` (the generic
    #: defaults) or a preset's name
    preset: str | None = "auto"
    #: episodes of the final, held-out evaluation of a registered env
    heldout_episodes: int = HELDOUT_EPISODES
    #: their seed; neither ``seed`` nor ``eval_seed`` may equal it
    heldout_seed: int = HELDOUT_SEED
    #: how the evaluations pick actions: ``"deterministic"`` (greedy) or ``"random"`` (a stochastic actor samples)
    eval_exploration: str = "deterministic"
    #: return the policy of the best periodic evaluation rather than the last; ``None``: the preset's, else False
    keep_best: bool | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs or {}))
        self.validate()

    def validate(self) -> None:
        """Raise a ``ValueError`` (``TypeError`` for a wrong type) naming the first setting that makes no sense."""
        for name in ("total_frames", "num_envs", "eval_every", "checkpoint_every", "num_workers",
                     "max_episode_steps"):
            _check_optional_count(name, getattr(self, name))
        for name in ("eval_episodes", "heldout_episodes"):
            check_count(name, getattr(self, name))
        for name in ("seed", "eval_seed", "heldout_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"{name} must be an int, got {value!r}.")
        if self.heldout_seed in (self.seed, self.eval_seed):
            raise ValueError(f"heldout_seed {self.heldout_seed} must differ from the training seed ({self.seed}) and "
                             f"eval_seed ({self.eval_seed}): the held-out episodes are ones the run never saw.")
        exploration_type(self.eval_exploration)
        if self.keep_best is not None and not isinstance(self.keep_best, bool):
            raise TypeError(f"keep_best must be a bool (or None: the preset's), got {self.keep_best!r}.")
        if self.collector not in BACKENDS:
            raise ValueError(f"collector must be one of {BACKENDS}, got {self.collector!r}.")
        if self.logger not in LOGGERS:
            raise ValueError(f"logger must be 'csv', 'tensorboard' or None, got {self.logger!r}.")
        if not isinstance(self.progress, bool):
            raise TypeError(f"progress must be a bool, got {self.progress!r}.")
        if self.callback is not None and not callable(self.callback):
            raise TypeError(f"callback must be callable as callback(record, run), got {self.callback!r}.")

    def replace(self, **changes) -> RunConfig:
        """A copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)


#: the names of :class:`RunConfig`'s fields (the ``train`` keywords that are run settings)
RUN_FIELDS = tuple(f.name for f in dataclasses.fields(RunConfig))


def split_overrides(algorithm: str, run: RunConfig | None, overrides: Mapping) -> tuple[RunConfig, dict]:
    """``(run settings, algorithm config overrides)`` of ``train``'s keywords: those that name a
    :class:`RunConfig` field go to ``run`` (a keyword wins over the same field of a given ``run``), the others are
    the algorithm's. A keyword that is neither is a ``TypeError`` with the nearest names of both."""
    if run is not None and not isinstance(run, RunConfig):
        raise TypeError(f"run must be a marl_trl.RunConfig, got {type(run).__name__}.")
    settings = {k: v for k, v in overrides.items() if k in RUN_FIELDS}
    rest = {k: v for k, v in overrides.items() if k not in RUN_FIELDS}
    name, _ = resolve_algorithm(algorithm)
    config_fields = [f.name for f in dataclasses.fields(get_spec(name).config_cls)]
    for key in rest:
        if key not in config_fields and not any(key in (f.name for f in dataclasses.fields(spec.config_cls))
                                                for spec in ALGORITHMS.values()):
            close = difflib.get_close_matches(key, [*RUN_FIELDS, *config_fields], n=3)
            raise TypeError(f"train() got an unknown keyword {key!r}" + (f" (did you mean {close}?)" if close else "")
                            + f"; valid keywords are the run settings {list(RUN_FIELDS)} (marl_trl.RunConfig) and "
                            f"the fields of {name!r}'s config {config_fields} (marl_trl.default_config({name!r})).")
    run = (run or RunConfig()).replace(**settings) if settings else (run or RunConfig())
    return run, rest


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

    def messages(self) -> list[str]:
        """What the user is told once, before training: the preset used, the budget's rounding."""
        out = []
        if self.preset is not None and self.checkpoint is not None:
            out.append(f"preset {self.preset.name}: its budget only (a resumed run keeps its checkpoint's config)")
        elif self.preset is not None:
            res = self.preset.result
            out.append(f"preset {self.preset.name}: {res.get('figure', 'no figure yet')} ({res.get('protocol', '')})"
                       f"; preset=None for the generic defaults")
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
    keep_best = run.keep_best
    if keep_best is None:
        keep_best = ckpt.get("best") is not None if ckpt is not None else preset_settings.get("keep_best", False)
    settings = run.replace(
        seed=seed, num_envs=num_envs, env_kwargs=env_kwargs, max_episode_steps=max_episode_steps, log_dir=log_dir,
        total_frames=math.ceil(total_frames / cfg.frames_per_batch) * cfg.frames_per_batch, keep_best=keep_best,
        eval_every=run.eval_every or preset_settings.get("eval_every"))
    return ResolvedRun(name, plan, cfg, env, settings, total_frames, chosen, ckpt)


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
