"""VDN: value decomposition networks (Sunehag et al. 2017) — ``Q_tot = Σ_i Q_i`` trained on the team reward, TorchRL's
``QMixerLoss`` with its ``VDNMixer`` (with ``double_q``, the default, our
:class:`~marl_trl.objectives.DoubleQMixerLoss` subclass of it).

>>> from marl_trl import envs
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("navigation", num_envs=2, seed=0)
>>> parts = build("vdn", env, hidden_sizes=(8,), double_q=False)
>>> type(parts.loss).__name__, type(parts.loss.mixer_network.module).__name__
('QMixerLoss', 'VDNMixer')
>>> type(build("vdn", env, hidden_sizes=(8,)).loss).__name__
'DoubleQMixerLoss'

References:
    Sunehag et al., Value-Decomposition Networks for cooperative multi-agent learning, 2017.
    https://arxiv.org/abs/1706.05296
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.envs import EnvBase
from torchrl.modules.models.multiagent import VDNMixer

from ..environments import group_map
from .base import AlgorithmParts, AlgorithmSpec
from .qlearning import DoubleQFields, QLearningConfig, build_mixed, only_group

__all__ = ["SPECS", "VDNConfig", "build_vdn"]


@dataclass(frozen=True)
class VDNConfig(QLearningConfig, DoubleQFields):
    """Hyper-parameters of VDN (:class:`~marl_trl.algorithms.qlearning.QLearningConfig`'s fields and ``double_q``)."""

    def validate(self) -> None:
        super().validate()
        self.check_double_q()


def build_vdn(env: EnvBase, cfg: VDNConfig) -> AlgorithmParts:
    """VDN: ``QMixerLoss`` with ``VDNMixer`` (``Q_tot = sum_i Q_i``) on the agent-mean team reward.

    >>> from marl_trl import envs
    >>> parts = build_vdn(envs.make_env("navigation", num_envs=2, seed=0), VDNConfig(hidden_sizes=(8,)))
    >>> type(parts.loss.mixer_network.module).__name__
    'VDNMixer'
    """
    g = only_group(env)
    n_agents = len(group_map(env)[g])
    return build_mixed(env, cfg, VDNMixer(n_agents=n_agents, device=env.device), [(g, "chosen_action_value")])


#: the registry entries of this file (read by :mod:`marl_trl.algorithms.registry`)
SPECS = (AlgorithmSpec(name="vdn", config_cls=VDNConfig, builder=build_vdn, action_spaces=frozenset({"discrete"}),
                       action_masks=True,
                       needs_root_done=True, description="value decomposition networks (QMixerLoss + VDNMixer)"),)
