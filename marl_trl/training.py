"""The trainer every algorithm shares: ``marl_trl.train`` and ``marl_trl.evaluate``.

One loop, read top to bottom in :func:`train`: a ``torchrl.collectors.Collector`` runs the exploration policy on the
env; off-policy algorithms store ``parts.process_batch(batch)`` in a ``TensorDictReplayBuffer`` and take
``updates_per_batch`` gradient steps on samples from it; the exploration schedule and target networks advance;
every ``eval_every`` frames the greedy policy is evaluated on a separate env with its own seed; every
``checkpoint_every`` frames a checkpoint is written atomically. Metrics go through ``torchrl.record.loggers``
(``train/episode_return``, ``eval/episode_return``, ``eval/normalized_score``, ``loss/<term>``, ``perf/fps``, ...).

>>> import marl_trl
>>> result = marl_trl.train("vdn", env="two_step", total_frames=256, num_envs=16, frames_per_batch=128,
...                         batch_size=32, buffer_size=256, updates_per_batch=2, eval_episodes=16,
...                         progress=False)
>>> [h["frames"] for h in result.history]
[128, 256]
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, TransformedEnv

from . import baselines
from .algorithms import AlgorithmParts, build, default_config, get_spec, make_optimizer, resolve_algorithm, sum_losses
from .algorithms.common import checkpointable_plan, merge_plan
from .checkpoint import env_signature, load_checkpoint, save_checkpoint
from .environments import list_envs, make_env
from .evaluation import episode_returns, reward_groups, summarize

__all__ = ["TrainResult", "evaluate", "train"]

log = logging.getLogger(__name__)

#: keys of a history record that depend on the machine's speed (left out when comparing runs)
TIMING_KEYS = ("wall_time", "fps", "collect_fps", "update_fps")


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        policy: the greedy policy (a ``TensorDictModule``), usable as ``env.rollout(n, result.policy)``.
        eval_return: mean episode return of the final greedy policy over ``eval_episodes`` (≥100 by default)
            episodes of the eval env (team return; per-agent mean for envs whose agents differ).
        eval_std: standard deviation of those episode returns.
        normalized_score: ``(R − R_random) / (R_oracle − R_random)`` where the env has baselines, else ``None``.
        history: one record per iteration (frames, wall_time, losses, train/eval returns, epsilon, fps, ...).
        checkpoint: path of the final checkpoint (``None`` without ``log_dir``).
        log_dir: where logs, checkpoints and the learning-curve PNG went (``None`` if not kept).
        config: the algorithm config that was trained.
        parts: the built TorchRL parts (loss, policies, target updater), for reuse.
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


# -------------------------------------------------------------------------------------------------- env handling
def _resolve_env(env, num_envs: int, seed: int, env_kwargs: dict, device) -> tuple[EnvBase, str | None]:
    if isinstance(env, str):
        return make_env(env, num_envs=num_envs, seed=seed, device=device, **env_kwargs), env
    if env_kwargs:
        raise ValueError("env_kwargs only apply to a registered env name; configure an EnvBase before passing it.")
    if isinstance(env, EnvBase):
        return env, None
    if callable(env):
        built = env()
        if not isinstance(built, EnvBase):
            raise TypeError(f"env factory must return a TorchRL EnvBase, got {type(built).__name__}.")
        return built, None
    raise TypeError(f"env must be a registered name ({list_envs()}), a TorchRL EnvBase or a factory of one; "
                    f"got {type(env).__name__}.")


# ------------------------------------------------------------------------------------------------------- metrics
class EpisodeTracker:
    """Per-row running returns over collected batches; yields the returns of episodes that ended (per group)."""

    def __init__(self, env: EnvBase) -> None:
        self.groups = reward_groups(env)
        self.rows = max(1, env.batch_size.numel())
        self.running = {g: torch.zeros(self.rows) for g in self.groups}

    def update(self, batch: TensorDictBase) -> dict[str, list[float]]:
        nxt = batch.get("next")
        done = nxt.get("done").reshape(self.rows, -1)  # [rows, T]
        out: dict[str, list[float]] = {g: [] for g in self.groups}
        for g, key in self.groups.items():
            r = nxt.get(key).reshape(self.rows, done.shape[1], -1).float().mean(-1)  # [rows, T]
            run = self.running[g]
            for t in range(done.shape[1]):
                run += r[:, t]
                d = done[:, t]
                if d.any():
                    out[g].extend(run[d].tolist())
                    run[d] = 0.0
        return out


def _make_logger(kind: str | None, log_dir: str | None):
    if log_dir is None or kind in (None, "none", ""):
        return None
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    if kind == "csv":
        return CSVLogger(exp_name="logs", log_dir=log_dir)
    if kind == "tensorboard":
        return TensorboardLogger(exp_name="tensorboard", log_dir=log_dir)
    raise ValueError(f"logger must be 'csv', 'tensorboard' or None, got {kind!r}.")


def _log(logger, record: dict, frames: int) -> None:
    if logger is None:
        return
    for name, value in record.items():
        if "/" in name and isinstance(value, (int, float)) and math.isfinite(value):
            logger.log_scalar(name, float(value), step=frames)


def plot_learning_curve(history: list[dict], path: Path, title: str, baseline: dict | None = None) -> Path | None:
    """Save eval return vs frames (with random/oracle lines where known) as a PNG; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [(h["frames"], h["eval/episode_return"]) for h in history if "eval/episode_return" in h]
    train_pts = [(h["frames"], h["train/episode_return"]) for h in history if "train/episode_return" in h]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    if train_pts:
        ax.plot(*zip(*train_pts), color="0.7", lw=1, label="train (exploring)")
    if pts:
        ax.plot(*zip(*pts), marker="o", ms=3, label="eval (greedy)")
    if baseline:
        ax.axhline(baseline["random"], color="tab:red", ls="--", label=f"random {baseline['random']:.1f}")
        ax.axhline(baseline["oracle"], color="tab:green", ls="--", label=f"oracle {baseline['oracle']:.1f}")
    ax.set_xlabel("frames")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------------- updates
