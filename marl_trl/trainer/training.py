"""The trainer every algorithm shares: ``marl_trl.train``.

:func:`train` reads top to bottom: resolve (algorithm, config, env, resume), build (TorchRL parts, optimiser, replay
buffer, a :class:`~marl_trl.checkpoint.RunState`), loop, finish. Each iteration of the loop is a handful of named
steps over the run state: a ``torchrl.collectors.Collector`` batch (checked for NaN by
:func:`marl_trl.trainer.updates.collect_checked`), the episode returns that
ended in it, the update (off-policy: ``parts.process_batch(batch)`` into a ``TensorDictReplayBuffer`` and
``updates_per_batch`` gradient steps on samples; on-policy: ``num_epochs`` passes of minibatches), the exploration
schedule, a greedy evaluation every ``eval_every`` frames on a separate env, logging through
``torchrl.record.loggers`` (``train/episode_return``, ``eval/episode_return``, ``eval/normalized_score``,
``loss/<term>``, ``perf/fps``, ...), and an atomic checkpoint every ``checkpoint_every`` frames.

>>> import marl_trl
>>> result = marl_trl.train("vdn", env="two_step", total_frames=256, num_envs=16, frames_per_batch=128,
...                         batch_size=32, buffer_size=256, updates_per_batch=2, eval_episodes=16,
...                         progress=False, log_dir=False)  # log_dir=False: no run folder under runs/
>>> [h["frames"] for h in result.history]
[128, 256]
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..algorithms import AlgorithmParts, build, make_optimizer
from ..algorithms.base import advance_schedule
from ..algorithms.export import save_policy
from ..algorithms.groups import PlanEntry
from ..checkpoint import env_signature
from ..environments import cap_episodes
from ..evaluation.episodes import group_means
from ..evaluation.protocol import evaluate_policy, heldout_evaluation
from ..selection import BestPolicy
from .collection import check_backend, run_collection
from .loop import Loop, make_loop
from .reporting import close_logger, log_scalars, plot_learning_curve, quiet_torchrl, show_progress
from .resolve import replay_settings, resolve_env, resolve_run
from .run_report import CURVE_FILE, write_report
from .runfolder import CONFIG_FILE, RESULT_FILE, claim_run_dir, write_json, write_run_config
from .settings import RunConfig, split_overrides
from .state import RunState
from .updates import (
    check_sequences,
    collect_checked,
    make_replay_buffer,
    nonfinite_parameters,
    parts_to_device,
    set_learning_rate,
    update,
)

__all__ = ["TIMING_KEYS", "TrainResult", "train"]


#: keys of a history record that depend on the machine's speed (left out when comparing runs)
TIMING_KEYS = ("wall_time", "perf/fps", "perf/collect_fps", "perf/sync_s", "perf/policy_lag", "perf/policy_lag_max")



@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        policy: the greedy policy (a ``TensorDictModule``), usable as ``env.rollout(n, result.policy)``.
        eval_return: mean episode return of the returned greedy policy (the last; with ``keep_best`` the best
            periodic evaluation's) on the held-out episodes (``heldout_episodes``
            of a registered env on ``heldout_seed``; of a given env, ``eval_episodes`` on ``heldout_seed``) (team
            return; per-agent mean for envs whose agents differ).
        eval_std: standard deviation of those episode returns.
        normalized_score: ``(R − R_random) / (R_oracle − R_random)`` with the baselines run on the same held-out
            episodes, where the env has an oracle, else ``None``.
        history: one record per iteration (frames, wall_time, losses, train/eval returns, epsilon, fps, ...).
        checkpoint: path of the final checkpoint (``None`` without ``log_dir``).
        log_dir: where logs, checkpoints and the learning-curve PNG went (``None`` if not kept).
        config: the algorithm config that was trained.
        parts: the built TorchRL parts (loss, policies, target updater), for reuse.
        eval_returns_by_group: the final evaluation's mean return of every group.
        heldout: the final evaluation: ``mean``, ``std``, ``episodes``, ``seed``, ``normalized_score`` and, where the
            env has an oracle, the ``random``/``oracle`` returns on the same episodes.
        preset: the name of the preset the run used, else ``None``.
        selected_frames: with ``keep_best``, the frames at the evaluation whose policy ``policy`` is, else ``None``.
        env_signature: the training env's layout (``marl_trl.checkpoint.env_signature``), which a policy file keeps.
        env_name: the registered env's name, else ``None``.
        env_kwargs: the registered env's arguments.
    """

    policy: TensorDictModuleBase
    eval_return: float
    eval_std: float
    normalized_score: float | None
    history: list[dict]
    checkpoint: str | None
    log_dir: str | None
    config: Any
    parts: AlgorithmParts
    eval_returns_by_group: dict[str, float] = dataclasses.field(default_factory=dict)
    heldout: dict = dataclasses.field(default_factory=dict)
    preset: str | None = None
    selected_frames: int | None = None
    env_signature: dict = dataclasses.field(default_factory=dict)
    env_name: str | None = None
    env_kwargs: dict = dataclasses.field(default_factory=dict)

    def save_policy(self, path: str | os.PathLike) -> Path:
        """Write the greedy policy alone to ``path``: its weights, the algorithm, its config and the env's layout
        (no replay buffer, optimiser, critic or target network: it can be played, not resumed); returns the path.
        ``marl_trl.load_policy(path, env)`` rebuilds it for an env of the same layout
        (:mod:`marl_trl.algorithms.export`)."""
        return save_policy(path, self.parts.name, self.config, self.policy, self.env_signature, self.env_name,
                           self.env_kwargs)


