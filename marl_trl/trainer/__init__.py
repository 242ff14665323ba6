"""The trainer every algorithm shares: :func:`train`, its run settings (:class:`RunConfig`) and its parts.

- :mod:`.sweeps` — :func:`sweep`: a grid of (algorithm, env, seed) runs and its summary.
- :mod:`.training` — :func:`train` and :class:`TrainResult`: resolve, build, loop, finish.
- :mod:`.settings` — :class:`RunConfig` (every run option, validated once) and what a call resolves to.
- :mod:`.loop` — what the loop holds besides the run state (where and when to evaluate, log, checkpoint).
- :mod:`.state` — :class:`RunState`, what a run carries between iterations and into a checkpoint.
- :mod:`.collection` — the collection backends (one collector, TorchRL's multi-process collectors, Ray).
- :mod:`.updates` — replay buffers and the off-/on-policy update steps.
- :mod:`.offline` — fitting a loss on a fixed dataset.
- :mod:`.reporting` — loggers, the progress bar and the learning-curve plot.
- :mod:`.run_report` — a run folder's one-page ``report.md`` (:func:`~.run_report.write_report`).
"""

from .settings import RunConfig
from .state import RunState
from .sweeps import sweep
from .training import TrainResult, train

__all__ = ["RunConfig", "RunState", "TrainResult", "sweep", "train"]
