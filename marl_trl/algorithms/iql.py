"""IQL: independent Q-learning (Tan 1993) — every agent learns its own Q-values from its own reward, TorchRL's
``DQNLoss`` run over the agent dimension.

Every agent has its own TD target from its own reward ``("next", g, "reward") [*B, n_agents, 1]`` and the per-agent
done flags; the Q-network is :func:`marl_trl.nn.make_q_policy`'s (shared or per-agent, MLP, GRU or communicating).

>>> from marl_trl import envs
>>> from marl_trl.algorithms import build
>>> parts = build("iql", envs.make_env("navigation", num_envs=2, seed=0), hidden_sizes=(8,))
>>> sorted(parts.loss.tensor_keys.reward), parts.loss.action_space
(['agents', 'reward'], 'categorical')

References:
    Tan, Multi-agent reinforcement learning: independent vs. cooperative agents, ICML 1993.
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose
from torchrl.objectives import DQNLoss

from ..nn import make_q_policy
from ..transforms import GroupDoneFlags, NStepReturns
from .base import AlgorithmParts, AlgorithmSpec
from .qlearning import DoubleQFields, QLearningConfig, only_group, policy_intermediates, td_steps, value_parts

__all__ = ["IQLConfig", "SPECS", "build_iql"]


@dataclass(frozen=True)
class IQLConfig(QLearningConfig, DoubleQFields):
    """Hyper-parameters of IQL (:class:`~marl_trl.algorithms.qlearning.QLearningConfig`'s fields and ``double_q``)."""

    def validate(self) -> None:
        super().validate()
        self.check_double_q()


def build_iql(env: EnvBase, cfg: IQLConfig) -> AlgorithmParts:
    """Independent Q-learning: ``DQNLoss`` over the agent dimension, per-agent rewards and done flags.

    ``process_batch`` only drops the policy's intermediate keys.

    >>> from marl_trl import envs
    >>> parts = build_iql(envs.make_env("navigation", num_envs=2, seed=0), IQLConfig(hidden_sizes=(8,)))
    >>> sorted(parts.loss.tensor_keys.reward), parts.loss.action_space
    (['agents', 'reward'], 'categorical')
    """
    g = only_group(env)
    policy, egreedy = make_q_policy(env, g, cfg)
    loss = DQNLoss(policy, action_space=env.full_action_spec_unbatched[g, "action"], delay_value=True,
                   loss_function=cfg.loss_function, double_dqn=cfg.double_q)
    # done/terminated at the reward's shape [*B, n, 1], so each agent's target is its own
    loss.set_keys(action=(g, "action"), action_value=(g, "action_value"), value=(g, "chosen_action_value"),
                  reward=(g, "reward"), done=(g, "done"), terminated=(g, "terminated"))
    # per-agent done flags where the env has root ones only (VMAS, LBForaging)
    process_batch = Compose(GroupDoneFlags([g]), policy_intermediates(g),
                            NStepReturns(td_steps(cfg), cfg.gamma, reward_key=(g, "reward")))
    return value_parts(loss, policy, egreedy, cfg, process_batch, env, (g, "reward"))


#: the registry entries of this file (read by :mod:`marl_trl.algorithms.registry`)
SPECS = (AlgorithmSpec(name="iql", config_cls=IQLConfig, builder=build_iql, action_spaces=frozenset({"discrete"}),
                       action_masks=True,
                       description="independent Q-learning (DQNLoss per agent)"),)
