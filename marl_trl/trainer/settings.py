"""The run settings of ``marl_trl.train`` (:class:`RunConfig`: every option of a run in one validated object) and
how ``train``'s keywords split between them and the algorithm's config (:func:`split_overrides`). What a call
resolves to (the preset, the config, the budget) is :mod:`marl_trl.trainer.resolve`.

>>> RunConfig(total_frames=5000, seed=1).replace(seed=2).seed
2
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from collections.abc import Callable, Mapping
from typing import Any

from torchrl.envs import EnvBase

from ..algorithms import ALGORITHMS, get_spec, resolve_algorithm
from ..evaluation.episodes import exploration_type
from ..evaluation.protocol import HELDOUT_EPISODES, HELDOUT_SEED

__all__ = ["BACKENDS", "DEFAULT_NUM_ENVS", "DEFAULT_TOTAL_FRAMES", "LOGGERS", "RUN_FIELDS", "RunConfig", "check_count",
           "check_device", "split_overrides"]

#: the budget and batch of a run without a preset (50 envs divide every algorithm's default frames_per_batch)
DEFAULT_TOTAL_FRAMES, DEFAULT_NUM_ENVS = 300_000, 50
#: the ``logger`` choices by name (a ``torchrl.record.loggers.Logger`` instance is taken too)
LOGGERS = ("csv", "tensorboard", "wandb", None)
#: the collection backends of ``marl_trl.train(collector=...)`` (:mod:`marl_trl.trainer.collection`)
BACKENDS = ("single", "multisync", "multiasync", "ray")


def check_count(arg: str, value, *, none_ok: bool = False) -> int | None:
    """``value`` when it is an int >= 1 (or ``None`` with ``none_ok``), else a ``ValueError`` naming ``arg``."""
    if value is None and none_ok:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{arg} must be an int >= 1{' or None' if none_ok else ''}, got {value!r}.")
    return value


def check_device(device) -> None:
    """A ``ValueError`` for a device this torch build cannot use (an unknown name, CUDA on a CPU-only build)."""
    if device is None:
        return
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device {device!r} is not a torch device ({str(exc).splitlines()[0]}); use e.g. 'cpu' or "
                         f"'cuda'.") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: this torch build has no usable CUDA device (torch.cuda.is_available() "
                         f"is False; torch {torch.__version__}); use 'cpu' or leave device unset.")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {device!r}: no MPS device on this machine; use 'cpu' or leave device unset.")


def _check_logger(logger) -> None:
    if logger is None or isinstance(logger, str):
        if logger not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS} or a torchrl.record.loggers.Logger instance, got "
                             f"{logger!r}.")
        return
    from torchrl.record.loggers import Logger  # imports ray: only when a logger object is given

    if isinstance(logger, type) and issubclass(logger, Logger):
        raise TypeError(f"logger must be a Logger instance, got the class {logger.__name__}; pass "
                        f"{logger.__name__}(...) instead.")
    if not isinstance(logger, Logger):
        raise TypeError(f"logger must be one of {LOGGERS} or a torchrl.record.loggers.Logger instance, got "
                        f"{type(logger).__name__}.")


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
    #: batch size of a registered env; ``None``: the preset's, else 50
    num_envs: int | None = None
    #: the run folder: config.json, checkpoint, logs, learning curve, result.json. ``None``: a new
    #: ``runs/<algorithm>-<env>-<YYYYmmdd-HHMMSS>-seed<s>/`` (``$MARL_TRL_RUNS`` instead of ``runs``; a resumed run:
    #: its checkpoint's folder); ``False``: keep nothing
    log_dir: str | os.PathLike | None | bool = None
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
    #: ``"csv"``, ``"tensorboard"``, ``"wandb"`` (TorchRL's ``WandbLogger``; ``WANDB_MODE=offline`` keeps it on
    #: disk), ``None``, or a ``torchrl.record.loggers.Logger`` instance, used as given (and left open)
    logger: Any = "csv"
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
    #: write the replay buffer (off-policy runs) into the checkpoints; ``False`` keeps them small (networks, optimiser
    #: and counters only), and a run resumed from one starts with an empty buffer (said once)
    save_replay: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs or {}))
        self.validate()

    def validate(self) -> None:
        """Raise a ``ValueError`` (``TypeError`` for a wrong type) naming the first setting that makes no sense."""
        for name in ("total_frames", "num_envs", "eval_every", "checkpoint_every", "num_workers",
                     "max_episode_steps"):
            check_count(name, getattr(self, name), none_ok=True)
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
        _check_logger(self.logger)
        check_device(self.device)
        if self.log_dir is True or not (self.log_dir in (None, False) or isinstance(self.log_dir, (str, os.PathLike))):
            raise TypeError(f"log_dir must be a folder path, None (a new run folder under runs/) or False (keep "
                            f"nothing), got {self.log_dir!r}.")
        if not isinstance(self.progress, bool):
            raise TypeError(f"progress must be a bool, got {self.progress!r}.")
        if not isinstance(self.save_replay, bool):
            raise TypeError(f"save_replay must be a bool (False: checkpoints without the replay buffer), got "
                            f"{self.save_replay!r}.")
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