def _check_finite(loss_td: TensorDictBase, iteration: int, algorithm: str) -> None:
    for k, v in loss_td.items():
        if isinstance(k, str) and k.startswith("loss") and not torch.isfinite(v).all():
            raise FloatingPointError(f"{algorithm}: loss term {k!r} is {v.item()} at iteration {iteration}; training "
                                     f"stopped (the last good checkpoint is kept). Lower lr or clip gradients.")


def _nonfinite_parameters(parts: AlgorithmParts) -> list[str]:
    return [f"{g}/{n}" if g else n for g, loss in parts.losses().items() for n, p in loss.named_parameters()
            if not torch.isfinite(p).all()]


def _collect(collector, parts: AlgorithmParts, iteration: int):
    """Yield the collector's batches; stop with a ``FloatingPointError`` naming the entry and the iteration when the
    policy's outputs (or anything else collected) are not finite.

    A policy that emits NaN usually fails inside the collector already (a distribution refusing NaN logits, the env
    refusing NaN actions); that error is re-raised as a ``FloatingPointError`` when the networks hold non-finite
    parameters, so the message says where the NaN came from. ``iteration`` counts the iterations done before.
    """
    batches = iter(collector)
    while True:
        iteration += 1
        try:
            batch = next(batches)
        except StopIteration:
            return
        except (ValueError, RuntimeError) as exc:
            bad = _nonfinite_parameters(parts)
            if bad:
                raise FloatingPointError(f"{parts.name}: the policy's outputs are not finite at iteration "
                                         f"{iteration}: parameters {bad[:4]} hold NaN/inf; training stopped, "
                                         f"the last good checkpoint is kept.") from exc
            raise
        for key, value in batch.items(True, True):
            if value.is_floating_point() and not torch.isfinite(value).all():
                raise FloatingPointError(f"{parts.name}: the collected batch holds non-finite values in {key!r} at "
                                         f"iteration {iteration} (policy outputs or observations); training "
                                         f"stopped before the update, the last good checkpoint is kept.")
        yield batch


