"""What a run shows: metrics through ``torchrl.record.loggers`` (CSV or TensorBoard), the learning-curve PNG, and
the TorchRL chatter a normal run keeps out of the user's terminal. Nothing here trains or evaluates."""

from __future__ import annotations

import contextlib
import logging
import math
from pathlib import Path

__all__ = ["log_scalars", "make_logger", "plot_learning_curve", "quiet_torchrl", "show_progress"]


def make_logger(kind: str | None, log_dir: str | None):
    """A TorchRL ``CSVLogger`` (``kind="csv"``) or ``TensorboardLogger`` under ``log_dir``, or ``None``."""
    if log_dir is None or kind in (None, "none", ""):
        return None
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    if kind == "csv":
        return CSVLogger(exp_name="logs", log_dir=log_dir)
    if kind == "tensorboard":
        return TensorboardLogger(exp_name="tensorboard", log_dir=log_dir)
    raise ValueError(f"logger must be 'csv', 'tensorboard' or None, got {kind!r}.")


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
