"""Evaluation: ``marl_trl.evaluate``, the held-out protocol every reported figure is measured with, the random and
oracle baselines, episode statistics and aggregate statistics over seeds.

- :mod:`.protocol` — :func:`evaluate`, :func:`heldout_evaluation`, :func:`evaluate_policy`.
- :mod:`.baselines` — the random / oracle baselines of the envs that have an oracle (the oracles live beside their
  env cores in ``envs/core``).
- :mod:`.episodes` — episode returns of batched rollouts and their summaries.
- :mod:`.stats` — IQM and stratified-bootstrap intervals over seeds (:func:`aggregate`).
- :mod:`.sweep_report` — what a grid of runs reports: IQM per (algorithm, env), curves over seeds, marl-eval JSON.
"""

from . import baselines
from .episodes import EXPLORATIONS, RunningReturns, episode_returns, summarize
from .protocol import HELDOUT_EPISODES, HELDOUT_SEED, evaluate, evaluate_policy, heldout_evaluation
from .stats import aggregate, iqm, stratified_bootstrap_ci

__all__ = ["EXPLORATIONS", "HELDOUT_EPISODES", "HELDOUT_SEED", "RunningReturns", "aggregate", "baselines",
           "episode_returns", "evaluate", "evaluate_policy", "heldout_evaluation", "iqm", "stratified_bootstrap_ci",
           "summarize"]
