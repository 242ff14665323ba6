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
...                         progress=False)
>>> [h["frames"] for h in result.history]
[128, 256]
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..algorithms import AlgorithmParts, build, make_optimizer
from ..algorithms.base import advance_schedule
from ..algorithms.groups import PlanEntry
from ..environments import cap_episodes
from ..evaluation.episodes import exploration_type, group_means
from ..evaluation.protocol import HELDOUT_EPISODES, HELDOUT_SEED, evaluate_policy, heldout_evaluation
from ..selection import BestPolicy
from .collection import check_backend, run_collection
from .loop import Loop, make_loop
from .reporting import log_scalars, plot_learning_curve, quiet_torchrl, show_progress
from .settings import check_count, resolve_env, resolve_run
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
TIMING_KEYS = ("wall_time", "fps", "collect_fps", "perf/fps", "perf/collect_fps", "perf/sync_s", "perf/policy_lag",
               "perf/policy_lag_max")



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


# ------------------------------------------------------------------------------------------------------ training
def train(algorithm: str | Mapping[str, PlanEntry], env: str | EnvBase | Callable[[], EnvBase] | None = None,
          total_frames: int | None = None, seed: int = 0, num_envs: int | None = None,
          log_dir: str | os.PathLike | None = None,
          env_kwargs: dict | None = None, *, eval_every: int | None = None, eval_episodes: int = 100,
          eval_seed: int = 123, eval_env: EnvBase | None = None, checkpoint_every: int | None = None,
          logger: str | None = "csv", progress: bool = True, resume: str | os.PathLike | None = None, device=None,
          collector: str = "single", num_workers: int | None = None, ray_address: str | None = None,
          callback: Callable[[dict, RunState], None] | None = None, max_episode_steps: int | None = None,
          preset: str | None = "auto", heldout_episodes: int = HELDOUT_EPISODES, heldout_seed: int = HELDOUT_SEED,
          eval_exploration: str = "deterministic", keep_best: bool | None = None, **overrides) -> TrainResult:
    """Train ``algorithm`` on ``env`` and return the greedy policy, its evaluation and the run's history.

    Args:
        algorithm: a registered algorithm (``marl_trl.list_algorithms()``), or for the actor-critic families a
            per-group mapping ``{group: algorithm, "random", a checkpoint path or a policy module}``: e.g.
            ``{"adversaries": "mappo", "agents": "random"}`` trains the adversaries against uniformly random prey
            (see ``marl_trl.algorithms.resolve_algorithm``).
        env: a registered env name (default ``"navigation"``, or the checkpoint's env when resuming), a TorchRL
            ``EnvBase`` with group keys (e.g. ``marl_trl.wrap_pettingzoo(...)``) or a zero-argument factory of one.
        total_frames: env transitions to collect in total (one step of ``num_envs`` envs is ``num_envs`` frames),
            rounded up to whole batches of ``frames_per_batch``; default the preset's, else 300,000.
        seed: seeds torch, the env and the replay-buffer sampling; same seed on CPU, same history.
        num_envs: batch size of a registered env; default the preset's, else 64.
        log_dir: where the CSV/TensorBoard logs, checkpoints and the learning-curve PNG go; ``None`` keeps nothing.
        env_kwargs: arguments of a registered env (its card lists them).
        eval_every: frames between greedy evaluations (default: the preset's, else ten evaluations per run).
        eval_episodes: episodes of every evaluation, all run at once on a batched eval env.
        eval_seed: seed of the eval env (separate from the training env).
        eval_env: env for evaluation when ``env`` is not a registered name; without it, only the final
            evaluation runs, on the training env after collection ends.
        checkpoint_every: frames between checkpoints (default: five per run); the last one is always written.
        logger: ``"csv"`` (default), ``"tensorboard"`` or ``None``.
        progress: show a tqdm progress bar.
        resume: a checkpoint path; continues that run (frames, epsilon, networks, optimiser, RNG, curve) up to
            ``total_frames``. The algorithm, config and env come from the checkpoint.
        device: device of the networks, losses, replay storage and updates (e.g. ``"cuda"``); the numpy envs
            and the collecting copy of the policy stay on the CPU, each batch goes to ``device`` in one copy and the
            weights come back once per update. ``None`` (default): the CPU, the collector stepping the learner's
            own policy; ``"cpu"`` given explicitly runs the copy-and-sync path of other devices on the CPU.
        collector: ``"single"`` (one ``Collector`` in this process), ``"multisync"`` / ``"multiasync"``
            (TorchRL's ``MultiSyncCollector`` / ``MultiAsyncCollector``: ``num_workers`` processes) or ``"ray"``
            (``RayCollector``; ``pip install -e ".[ray]"``); see :mod:`marl_trl.trainer.collection`. Every worker steps
            its own ``num_envs // num_workers`` rows of a registered env (or calls a given env factory) seeded
            ``seed + worker``; a given ``EnvBase`` instance can only be stepped by ``"single"``.
        num_workers: collector processes (default 2 for the multi-worker backends).
        ray_address: the Ray cluster to collect on (``ray start --head`` prints it); ``None`` starts a local
            instance for the run.
        callback: called after every iteration (and after its checkpoint, if one was due) as
            ``callback(record, run)`` with the history record and the :class:`~marl_trl.checkpoint.RunState`
            (parts, optimiser, counters); raise in it to stop early, resumable from the last checkpoint.
        max_episode_steps: the longest episode of training and evaluation (``marl_trl.cap_episodes``); default the
            env's own limit where it declares one, else 1,000 steps with one warning (an env whose episodes never
            end, such as a ``VmasEnv`` without ``max_steps``, is truncated there instead of running forever).
        preset: ``"auto"`` uses the shipped, measured recipe of (algorithm, env name, env_kwargs) where one exists
            (``marl_trl.list_presets()``; explicit arguments and overrides win over it), ``None`` the generic
            defaults, or a preset's name. A resumed run keeps its config; only its budget comes from the preset.
        heldout_episodes: episodes of the final, held-out evaluation of a registered env
            (:func:`marl_trl.evaluation.protocol.heldout_evaluation`: one per row, baselines on the same episodes).
        heldout_seed: their seed; neither ``seed`` nor ``eval_seed`` may equal it.
        eval_exploration: how the evaluations pick actions: ``"deterministic"`` (default: greedy) or ``"random"``
            (a stochastic actor samples; a Q-policy stays greedy): :data:`marl_trl.evaluation.episodes.EXPLORATIONS`.
        keep_best: return (and score on the held-out episodes) the policy of the best periodic evaluation rather
            than the last one (:mod:`marl_trl.selection`; the eval episodes select, the held-out ones score);
            ``None`` (default): the preset's choice, else ``False``. The checkpoint stores it beside the last
            networks; a resumed run keeps its own choice. With several groups, the return of the one that trains
            selects (:func:`marl_trl.selection.selection_key`; refused when several train).
        **overrides: fields of the algorithm's config (``marl_trl.default_config(algorithm)`` lists them).

    Raises:
        ValueError: bad hyper-parameters, an algorithm that cannot handle the env, or a bad checkpoint.
        TypeError: an unknown override (the message lists the valid fields).
    """
    # ---- resolve: algorithm, preset, config, env, budget, what a resumed run keeps
    r = resolve_run(algorithm, env, env_kwargs, total_frames=total_frames, seed=seed, num_envs=num_envs,
                    resume=resume, preset=preset, max_episode_steps=max_episode_steps, log_dir=log_dir,
                    overrides=overrides, eval_every=eval_every, keep_best=keep_best)
    name, cfg, env_kwargs, seed, total_frames, max_episode_steps = (r.name, r.config, r.env_kwargs, r.seed,
                                                                     r.total_frames, r.max_episode_steps)
    for arg, value in (("eval_episodes", eval_episodes), ("heldout_episodes", heldout_episodes)):
        check_count(arg, value)
    exploration_type(eval_exploration)
    if heldout_seed in (seed, eval_seed):
        raise ValueError(f"heldout_seed {heldout_seed} must differ from the training seed ({seed}) and eval_seed "
                         f"({eval_seed}): the held-out episodes are ones the run never saw.")

    workers = check_backend(collector, num_workers, r.num_envs if isinstance(r.env, str) else None,
                            cfg.frames_per_batch)
    if collector != "single" and isinstance(r.env, EnvBase):
        raise ValueError(f"collector={collector!r} steps one env per worker process, so it needs a registered env "
                         f"name or a zero-argument factory of the env (e.g. lambda: MyEnv(...)), not an EnvBase "
                         f"instance of {type(r.env).__name__}; or use collector='single'.")
    learner_device = torch.device("cpu" if device is None else device)

    # ---- build: env, parts, optimiser, buffer, run state
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    train_env, env_name = resolve_env(r.env, r.num_envs, seed, env_kwargs)
    train_env = cap_episodes(train_env, max_episode_steps)
    parts = parts_to_device(build(name, train_env, cfg), learner_device)  # checks compatibility before building
    check_sequences(parts, train_env)
    buffer = make_replay_buffer(parts, learner_device)
    run = RunState(name, cfg, parts, make_optimizer(parts, cfg), train_env, env_name, env_kwargs, seed, r.num_envs,
                   buffer=buffer, max_episode_steps=max_episode_steps, best=BestPolicy() if r.keep_best else None)
    if r.checkpoint is not None:
        run.restore(r.checkpoint, resume)
    loop = make_loop(run, total_frames, r.log_dir, logger, callback, learner_device, eval_env, eval_episodes,
                      eval_seed, r.eval_every, checkpoint_every, progress)
    loop.preset, loop.heldout_episodes, loop.heldout_seed, loop.exploration = (r.preset, heldout_episodes,
                                                                               heldout_seed, eval_exploration)
    for message in r.messages():
        loop.say(message)

    # ---- loop
    if total_frames > run.frames:
        collection = run_collection(collector, run, train_env, total_frames=total_frames, num_workers=workers,
                                    num_envs=r.num_envs, env_factory=r.env, device=device, ray_address=ray_address)
        wall_offset = run.history[-1]["wall_time"] if run.history else 0.0
        start = t_iter = time.perf_counter()
        try:
            with quiet_torchrl():
                for batch in collect_checked(collection, parts, run.iteration):
                    lag = collection.lag(batch)
                    record = _iteration(loop, batch, t_iter)
                    t_sync = time.perf_counter()
                    collection.sync(parts.exploration_policy)  # before the next batch is collected
                    record.update(lag, **{"perf/sync_s": time.perf_counter() - t_sync})
                    record["wall_time"] = wall_offset + time.perf_counter() - start
                    run.history.append(record)
                    log_scalars(loop.logger, record, run.frames)
                    _checkpoint(loop, frames_before=run.frames - batch.numel())
                    _notify(loop, record)
                    t_iter = time.perf_counter()
        finally:  # the env stays open: the final evaluation runs on it, and a given env is the caller's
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
        record["train/lr"] = set_learning_rate(run, run.frames - n, loop.total_frames)
    record.update(update(run, parts.process_batch(batch), loop.device))
    if parts.exploration_module is not None:
        advance_schedule(parts.exploration_module, n)
    eps = getattr(parts.exploration_module, "eps", None)
    if eps is not None:
        record["train/epsilon"] = float(eps)
    t_done = time.perf_counter()
    record["collect_fps"] = record["perf/collect_fps"] = n / max(t_collected - t_iter, 1e-9)
    record["fps"] = record["perf/fps"] = n / max(t_done - t_iter, 1e-9)
    if loop.eval_env is not None and loop.due(loop.eval_every, run.frames - n):
        res = evaluate_policy(parts.policy, loop.eval_env, loop.eval_episodes, loop.eval_seed,
                              one_per_row=run.env_name is not None, exploration=loop.exploration)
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
    if loop.callback is not None:
        loop.callback(record, loop.run)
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