def _gradient_step(parts: AlgorithmParts, optimizer, cfg, sample: TensorDictBase, totals: dict,
                   iteration: int) -> None:
    """One optimiser step of ``parts``' loss(es) on ``sample``; accumulates the logged terms into ``totals``."""
    params = list(parts.parameters())
    losses = []
    for g, loss_module in parts.losses().items():
        loss_td = loss_module(sample)
        _check_finite(loss_td, iteration, f"{parts.name}{'/' + g if g else ''}")
        losses.append(sum_losses(loss_td, parts.loss_keys))
        for k, v in loss_td.items():
            if isinstance(k, str) and k.startswith("loss"):
                name = f"{k}/{g}" if g else k
                totals[name] = totals.get(name, 0.0) + float(v.detach())
    optimizer.zero_grad(set_to_none=True)
    sum(losses).backward()
    max_norm = getattr(cfg, "max_grad_norm", None)
    grad_norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm if max_norm is not None else math.inf))
    if not math.isfinite(grad_norm):
        # clipping a non-finite gradient would write NaN into every parameter and the policy's outputs
        raise FloatingPointError(f"{parts.name}: the gradient norm is {grad_norm} at iteration {iteration} (every "
                                 f"loss term was finite); training stopped before the optimiser step, the last good "
                                 f"checkpoint is kept. Lower lr or clip gradients.")
    if max_norm is not None:
        totals["grad_norm"] = totals.get("grad_norm", 0.0) + grad_norm
    optimizer.step()
    if parts.target_updater is not None:
        parts.target_updater.step()
    totals["_n"] = totals.get("_n", 0) + 1


def _update(parts: AlgorithmParts, processed: TensorDictBase, buffer, optimizer, cfg, iteration: int,
            device) -> dict[str, float]:
    """Off-policy: store the batch, take ``updates_per_batch`` steps on replay samples. On-policy: ``num_epochs``
    passes of shuffled minibatches of ``minibatch_size`` over the batch just collected."""
    totals: dict[str, float] = {}
    if buffer is not None:
        buffer.extend(processed.reshape(-1).to(device))
        for _ in range(cfg.updates_per_batch):
            _gradient_step(parts, optimizer, cfg, buffer.sample(), totals, iteration)
    else:
        data = processed.reshape(-1).to(device)
        n, mb = data.numel(), min(cfg.minibatch_size, data.numel())
        for _ in range(cfg.num_epochs):
            perm = torch.randperm(n, device=data.device)
            for start in range(0, n - mb + 1, mb):
                _gradient_step(parts, optimizer, cfg, data[perm[start:start + mb]], totals, iteration)
    steps = max(1, totals.pop("_n", 1))
    return {f"loss/{k}": v / steps for k, v in totals.items()}


def _epsilon(parts: AlgorithmParts) -> float | None:
    eps = getattr(parts.exploration_module, "eps", None)
    return None if eps is None else float(eps)