# ------------------------------------------------------------------------------------------------------ training
def train(algorithm: str | Mapping[str, PlanEntry] | None = None,
          env: str | EnvBase | Callable[[], EnvBase] | None = None, config: Any | None = None,
          run: RunConfig | None = None, **overrides) -> TrainResult:
    """Train ``algorithm`` on ``env`` and return the greedy policy, its evaluation and the run's history.

    Args:
        algorithm: a registered algorithm (``marl_trl.list_algorithms()``), or for the actor-critic families a
            per-group mapping ``{group: algorithm, "random", a checkpoint path or a policy module}``: e.g.
            ``{"adversaries": "mappo", "agents": "random"}`` trains the adversaries against uniformly random prey
            (see ``marl_trl.algorithms.resolve_algorithm``).
        env: a registered env name (default ``"navigation"``, or the checkpoint's env when resuming), a TorchRL
            ``EnvBase`` with group keys (e.g. ``marl_trl.wrap_pettingzoo(...)``) or a zero-argument factory of one.
        config: the algorithm's config (``marl_trl.default_config(algorithm, ...)``), trained as it is: no preset
            applies to it; or the path of a run's ``config.json`` (or its folder): that run again, same algorithm,
            env, config and settings (``algorithm``, ``env``, ``run`` and keywords may change them). ``None``: the
            preset of (algorithm, env, env_kwargs) where one exists, else the defaults.
        run: the run settings (:class:`~marl_trl.trainer.settings.RunConfig`: budget, seed, envs, evaluation,
            checkpoints, logging, collection, device, ...).
        **overrides: a :class:`~marl_trl.trainer.settings.RunConfig` field (``total_frames=``, ``seed=``,
            ``num_envs=``, ``log_dir=``, ``env_kwargs=``, ``eval_every=``, ``resume=``, ``device=``,
            ``collector=``, ``keep_best=``, ...: its docstring says what each does), which wins over ``run``'s, or a
            field of the algorithm's config (``marl_trl.default_config(algorithm)`` lists them), which wins over
            the preset's and ``config``'s.

    Raises:
        ValueError: bad hyper-parameters or settings, an algorithm that cannot handle the env, or a bad checkpoint.
        TypeError: an unknown keyword (the message names the nearest run settings and config fields, or the
            algorithms whose config has it).
    """
    # ---- resolve: run settings, algorithm, preset, config, env, budget, what a resumed run keeps
    if isinstance(config, (str, os.PathLike)):  # a run's config.json: the same run again
        algorithm, env, config, run = replay_settings(config, algorithm, env, run)
    if algorithm is None:
        raise TypeError("train() needs an algorithm (marl_trl.list_algorithms()) or config='<run>/config.json'.")
    run, overrides = split_overrides(algorithm, run, overrides)
    r = resolve_run(algorithm, env, run, overrides, config)
    name, cfg, s = r.name, r.config, r.settings
    workers = check_backend(s.collector, s.num_workers, s.num_envs if isinstance(r.env, str) else None,
                            cfg.frames_per_batch)
    if s.collector != "single" and isinstance(r.env, EnvBase):
        raise ValueError(f"collector={s.collector!r} steps one env per worker process, so it needs a registered env "
                         f"name or a zero-argument factory of the env (e.g. lambda: MyEnv(...)), not an EnvBase "
                         f"instance of {type(r.env).__name__}; or use collector='single'.")
    learner_device = torch.device("cpu" if s.device is None else s.device)

    # ---- build: env, parts, optimiser, buffer, run state, loop
    torch.manual_seed(s.seed)
    np.random.seed(s.seed % 2**32)
    train_env, env_name = resolve_env(r.env, s.num_envs, s.seed, s.env_kwargs)
    train_env = cap_episodes(train_env, s.max_episode_steps)
    parts = parts_to_device(build(name, train_env, cfg), learner_device)  # checks compatibility before building
    check_sequences(parts, train_env)
    buffer = make_replay_buffer(parts, learner_device)
    state = RunState(name, cfg, parts, make_optimizer(parts, cfg), train_env, env_name, s.env_kwargs, s.seed,
                     s.num_envs, buffer=buffer, max_episode_steps=s.max_episode_steps,
                     best=BestPolicy() if s.keep_best else None, save_replay=s.save_replay)
    notes = state.restore(r.checkpoint, s.resume) if r.checkpoint is not None else []
    if r.new_log_dir:  # taken only now, so a run refused while it was built leaves no folder behind
        s = s.replace(log_dir=str(claim_run_dir(Path(s.log_dir))))
    loop = make_loop(state, s, learner_device, preset=r.preset)
    if loop.log_path is not None:  # before training: a killed run's folder says what it was
        write_run_config(loop.log_path / CONFIG_FILE, algorithm=name, config=cfg, settings=s, env_name=env_name,
                         env=train_env, preset=r.preset, overrides=overrides)
    for message in [*r.messages(), *notes]:
        loop.say(message)

    # ---- loop
    if s.total_frames > state.frames:
        collection = run_collection(s.collector, state, train_env, total_frames=s.total_frames, num_workers=workers,
                                    num_envs=s.num_envs, env_factory=r.env, device=s.device,
                                    ray_address=s.ray_address)
        wall_offset = state.history[-1]["wall_time"] if state.history else 0.0
        start = t_iter = time.perf_counter()
        try:
            with quiet_torchrl():
                for batch in collect_checked(collection, parts, state.iteration):
                    lag = collection.lag(batch)
                    record = _iteration(loop, batch, t_iter)
                    t_sync = time.perf_counter()
                    collection.sync(parts.exploration_policy)  # before the next batch is collected
                    record.update(lag, **{"perf/sync_s": time.perf_counter() - t_sync})
                    record["wall_time"] = wall_offset + time.perf_counter() - start
                    state.history.append(record)
                    log_scalars(loop.logger, record, state.frames)
                    _checkpoint(loop, frames_before=state.frames - batch.numel())
                    _notify(loop, record)
                    t_iter = time.perf_counter()
        finally:  # the envs are closed after the final evaluation (_finish), which may run on the training env
            collection.shutdown()
            if loop.bar is not None:
                loop.bar.close()

    # ---- finish
    return _finish(loop, train_env)