def _finish(loop: Loop, train_env: EnvBase) -> TrainResult:
    """The final, held-out evaluation, the learning curve and the result."""
    run = loop.run
    selected = run.best.restore(run.parts.policy) if run.best is not None else None
    if run.env_name is not None:
        res = heldout_evaluation(run.parts.policy, run.env_name, run.env_kwargs, loop.heldout_episodes,
                                 loop.heldout_seed, run.max_episode_steps, loop.exploration)
    else:  # a given env: its own batch, on the held-out seed
        res = evaluate_policy(run.parts.policy, loop.eval_env if loop.eval_env is not None else train_env,
                              loop.eval_episodes, loop.heldout_seed, exploration=loop.exploration)
        res["seed"], res["normalized_score"], res["exploration"] = loop.heldout_seed, None, loop.exploration
    score = res["normalized_score"]
    if loop.log_path is not None:
        title = f"{run.algorithm} on {run.env_name or type(train_env).__name__}" + "".join(
            f", {k}={v}" for k, v in run.env_kwargs.items())
        plot_learning_curve(run.history, loop.log_path / "learning_curve.png", title, loop.baseline)
        log_scalars(loop.logger, {"final/eval_return": res["mean"],
                                  **({"final/normalized_score": score} if score is not None else {})}, run.frames)
    return TrainResult(policy=run.parts.policy, eval_return=res["mean"], eval_std=res["std"], normalized_score=score,
                       history=run.history, checkpoint=loop.checkpoint_path,
                       log_dir=str(loop.log_path) if loop.log_path else None, config=run.config, parts=run.parts,
                       eval_returns_by_group=group_means(res),
                       heldout={k: v for k, v in res.items() if "/" not in k},
                       preset=loop.preset.name if loop.preset is not None else None, selected_frames=selected)
