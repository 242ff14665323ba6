"""Algorithms built from TorchRL parts: one file per algorithm, each with its config class, its builder and its
registry entry; the registry on top.

- :mod:`.iql`, :mod:`.vdn`, :mod:`.qmix`, :mod:`.qplex`, :mod:`.qtran`, :mod:`.wqmix` (OW-/CW-QMIX) — the
  value-decomposition family; what they share (the common fields, the plumbing to replayed team-reward data) is
  :mod:`.qlearning`.
- :mod:`.mappo` (MAPPO, IPPO), :mod:`.maddpg` (MADDPG, IDDPG), :mod:`.masac` (MASAC, ISAC), :mod:`.coma` (COMA).
- :mod:`.base` — the contract every builder returns (:class:`AlgorithmParts`, :class:`AlgorithmSpec`).
- :mod:`.groups` — per-group plans and fixed policies.
- :mod:`.registry` — the explicit ``ALGORITHMS`` dict, compatibility checks, :func:`build`, checkpoints' policies.
- :mod:`.export` — policy files: the greedy policy alone (:func:`save_policy`, :func:`load_policy`).

Networks live in :mod:`marl_trl.nn`, the losses TorchRL lacks in :mod:`marl_trl.objectives`.

>>> from marl_trl.algorithms import list_algorithms
>>> list_algorithms()  # doctest: +NORMALIZE_WHITESPACE
['coma', 'cw_qmix', 'iddpg', 'ippo', 'iql', 'isac', 'maddpg', 'mappo', 'masac', 'ow_qmix', 'qmix', 'qplex', 'qtran',
 'vdn']
"""

from ..environments import action_space_of
from .base import AlgorithmParts, AlgorithmSpec, make_optimizer, sum_losses
from .coma import COMAConfig, build_coma
from .export import load_policy, save_policy
from .groups import FIXED_POLICIES, is_fixed, make_fixed_policy
from .iql import IQLConfig, build_iql
from .maddpg import DDPGConfig, build_iddpg, build_maddpg
from .mappo import PPOConfig, build_ippo, build_mappo
from .masac import SACConfig, build_isac, build_masac
from .qlearning import QLearningConfig
from .qmix import QMIXConfig, build_qmix
from .qplex import QPLEXConfig, build_qplex
from .qtran import QTRANConfig, build_qtran
from .registry import (
    ALGORITHMS,
    build,
    check_compatible,
    config_fields,
    config_from_checkpoint,
    default_config,
    get_spec,
    list_algorithms,
    policy_from_checkpoint,
    register_algorithm,
    resolve_algorithm,
    resolve_preset,
)
from .vdn import VDNConfig, build_vdn
from .wqmix import WQMIXConfig, build_cw_qmix, build_ow_qmix

__all__ = ["ALGORITHMS", "FIXED_POLICIES", "AlgorithmParts", "AlgorithmSpec", "COMAConfig", "DDPGConfig", "IQLConfig",
           "PPOConfig", "QLearningConfig", "QMIXConfig", "QPLEXConfig", "QTRANConfig", "SACConfig", "VDNConfig",
           "WQMIXConfig", "action_space_of", "build", "build_coma", "build_cw_qmix", "build_iddpg", "build_ippo",
           "build_iql", "build_isac", "build_maddpg", "build_mappo", "build_masac", "build_ow_qmix", "build_qmix",
           "build_qplex", "build_qtran", "build_vdn", "check_compatible", "config_fields", "config_from_checkpoint",
           "default_config", "get_spec", "is_fixed", "list_algorithms", "load_policy", "make_fixed_policy",
           "make_optimizer", "policy_from_checkpoint", "register_algorithm", "resolve_algorithm", "resolve_preset",
           "save_policy", "sum_losses"]