# ------------------------------------------------------------------------------------------- the loop's steps
def _iteration(loop: Loop, batch: TensorDictBase, t_iter: float) -> dict:
    """Episode returns, update, exploration schedule and (when due) a greedy evaluation for one collected batch."""
    run, parts = loop.run, loop.run.parts
    t_collected = time.perf_counter()
    n = batch.numel()
    run.frames += n
    run.iteration += 1
    record: dict[str, Any] = {"iteration": run.iteration, "frames": run.frames}
    ended = loop.tracker.update(batch)
    first = next(iter(ended))
    if ended[first]:
        loop.recent = (loop.recent + ended[first])[-100:]
        record["train/episode_return"] = float(np.mean(ended[first]))
        for g, rets in ended.items():
            if len(ended) > 1 and rets:
                record[f"train/episode_return/{g}"] = float(np.mean(rets))
    if getattr(run.config, "lr_end", None) is not None:
        record["train/lr"] = set_learning_rate(run, run.frames - n, loop.settings.total_frames)
    record.update(update(run, parts.process_batch(batch), loop.device))
    if parts.exploration_module is not None:
        advance_schedule(parts.exploration_module, n)
    eps = getattr(parts.exploration_module, "eps", None)
    if eps is not None:
        record["train/epsilon"] = float(eps)
    t_done = time.perf_counter()
    record["perf/collect_fps"] = n / max(t_collected - t_iter, 1e-9)
    record["perf/fps"] = n / max(t_done - t_iter, 1e-9)
    if loop.eval_env is not None and loop.due(loop.eval_every, run.frames - n):
        res = evaluate_policy(parts.policy, loop.eval_env, loop.settings.eval_episodes, loop.settings.eval_seed,
                              one_per_row=run.env_name is not None, exploration=loop.settings.eval_exploration)
        record["eval/episode_return"] = res["mean"]
        by_group = group_means(res)
        if len(by_group) > 1:
            record.update({f"eval/episode_return/{g}": v for g, v in by_group.items()})
        if run.best is not None:
            run.best.offer(res[loop.best_key], run.frames, parts.policy)
        if loop.baseline:
            record["eval/normalized_score"] = loop.score(res["mean"])
    return record


