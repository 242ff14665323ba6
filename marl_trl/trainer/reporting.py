"""What a run shows: metrics through ``torchrl.record.loggers`` (CSV, TensorBoard, Weights & Biases or a given
``Logger``), the learning-curve PNG, and the TorchRL chatter a normal run keeps out of the user's terminal. Nothing
here trains or evaluates."""

from __future__ import annotations

import contextlib
import logging
import math
import os
from pathlib import Path

__all__ = ["close_logger", "log_scalars", "make_logger", "plot_learning_curve", "quiet_torchrl", "show_progress"]


def make_logger(kind, log_dir: str | None):
    """The run's logger: a given ``torchrl.record.loggers.Logger`` instance as it is; else a TorchRL ``CSVLogger``
    (``kind="csv"``), ``TensorboardLogger`` (``"tensorboard"``) or ``WandbLogger`` (``"wandb"``) under ``log_dir``,
    or ``None`` (no ``kind`` or no ``log_dir``).

    The W&B run is named after the run folder, in project ``$WANDB_PROJECT`` (default ``marl-trl``), and follows
    W&B's own settings: ``WANDB_MODE=offline`` keeps it on disk (``<log_dir>/wandb/offline-run-*``, no network;
    ``wandb sync`` uploads it later). wandb is imported only here, so marl_trl imports without it."""
    if kind is not None and not isinstance(kind, str):
        from torchrl.record.loggers import Logger  # imports ray: only when a logger object is given

        if not isinstance(kind, Logger):
            raise TypeError(f"logger must be a name ('csv', 'tensorboard', 'wandb'), None or a "
                            f"torchrl.record.loggers.Logger instance, got {type(kind).__name__}.")
        return kind
    if log_dir is None or kind in (None, "none", ""):
        return None
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    if kind == "csv":
        return CSVLogger(exp_name="logs", log_dir=log_dir)
    if kind == "tensorboard":
        return TensorboardLogger(exp_name="tensorboard", log_dir=log_dir)
    if kind == "wandb":
        return _wandb_logger(log_dir)
    raise ValueError(f"logger must be 'csv', 'tensorboard', 'wandb', None or a torchrl.record.loggers.Logger "
                     f"instance, got {kind!r}.")


def _wandb_logger(log_dir: str):
    try:
        import wandb  # noqa: F401  (TorchRL's WandbLogger imports it lazily; say how to install it here)
    except ImportError as exc:
        raise ImportError(f"logger='wandb' needs the wandb package, which is not installed ({exc}); install it with "
                          f"`pip install 'marl-trl[wandb]'` (or `pip install wandb`), or use logger='csv'.") from exc
    from torchrl.record.loggers import WandbLogger

    # reinit="create_new": every run of a process (a sweep's) is its own W&B run, not the still-open previous one
    return WandbLogger(exp_name=Path(log_dir).name, save_dir=log_dir,
                       project=os.environ.get("WANDB_PROJECT", "marl-trl"), reinit="create_new")


def close_logger(logger, given) -> None:
    """End ``logger`` when the run made it (a W&B run finishes, TensorBoard's event files close); a ``Logger``
    instance the caller ``given`` stays open: it is theirs."""
    if logger is None or logger is given:
        return
    close = getattr(logger, "shutdown", None)  # TorchRL >= 0.15; older releases: the experiment's own finish/close
    if close is None:
        experiment = getattr(logger, "experiment", None)
        close = getattr(experiment, "finish", None) or getattr(experiment, "close", None)
    if close is not None:
        close()


def show_progress(bar, record: dict, recent: list) -> None:
    """Move the tqdm ``bar`` to the record's frames; show fps, the mean of the ``recent`` training returns, epsilon
    and the last evaluation's return where the record has them."""
    bar.update(record["frames"] - bar.n)
    post = {"fps": f"{record['perf/fps']:.0f}"}
    if recent:
        post["ret"] = f"{sum(recent) / len(recent):.2f}"
    if "train/epsilon" in record:
        post["eps"] = f"{record['train/epsilon']:.2f}"
    if "eval/episode_return" in record:
        post["eval"] = f"{record['eval/episode_return']:.2f}"
    bar.set_postfix(post)


def log_scalars(logger, record: dict, frames: int) -> None:
    """Log every finite numeric entry of ``record`` whose name is namespaced (``"train/..."``, ``"loss/..."``)."""
    if logger is None:
        return
    for name, value in record.items():
        if "/" in name and isinstance(value, (int, float)) and math.isfinite(value):
            logger.log_scalar(name, float(value), step=frames)


def plot_learning_curve(history: list[dict], path: Path, title: str, baseline: dict | None = None) -> Path:
    """Save eval return vs frames (with random/oracle lines where known) as a PNG; returns the path."""
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend, a third of the time

    pts = [(h["frames"], h["eval/episode_return"]) for h in history if "eval/episode_return" in h]
    train_pts = [(h["frames"], h["train/episode_return"]) for h in history if "train/episode_return" in h]
    fig = Figure(figsize=(6, 4), dpi=100)
    ax = fig.subplots()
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
    if ax.get_legend_handles_labels()[0]:  # a run with no episode ended and no evaluation has nothing to label
        ax.legend(loc="lower right", fontsize=8)
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.12, top=0.92)  # fixed margins: one draw, not two
    fig.savefig(path)
    return path


class _DropStorageInit(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Initialized LazyTensorStorage")


@contextlib.contextmanager
def quiet_torchrl():
    """Within the block, drop TorchRL's ``Initialized LazyTensorStorage ...`` INFO line (printed at every first
    replay-buffer write); every other TorchRL message still shows."""
    torchrl_logger, dropper = logging.getLogger("torchrl"), _DropStorageInit()
    torchrl_logger.addFilter(dropper)
    try:
        yield
    finally:
        torchrl_logger.removeFilter(dropper)
