"""marl-trl: multi-agent reinforcement learning on TorchRL.

Batched numpy multi-agent environments (:mod:`envs`) exposed as TorchRL ``EnvBase``; value-decomposition and
actor-critic algorithms assembled from TorchRL's own losses, collectors and replay buffers.

>>> import marl_trl
>>> "navigation" in marl_trl.list_envs()
True
"""

from __future__ import annotations

from . import algorithms
from .algorithms import build, default_config, list_algorithms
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
from .trainer.training import TrainResult, train

__all__ = ["LeagueResult", "TrainResult", "algorithms", "baselines", "build", "cap_episodes", "default_config",
           "default_group_map", "episode_limit", "evaluate", "heldout_evaluation", "league", "list_presets",
           "list_algorithms", "list_envs", "make_env", "mpe2_module", "recurrent_env", "train", "wrap_pettingzoo"]
__version__ = "0.1.0"
