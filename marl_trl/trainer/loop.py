"""The state of a training loop besides the run itself (:class:`Loop`: where and when to evaluate, log and
checkpoint) and its set-up (:func:`make_loop`), for :func:`marl_trl.trainer.training.train`."""

from __future__ import annotations

import dataclasses
import logging
import sys
from pathlib import Path
from typing import Any

from torchrl.envs import EnvBase

from ..checkpoint import CHECKPOINT_FILE
from ..environments import cap_episodes, episode_limit, make_env
from ..evaluation import baselines
from ..evaluation.episodes import normalized
from ..selection import selection_key
from .collection import WorkerReturns
from .reporting import make_logger
from .settings import RunConfig
from .state import RunState

__all__ = ["Loop", "make_loop"]

log = logging.getLogger("marl_trl.trainer")  # the trainer's messages, under one logger name


@dataclasses.dataclass
class Loop:
    """What the loop needs besides the run state: its settings, and what they resolve to once the run is built
    (the eval env, when to evaluate and checkpoint, the baselines, where to log)."""

    run: RunState
    settings: RunConfig
    eval_env: EnvBase | None
    eval_every: int
    checkpoint_every: int
    baseline: dict | None
    log_path: Path | None
    logger: Any
    device: Any
    tracker: WorkerReturns
    bar: Any = None
    recent: list = dataclasses.field(default_factory=list)
    preset: Any = None
    best_key: str = "mean"  # the evaluation return keep_best compares (marl_trl.selection.selection_key)

    def say(self, message: str) -> None:
        """One line for the user: above the progress bar, else to the log."""
        self.bar.write(message, file=sys.stderr) if self.bar is not None else log.info(message)

    def due(self, every: int, frames_before: int) -> bool:
        """Whether a multiple of ``every`` frames was passed since ``frames_before`` (or the run just ended)."""
        frames = self.run.frames
        return frames // every > frames_before // every or frames >= self.settings.total_frames

    @property
    def checkpoint_path(self) -> str | None:
        return str(self.log_path / CHECKPOINT_FILE) if self.log_path is not None else None

    def score(self, value: float) -> float | None:
        return normalized(value, self.baseline["random"], self.baseline["oracle"]) if self.baseline else None


def make_loop(run: RunState, settings: RunConfig, device, preset=None) -> Loop:
    """The :class:`Loop` of a built run under its resolved ``settings``: the eval env (of a registered env: a batch
    of ``eval_episodes`` rows on ``eval_seed``), the evaluation and checkpoint periods, the baselines on the
    periodic evaluation's episodes, the log directory and logger, the progress bar."""
    s, fpb = settings, run.config.frames_per_batch
    eval_env = s.eval_env
    if run.env_name is not None:
        eval_env = make_env(run.env_name, num_envs=s.eval_episodes, seed=s.eval_seed, **run.env_kwargs)
    if run.best is not None and eval_env is None:
        raise ValueError("keep_best=True selects the policy of the best periodic evaluation, but this run has none: "
                         "pass eval_env=<an env like the training one> (or a registered env name), or "
                         "keep_best=False.")
    best_key = selection_key(run.parts, run.env) if run.best is not None else "mean"
    if eval_env is not None:  # the training env's cap, said once (for the training env)
        eval_env = cap_episodes(eval_env, run.max_episode_steps or episode_limit(run.env), warn=False)
    baseline = None
    if run.env_name in baselines.ORACLE_ENVS and run.max_episode_steps is None:  # on the periodic eval's episodes
        baseline = baselines.baseline_returns(run.env_name, s.eval_episodes, s.eval_seed, **run.env_kwargs)
    log_path = Path(s.log_dir) if s.log_dir is not None else None
    if log_path is not None:
        log_path.mkdir(parents=True, exist_ok=True)
    loop = Loop(run=run, settings=s, eval_env=eval_env, eval_every=s.eval_every or max(fpb, s.total_frames // 10),
                checkpoint_every=s.checkpoint_every or max(fpb, s.total_frames // 5), baseline=baseline,
                log_path=log_path, logger=make_logger(s.logger, str(log_path) if log_path else None), device=device,
                tracker=WorkerReturns(run.env), preset=preset, best_key=best_key)
    if s.progress:
        from tqdm.auto import tqdm

        loop.bar = tqdm(total=s.total_frames, initial=run.frames, unit="fr", dynamic_ncols=True,
                        desc=f"{run.algorithm}:{run.env_name or 'env'}")
    return loop
