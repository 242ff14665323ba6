"""``COMALoss``: COMA's counterfactual actor-critic (Foerster et al., AAAI 2018) as a TorchRL ``LossModule``.

Reads sequences ``[*B, T]``: the actor's inputs, ``("agents", "action" | "action_log_prob")``, the critic's inputs,
the team ``("next", "reward" | "done" | "terminated") [*B, T, 1]`` (:class:`marl_trl.transforms.TeamReward`);
writes ``("agents", "advantage")`` and returns ``{"loss_actor", "loss_critic", "loss_entropy"}``.

Example, in a plain TorchRL loop:

>>> import torch
>>> from marl_trl import envs
>>> from tensordict.nn import TensorDictModule
>>> from torchrl.envs import TransformedEnv
>>> from marl_trl import default_config
>>> from marl_trl.nn import CounterfactualCritic, make_ppo_actor
>>> from marl_trl.objectives import COMALoss
>>> from marl_trl.transforms import TeamReward
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=4, seed=0), TeamReward("agents"))
>>> actor = make_ppo_actor(env, "agents", default_config("coma", hidden_sizes=(16,)))
>>> critic = TensorDictModule(CounterfactualCritic(env.observation_spec["state"].shape[-1], 3, 5),
...                           in_keys=["state", ("agents", "action")], out_keys=[("agents", "counterfactual_q")])
>>> loss = COMALoss(actor, critic, gamma=0.99, lmbda=0.8)
>>> with torch.no_grad():
...     data = env.rollout(25, actor)  # [4 envs, 25 steps]: one sequence per env
>>> out = loss(data)
>>> sum(out[k] for k in ("loss_actor", "loss_critic", "loss_entropy")).backward()
>>> out["loss_actor"].shape
torch.Size([])
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import (
    LossModule,
)
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value.functional import vec_td_lambda_return_estimate

__all__ = ["ADVANTAGE_VALUES", "COMALoss"]

#: what the actor's advantage takes as the value of the taken action (``advantage_value``)
ADVANTAGE_VALUES = ("q", "td_lambda")


class COMALoss(LossModule):
    """COMA's actor and critic losses on sequences ``[*B, T]`` of one agent group (see the module docstring).

    Args:
        actor_network: the group's stochastic actor (a ``ProbabilisticActor`` over ``Categorical`` logits).
        critic_network: a ``TensorDictModule`` of a :class:`~marl_trl.nn.CounterfactualCritic` reading the
            state and the group's actions, writing ``Q(s, u_−a, ·)`` ``[*B, n, A]``.
        gamma, lmbda: discount and λ of the critic's TD(λ) targets.
        entropy_coeff: weight of the entropy bonus; critic_coeff: weight of the critic loss.
        loss_function: the critic's distance (``"l2"``, ``"l1"``, ``"smooth_l1"``).
        clip_epsilon: ``None`` for COMA's ``−A log π``; else PPO's clipped objective
            ``−min(ρ A, clip(ρ, 1 ± ε) A)``, ``ρ = π(u) / π_old(u)`` from ``tensor_keys.sample_log_prob``.
        normalize_advantage: standardise the advantage over the batch before the actor's loss.
        advantage_value: ``"q"`` for the critic's ``Q(s, u)`` as the taken value (the paper), ``"td_lambda"`` for the
            TD(λ) return the critic regresses on (the baseline is the same counterfactual sum).

    Returns ``loss_actor``, ``loss_critic``, ``loss_entropy`` and, for logging, ``entropy`` and ``advantage`` (the
    mean absolute advantage); writes the per-agent advantage ``[*B, T, n]`` to ``tensor_keys.advantage``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes; ``set_keys`` changes them.

        Attributes:
            action: the group's integer actions ``[*B, n]``.
            q_values: the critic's output ``Q(s, u_−a, ·)`` ``[*B, n, A]``.
            reward / done / terminated: the team's, ``[*B, 1]`` under ``"next"``.
            advantage: where the counterfactual advantage ``[*B, n]`` is written.
            sample_log_prob: the collecting policy's ``log π_old(u_a)`` ``[*B, n]`` (read with ``clip_epsilon``).
        """

        action: NestedKey = ("agents", "action")
        q_values: NestedKey = ("agents", "counterfactual_q")
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        advantage: NestedKey = ("agents", "advantage")
        sample_log_prob: NestedKey = ("agents", "action_log_prob")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    # the functional networks (TorchRL's convert_to_functional wants them declared)
    actor_network: nn.Module
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    critic_network: nn.Module
    critic_network_params: TensorDictParams
    target_critic_network_params: TensorDictParams

    def __init__(self, actor_network, critic_network: TensorDictModule, *, gamma: float = 0.99, lmbda: float = 0.8,
                 entropy_coeff: float = 0.01, critic_coeff: float = 1.0, loss_function: str = "l2",
                 clip_epsilon: float | None = None, normalize_advantage: bool = False,
                 advantage_value: str = "q") -> None:
        super().__init__()
        self.convert_to_functional(actor_network, "actor_network")
        self.convert_to_functional(critic_network, "critic_network", create_target_params=True)
        self.gamma, self.lmbda = float(gamma), float(lmbda)
        self.entropy_coeff, self.critic_coeff, self.loss_function = float(entropy_coeff), float(critic_coeff), \
            loss_function
        self.clip_epsilon, self.normalize_advantage = clip_epsilon, bool(normalize_advantage)
        if advantage_value not in ADVANTAGE_VALUES:
            raise ValueError(f"advantage_value must be one of {ADVANTAGE_VALUES} ('q': the critic's Q(s, u), the "
                             f"paper's; 'td_lambda': the TD(lambda) return), got {advantage_value!r}.")
        self.advantage_value = advantage_value

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # the TD(λ) targets are computed here, from the keys above

    def q_values(self, tensordict: TensorDictBase, action: torch.Tensor, target: bool = False) -> torch.Tensor:
        """``Q(s, u_−a, ·)`` ``[*B, n, A]`` with the joint action ``action [*B, n]`` (online or target critic)."""
        critic = self.critic_network
        td = tensordict.select(*critic.in_keys, strict=False).clone(False)
        td.set(self.tensor_keys.action, action)
        params = self.target_critic_network_params if target else self.critic_network_params
        with params.to_module(critic, preserve_module_state=False):
            return critic(td).get(self.tensor_keys.q_values)

    @staticmethod
    def gather(q: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``q [*B, n, A]`` at ``action [*B, n]`` -> ``[*B, n]``."""
        return q.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)

    @torch.no_grad()
    def value_targets(self, tensordict: TensorDictBase) -> torch.Tensor:
        """TD(λ) targets ``[*B, T, n]`` of every agent's ``Q(s_t, u_t)`` along the last batch dim (time).

        The next joint action is the one taken at ``t + 1`` where step ``t`` did not end an episode and is not the
        sequence's last, else a sample of the current actors at the next observation. The next observations' actor
        pass must follow the online one on ``tensordict`` (a GRU's recomputed next states are written there).
        """
        k = self.tensor_keys
        action = tensordict.get(k.action)
        nxt = tensordict.get("next")
        actor = self.actor_network
        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(
                actor, preserve_module_state=False):
            sampled = actor(nxt.select(*actor.in_keys, strict=False).clone(False)).get(k.action)
        done = nxt.get(k.done).bool()  # [*B, T, 1]
        taken_next = torch.where(done[..., :-1, :], sampled[..., :-1, :], action[..., 1:, :])
        next_action = torch.cat([taken_next, sampled[..., -1:, :]], -2)
        next_value = self.gather(self.q_values(nxt, next_action, target=True), next_action)  # [*B, T, n]
        n = next_value.shape[-1]

        def agents(x):  # team [*B, T, 1] -> [*B, T, n, 1]
            return x.unsqueeze(-2).expand(*x.shape[:-1], n, 1)

        return vec_td_lambda_return_estimate(
            self.gamma, self.lmbda, next_value.unsqueeze(-1), agents(nxt.get(k.reward)), agents(done),
            agents(nxt.get(k.terminated).bool()), time_dim=-3).squeeze(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        if tensordict.ndim < 1:
            raise ValueError(f"COMALoss takes sequences [*B, T] (time last), got a tensordict of batch size "
                             f"{tuple(tensordict.batch_size)}.")
        action = tensordict.get(k.action)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            dist = self.actor_network.get_dist(tensordict)  # [*B, T, n] over A actions (a GRU unrolls along T)
        targets = self.value_targets(tensordict)
        q = self.q_values(tensordict, action)  # [*B, T, n, A]
        q_taken = self.gather(q, action)
        loss_critic = distance_loss(q_taken, targets, self.loss_function).mean()
        with torch.no_grad():
            taken = q_taken if self.advantage_value == "q" else targets
            advantage = taken - (dist.probs * q).sum(-1)  # the counterfactual baseline: own action marginalised
        tensordict.set(k.advantage, advantage)
        entropy = dist.entropy()
        log_prob = dist.log_prob(action)
        weight = (advantage - advantage.mean()) / (advantage.std() + 1e-8) if self.normalize_advantage else advantage
        if self.clip_epsilon is None:
            loss_actor = -(weight * log_prob).mean()
        else:
            ratio = (log_prob - tensordict.get(k.sample_log_prob).detach()).exp()
            eps = self.clip_epsilon
            loss_actor = -torch.minimum(ratio * weight, ratio.clamp(1.0 - eps, 1.0 + eps) * weight).mean()
        return TensorDict({"loss_actor": loss_actor, "loss_critic": self.critic_coeff * loss_critic,
                           "loss_entropy": -self.entropy_coeff * entropy.mean(), "entropy": entropy.mean().detach(),
                           "advantage": advantage.abs().mean()}, batch_size=[])