# ------------------------------------------------------------------------------------------------------ training
def train(algorithm: str | Mapping[str, str], env=None, total_frames: int = 300_000, seed: int = 0,
          num_envs: int = 64, log_dir: str | os.PathLike | None = None, env_kwargs: dict | None = None, *,
          eval_every: int | None = None, eval_episodes: int = 100, eval_seed: int = 123,
          eval_env: EnvBase | None = None, checkpoint_every: int | None = None, logger: str | None = "csv",
          progress: bool = True, resume: str | os.PathLike | None = None, device="cpu",
          callback: Callable[[dict], None] | None = None, **overrides) -> TrainResult:
    """Train ``algorithm`` on ``env`` and return the greedy policy, its evaluation and the run's history.

    Args:
        algorithm: a registered algorithm (``marl_trl.list_algorithms()``), or for the actor-critic families a
            per-group mapping ``{group: algorithm, "random", a checkpoint path or a policy module}``: e.g.
            ``{"adversaries": "mappo", "agents": "random"}`` trains the adversaries against uniformly random prey
            (see ``marl_trl.algorithms.resolve_algorithm``).
        env: a registered env name (default ``"navigation"``, or the checkpoint's env when resuming), a TorchRL
            ``EnvBase`` with group keys (e.g. ``marl_trl.wrap_pettingzoo(...)``)
            or a zero-argument factory of one.
        total_frames: env transitions to collect in total (one step of ``num_envs`` envs is ``num_envs`` frames).
        seed: seeds torch, the env and the replay-buffer sampling; same seed on CPU, same history.
        num_envs: batch size of a registered env.
        log_dir: where the CSV/TensorBoard logs, checkpoints and the learning-curve PNG go; ``None`` keeps nothing.
        env_kwargs: arguments of a registered env (its card lists them).
        eval_every: frames between greedy evaluations (default: ten evaluations per run).
        eval_episodes: episodes of every evaluation, all run at once on a batched eval env.
        eval_seed: seed of the eval env (separate from the training env).
        eval_env: env for evaluation when ``env`` is not a registered name; without it, only the final
            evaluation runs, on the training env after collection ends.
        checkpoint_every: frames between checkpoints (default: five per run); the last one is always written.
        logger: ``"csv"`` (default), ``"tensorboard"`` or ``None``.
        progress: show a tqdm progress bar.
        resume: a checkpoint path; continues that run (frames, epsilon, networks, optimiser, RNG, curve) up to
            ``total_frames``. The algorithm, config and env come from the checkpoint.
        device: device of the networks and losses; the numpy env stays on the CPU.
        callback: called with every history record (e.g. to stop early by raising).
        **overrides: fields of the algorithm's config (``marl_trl.default_config(algorithm)`` lists them).

    Raises:
        ValueError: bad hyper-parameters, an algorithm that cannot handle the env, or a bad checkpoint.
        TypeError: an unknown override (the message lists the valid fields).
    """
    name, plan = resolve_algorithm(algorithm)
    spec = get_spec(name)
    env_kwargs = dict(env_kwargs or {})
    ckpt = None
    if resume is not None:
        ckpt = load_checkpoint(resume)
        if ckpt["algorithm"] != spec.name:
            raise ValueError(f"checkpoint {resume} was written by algorithm {ckpt['algorithm']!r}, not {spec.name!r}; "
                             f"resume it with marl_trl.train({ckpt['algorithm']!r}, resume=...).")
        if overrides:
            raise ValueError(f"a resumed run keeps its config; drop the overrides {sorted(overrides)}.")
        stored = ckpt["config"].get("group_algorithms")
        if plan and checkpointable_plan(plan) != stored:
            raise ValueError(f"checkpoint {resume} was trained with the per-group plan {stored}, not "
                             f"{checkpointable_plan(plan)}.")
        cfg = spec.config_cls(**{**ckpt["config"], **({"group_algorithms": plan} if plan else {})})
        if ckpt["env_name"] is not None and (env is None or isinstance(env, str)):
            if env is not None and env != ckpt["env_name"]:
                raise ValueError(f"checkpoint {resume} is for env {ckpt['env_name']!r}, not {env!r}.")
            env, env_kwargs = ckpt["env_name"], {**ckpt["env_kwargs"], **env_kwargs}
        seed, num_envs = ckpt["seed"], ckpt["num_envs"]
        log_dir = log_dir if log_dir is not None else str(Path(resume).parent)
    else:
        cfg = default_config(spec.name, **(merge_plan(overrides, plan) if plan else overrides))
    for arg, value in (("total_frames", total_frames), ("num_envs", num_envs), ("eval_episodes", eval_episodes)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{arg} must be an int >= 1, got {value!r}.")
    if total_frames < cfg.frames_per_batch:
        raise ValueError(f"total_frames ({total_frames}) must be at least frames_per_batch ({cfg.frames_per_batch}); "
                         f"lower frames_per_batch or train longer.")

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    if env is None:
        env = "navigation"
    train_env, env_name = _resolve_env(env, num_envs, seed, env_kwargs, "cpu")
    if env_name is None:
        train_env.set_seed(seed)  # a registered env is seeded at construction; a given one is seeded here
    parts = build(spec.name, train_env, cfg)  # checks compatibility before building anything
    parts = _to_device(parts, device)
    if ckpt is not None:
        sig = env_signature(train_env)
        if sig != ckpt["env_signature"]:
            raise ValueError(f"checkpoint {resume} was trained on an env with layout {ckpt['env_signature']}, "
                             f"but this env has {sig}.")
    optimizer = make_optimizer(parts, cfg)

    eval_every = eval_every or max(cfg.frames_per_batch, total_frames // 10)
    checkpoint_every = checkpoint_every or max(cfg.frames_per_batch, total_frames // 5)
    if env_name is not None:
        eval_env = make_env(env_name, num_envs=eval_episodes, seed=eval_seed, **env_kwargs)
    baseline = None
    if env_name in baselines.ORACLE_ENVS:
        baseline = baselines.baseline_returns(env_name, **{k: v for k, v in env_kwargs.items()
                                                           if k != "observe_agents"})

    frames, iteration, history, wall_offset = 0, 0, [], 0.0
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device),
                                    batch_size=cfg.batch_size) if not parts.on_policy else None
    if ckpt is not None:
        frames, iteration, history = ckpt["frames"], ckpt["iteration"], list(ckpt["history"])
        wall_offset = history[-1]["wall_time"] if history else 0.0
        _load_state(parts, optimizer, ckpt, train_env, buffer, path=resume)

    log_path = Path(log_dir) if log_dir is not None else None
    if log_path is not None:
        log_path.mkdir(parents=True, exist_ok=True)
    metrics_logger = _make_logger(logger, str(log_path) if log_path else None)
    tracker = EpisodeTracker(train_env)
    remaining = total_frames - frames
    ckpt_path = str(log_path / "checkpoint.pt") if log_path else None
    next_eval = (frames // eval_every + 1) * eval_every
    next_ckpt = (frames // checkpoint_every + 1) * checkpoint_every

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total_frames, initial=frames, unit="fr", desc=f"{spec.name}:{env_name or 'env'}",
                   dynamic_ncols=True)
    start = time.perf_counter()
    recent: list[float] = []
    if remaining > 0:
        collect_env = TransformedEnv(train_env, parts.env_transform) if parts.env_transform is not None else train_env
        collector = Collector(collect_env, parts.exploration_policy, frames_per_batch=cfg.frames_per_batch,
                              total_frames=remaining, device="cpu", storing_device="cpu",
                              policy_device=device if device != "cpu" else None,
                              auto_register_policy_transforms=False)
        t_iter = time.perf_counter()
        try:
            for batch in _collect(collector, parts, iteration):
                t_collected = time.perf_counter()
                n = batch.numel()
                frames += n
                iteration += 1
                record: dict[str, Any] = {"iteration": iteration, "frames": frames}
                ended = tracker.update(batch)
                first = next(iter(ended))
                if ended[first]:
                    recent = (recent + ended[first])[-100:]
                    record["train/episode_return"] = float(np.mean(ended[first]))
                    for g, rets in ended.items():
                        if len(ended) > 1 and rets:
                            record[f"train/episode_return/{g}"] = float(np.mean(rets))
                processed = parts.process_batch(batch)
                record.update(_update(parts, processed, buffer, optimizer, cfg, iteration, device))
                if parts.exploration_module is not None:
                    parts.exploration_module.step(n)
                eps = _epsilon(parts)
                if eps is not None:
                    record["train/epsilon"] = eps
                t_done = time.perf_counter()
                record["collect_fps"] = n / max(t_collected - t_iter, 1e-9)
                record["fps"] = n / max(t_done - t_iter, 1e-9)
                record["perf/fps"] = record["fps"]
                record["perf/collect_fps"] = record["collect_fps"]
                if eval_env is not None and (frames >= next_eval or frames >= total_frames):
                    res = _evaluate_policy(parts.policy, eval_env, eval_episodes, eval_seed)
                    record["eval/episode_return"] = res["mean"]
                    if env_name in baselines.ORACLE_ENVS:
                        record["eval/normalized_score"] = _score(baseline, res["mean"])
                    next_eval = (frames // eval_every + 1) * eval_every
                record["wall_time"] = wall_offset + time.perf_counter() - start
                history.append(record)
                _log(metrics_logger, record, frames)
                if callback is not None:
                    callback(record)
                if bar is not None:
                    bar.update(n)
                    post = {"fps": f"{record['fps']:.0f}"}
                    if recent:
                        post["ret"] = f"{np.mean(recent):.2f}"
                    if eps is not None:
                        post["eps"] = f"{eps:.2f}"
                    if "eval/episode_return" in record:
                        post["eval"] = f"{record['eval/episode_return']:.2f}"
                    bar.set_postfix(post)
                if ckpt_path and (frames >= next_ckpt or frames >= total_frames):
                    bad = _nonfinite_parameters(parts)
                    if bad:  # never overwrite the last good checkpoint with broken networks
                        raise FloatingPointError(f"{spec.name}: parameters {bad[:4]} hold NaN/inf at iteration "
                                                 f"{iteration}; training stopped, the last good checkpoint is kept.")
                    save_checkpoint(ckpt_path, _state(spec.name, cfg, parts, optimizer, frames, iteration, history,
                                                      env_name, env_kwargs, seed, num_envs, train_env, buffer))
                    next_ckpt = (frames // checkpoint_every + 1) * checkpoint_every
                t_iter = time.perf_counter()
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()

    final_env = eval_env if eval_env is not None else train_env
    res = _evaluate_policy(parts.policy, final_env, eval_episodes, eval_seed)
    score = _score(baseline, res["mean"]) if baseline else None
    if log_path is not None:
        plot_learning_curve(history, log_path / "learning_curve.png",
                            f"{spec.name} on {env_name or type(train_env).__name__}"
                            + "".join(f", {k}={v}" for k, v in env_kwargs.items()), baseline)
        if metrics_logger is not None:
            _log(metrics_logger, {"final/eval_return": res["mean"], **({"final/normalized_score": score}
                                                                      if score is not None else {})}, frames)
    return TrainResult(policy=parts.policy, eval_return=res["mean"], eval_std=res["std"], normalized_score=score,
                       history=history, checkpoint=ckpt_path, log_dir=str(log_path) if log_path else None,
                       config=cfg, parts=parts,
                       eval_returns_by_group={k[5:]: v for k, v in res.items() if k.startswith("mean/")})


def _score(baseline: dict | None, value: float) -> float | None:
    if not baseline:
        return None
    return (value - baseline["random"]) / (baseline["oracle"] - baseline["random"])


def _to_device(parts: AlgorithmParts, device) -> AlgorithmParts:
    if str(device) == "cpu":
        return parts
    for loss in parts.losses().values():
        loss.to(device)
    parts.exploration_policy.to(device)
    return parts


def _evaluate_policy(policy, env: EnvBase, episodes: int, seed: int) -> dict:
    return summarize(episode_returns(env, policy, episodes, seed=seed))


# --------------------------------------------------------------------------------------------------- checkpoints
def _config_dict(cfg) -> dict:
    """The config as plain values for a checkpoint; policy modules in a per-group plan become a placeholder."""
    out = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    if out.get("group_algorithms"):
        out["group_algorithms"] = checkpointable_plan(out["group_algorithms"])
    return out


def _state(algorithm, cfg, parts, optimizer, frames, iteration, history, env_name, env_kwargs, seed, num_envs,
           env, buffer) -> dict:
    core = getattr(env, "core", None)
    state = {
        "algorithm": algorithm,
        "config": _config_dict(cfg),
        "env_name": env_name,
        "env_kwargs": dict(env_kwargs),
        "env_signature": env_signature(env),
        "seed": seed,
        "num_envs": num_envs,
        "frames": frames,
        "iteration": iteration,
        "history": history,
        "losses": {g: loss.state_dict() for g, loss in parts.losses().items()},
        "optimizer": optimizer.state_dict(),
        "exploration": parts.exploration_module.state_dict() if parts.exploration_module is not None else {},
        "target_counter": getattr(parts.target_updater, "counter", None),
        "torch_rng": torch.get_rng_state(),
        "env_rng": core.rng.bit_generator.state if core is not None else None,
    }
    if buffer is not None and len(buffer):
        state["buffer"] = buffer.state_dict()
    return state


def _load_losses(parts: AlgorithmParts, ckpt: dict, path) -> None:
    """Load every loss's networks; a checkpoint whose networks do not fit the rebuilt ones is a ``ValueError``.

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
                problem = (f"missing {missing[:3]}, unexpected {unexpected[:3]}, other shapes {shapes[:3]}")
        if problem is None:
            try:
                loss.load_state_dict(got)
            except (KeyError, RuntimeError) as exc:
                problem = str(exc).splitlines()[0][:300]
        if problem is not None:
            raise ValueError(f"checkpoint {path}: the stored networks of {ckpt['algorithm']!r} (group {g!r}) do not "
                             f"fit the ones its config builds now (written by another marl-trl version or config?): "
                             f"{problem}.")


def _load_state(parts: AlgorithmParts, optimizer, ckpt: dict, env: EnvBase, buffer, path="checkpoint") -> None:
    _load_losses(parts, ckpt, path)
    optimizer.load_state_dict(ckpt["optimizer"])
    if parts.exploration_module is not None and ckpt["exploration"]:
        parts.exploration_module.load_state_dict(ckpt["exploration"])
    if ckpt.get("target_counter") is not None and hasattr(parts.target_updater, "counter"):
        parts.target_updater.counter = ckpt["target_counter"]
    torch.set_rng_state(ckpt["torch_rng"])
    core = getattr(env, "core", None)
    if core is not None and ckpt.get("env_rng") is not None:
        core.rng.bit_generator.state = ckpt["env_rng"]
        core.reset()
    if buffer is not None and "buffer" in ckpt:
        buffer.load_state_dict(ckpt["buffer"])


# ---------------------------------------------------------------------------------------------------- evaluation
def evaluate(policy_or_checkpoint, env=None, episodes: int = 100, seed: int = 123,
             env_kwargs: dict | None = None) -> dict:
    """Mean and std of the greedy policy's episode return over ``episodes`` episodes (run at once).

    Args:
        policy_or_checkpoint: a TorchRL policy module or the path of a marl-trl checkpoint (its algorithm, config
            and env are rebuilt from it; ``env`` then defaults to the checkpoint's env).
        env: a registered env name or a TorchRL ``EnvBase``; default: the checkpoint's env, else ``"navigation"``.
        episodes: number of episodes.
        seed: seed of the evaluation env.
        env_kwargs: arguments of a registered env.

    Returns:
        ``{"mean", "std", "episodes", "normalized_score", "mean/<group>", "std/<group>"}``.
    """
    env_kwargs = dict(env_kwargs or {})
    if isinstance(policy_or_checkpoint, (str, os.PathLike)):
        ckpt = load_checkpoint(policy_or_checkpoint)
        if ckpt["env_name"] is not None and (env is None or env == ckpt["env_name"]):
            env, env_kwargs = ckpt["env_name"], {**ckpt["env_kwargs"], **env_kwargs}
        env = "navigation" if env is None else env
        policy, _ = policy_from_checkpoint(ckpt, env if isinstance(env, EnvBase) else
                                           make_env(env, num_envs=1, **env_kwargs), path=policy_or_checkpoint)
    else:
        policy = policy_or_checkpoint
    if env is None:
        env = "navigation"
    if isinstance(env, str):
        env_name = env
        env = make_env(env, num_envs=episodes, seed=seed, **env_kwargs)
    else:
        env_name = getattr(getattr(env, "core", None), "name", None)
    out = _evaluate_policy(policy, env, episodes, seed)
    out["normalized_score"] = None
    if env_name in baselines.ORACLE_ENVS:
        out["normalized_score"] = baselines.normalized_score(env_name, out["mean"], **env_kwargs)
    return out


def policy_from_checkpoint(ckpt: dict, env: EnvBase, path="checkpoint") -> tuple[TensorDictModuleBase, AlgorithmParts]:
    """Rebuild the greedy policy stored in a loaded checkpoint, for an env of the same layout."""
    spec = get_spec(ckpt["algorithm"])
    sig = env_signature(env)
    if sig != ckpt["env_signature"]:
        raise ValueError(f"checkpoint {path} was trained on an env with layout {ckpt['env_signature']}, "
                         f"but the evaluation env has {sig}.")
    parts = build(spec.name, env, spec.config_cls(**ckpt["config"]))
    _load_losses(parts, ckpt, path)
    return parts.policy, parts