def _notify(loop: Loop, record: dict) -> None:
    """The user's callback, then the progress bar."""
    if loop.settings.callback is not None:
        loop.settings.callback(record, loop.run)
    if loop.bar is not None:
        show_progress(loop.bar, record, loop.recent)


def _checkpoint(loop: Loop, frames_before: int) -> None:
    """Write the checkpoint when one is due; never over the last good one with broken networks."""
    run = loop.run
    if loop.checkpoint_path is None or not loop.due(loop.checkpoint_every, frames_before):
        return
    bad = nonfinite_parameters(run.parts)
    if bad:
        raise FloatingPointError(f"{run.algorithm}: parameters {bad[:4]} hold NaN/inf at iteration {run.iteration}; "
                                 f"training stopped, the last good checkpoint is kept.")
    run.save(loop.checkpoint_path)


def _close_envs(*envs: EnvBase | None) -> None:
    """The rule: ``train`` closes the envs it stepped, a given ``env`` and ``eval_env`` included, when it ends —
    TorchRL's collector closes the env it collects from once its frames are in, and ``train`` does the same for the
    others, so a script whose envs run in worker processes (``ParallelEnv``) exits when it is done. Make new envs
    to go on with (``env.close(raise_if_closed=False)`` is safe on either)."""
    threads = torch.get_num_threads()  # closing a SerialEnv/ParallelEnv resets torch's thread count: keep the caller's
    for env in envs:
        if env is not None and not env.is_closed:
            env.close()
    torch.set_num_threads(threads)


def _finish(loop: Loop, train_env: EnvBase) -> TrainResult:
    """The final, held-out evaluation, the learning curve and the result."""
    run, s = loop.run, loop.settings
    selected = run.best.restore(run.parts.policy) if run.best is not None else None
    if run.env_name is not None:
        res = heldout_evaluation(run.parts.policy, run.env_name, run.env_kwargs, s.heldout_episodes, s.heldout_seed,
                                 run.max_episode_steps, s.eval_exploration)
    else:  # a given env: its own batch, on the held-out seed
        res = evaluate_policy(run.parts.policy, loop.eval_env if loop.eval_env is not None else train_env,
                              s.eval_episodes, s.heldout_seed, exploration=s.eval_exploration)
        res["seed"], res["normalized_score"] = s.heldout_seed, None  # and evaluate_policy's "exploration"
    score = res["normalized_score"]
    if loop.log_path is not None:
        write_json(loop.log_path / RESULT_FILE, {
            "algorithm": run.algorithm, "env": run.env_name or type(train_env).__name__, "env_kwargs": run.env_kwargs,
            "seed": run.seed, "frames": run.frames, "wall_time": run.history[-1]["wall_time"] if run.history else 0.0,
            "eval_return": res["mean"], "eval_std": res["std"], "normalized_score": score,
            "heldout": {k: v for k, v in res.items() if "/" not in k}, "selected_frames": selected,
            "preset": loop.preset.name if loop.preset is not None else None})
    if loop.log_path is not None:
        title = f"{run.algorithm} on {run.env_name or type(train_env).__name__}" + "".join(
            f", {k}={v}" for k, v in run.env_kwargs.items())
        plot_learning_curve(run.history, loop.log_path / CURVE_FILE, title, loop.baseline)
        write_report(loop.log_path)  # report.md: config.json, result.json and the curve on one page
        log_scalars(loop.logger, {"final/eval_return": res["mean"],
                                  **({"final/normalized_score": score} if score is not None else {})}, run.frames)
    close_logger(loop.logger, given=s.logger)  # a W&B run ends here; a Logger the caller gave stays open
    _close_envs(train_env, loop.eval_env)
    return TrainResult(policy=run.parts.policy, eval_return=res["mean"], eval_std=res["std"], normalized_score=score,
                       history=run.history, checkpoint=loop.checkpoint_path,
                       log_dir=str(loop.log_path) if loop.log_path else None, config=run.config, parts=run.parts,
                       eval_returns_by_group=group_means(res),
                       heldout={k: v for k, v in res.items() if "/" not in k},
                       preset=loop.preset.name if loop.preset is not None else None, selected_frames=selected,
                       env_signature=env_signature(train_env), env_name=run.env_name, env_kwargs=dict(run.env_kwargs))
