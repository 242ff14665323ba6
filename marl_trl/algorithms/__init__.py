"""Algorithms built from TorchRL parts; this package only re-exports (the public API is unchanged).

- :mod:`.parts` — the contract every builder returns (``AlgorithmParts``, ``AlgorithmSpec``) and shared pieces.
- :mod:`.groups` — per-group plans and fixed policies.
- :mod:`.registry` — the explicit ``ALGORITHMS`` dict, compatibility checks, ``build``.
- :mod:`.value` (IQL, VDN, QMIX), :mod:`.successors` (QPLEX, QTRAN, OW-/CW-QMIX, on the value family's config and
  agents), :mod:`.mappo` (MAPPO, IPPO), :mod:`.maddpg` (MADDPG, IDDPG), :mod:`.masac` (MASAC, ISAC),
  :mod:`.coma` (COMA): one family each, its config beside its builders.

>>> from marl_trl.algorithms import list_algorithms
>>> list_algorithms()  # doctest: +NORMALIZE_WHITESPACE
['coma', 'cw_qmix', 'iddpg', 'ippo', 'iql', 'isac', 'maddpg', 'mappo', 'masac', 'ow_qmix', 'qmix', 'qplex', 'qtran',
 'vdn']
"""

from ..nn import AgentIdEncoder, AgentNet, CentralNet, GumbelSoftmaxAction
from .base import AlgorithmParts, AlgorithmSpec, action_space_of, make_optimizer, sum_losses
from .groups import FIXED_POLICIES, is_fixed, make_fixed_policy
from .maddpg import DDPGConfig, build_iddpg, build_maddpg
from .mappo import PPOConfig, build_ippo, build_mappo
from .registry import (
    ALGORITHMS,
    build,
    check_compatible,
    default_config,
    get_spec,
    list_algorithms,
    policy_from_checkpoint,
    register_algorithm,
    resolve_algorithm,
    resolve_preset,
)
from .value import ValueConfig, build_iql, build_qmix, build_vdn, make_q_policy, make_target_updater

__all__ = ["ALGORITHMS", "FIXED_POLICIES", "AgentIdEncoder", "AgentNet", "AlgorithmParts", "AlgorithmSpec",
           "CentralNet", "DDPGConfig", "GumbelSoftmaxAction", "PPOConfig", "ValueConfig", "action_space_of", "build",
           "build_iddpg", "build_ippo", "build_iql", "build_maddpg", "build_mappo", "build_qmix", "build_vdn",
           "check_compatible", "default_config", "get_spec", "is_fixed", "list_algorithms", "make_fixed_policy",
           "make_optimizer", "make_q_policy", "make_target_updater", "policy_from_checkpoint", "register_algorithm",
           "resolve_algorithm", "resolve_preset", "sum_losses"]
