"""marl-trl: multi-agent reinforcement learning on TorchRL.

Batched numpy multi-agent environments (:mod:`envs`) exposed as TorchRL ``EnvBase``; value-decomposition and
actor-critic algorithms assembled from TorchRL's own losses, collectors and replay buffers.

Where things live: :mod:`marl_trl.algorithms` (one file per algorithm and its config), :mod:`marl_trl.nn` (every
network and the policy factories), :mod:`marl_trl.objectives` (the losses TorchRL lacks), :mod:`marl_trl.trainer`
(:func:`train`, :func:`sweep` and :class:`RunConfig`), :mod:`marl_trl.evaluation` (:func:`evaluate`, the held-out
protocol, baselines, statistics), :mod:`marl_trl.selfplay` (:func:`league`).

>>> import marl_trl
>>> "navigation" in marl_trl.list_envs()
True
"""

from __future__ import annotations

from . import algorithms
from .algorithms import build, default_config, list_algorithms, load_policy
from .algorithms.describe import describe
from .environments import (
    cap_episodes,
    default_group_map,
    episode_limit,
    list_envs,
    make_env,
    mpe2_module,
    wrap_pettingzoo,
)
from .evaluation import baselines
from .evaluation.protocol import evaluate, heldout_evaluation
from .nn.recurrent import recurrent_env
from .presets import list_presets
from .selfplay.league_play import LeagueResult, league
from .trainer import RunConfig, TrainResult, sweep, train

__all__ = ["LeagueResult", "RunConfig", "TrainResult", "algorithms", "baselines", "build", "cap_episodes", "describe",
           "default_config", "default_group_map", "episode_limit", "evaluate", "heldout_evaluation", "league",
           "list_presets", "list_algorithms", "list_envs", "load_policy", "make_env", "mpe2_module", "recurrent_env",
           "sweep", "train", "wrap_pettingzoo"]
__version__ = "0.1.0"
