"""COMA (Foerster et al. 2018): decentralised stochastic actors trained with a counterfactual baseline from one
centralised critic.

The critic (:class:`~marl_trl.nn.CounterfactualCritic`) gives, for each agent ``a``, the values of all of
``a``'s actions given the state and the other agents' actions, ``Q(s, u_−a, ·)``. Agent ``a``'s advantage is its
taken action's value minus the value of its own policy's average action, the others held fixed:

    ``A_a = Q(s, u) − Σ_u' π_a(u' | τ_a) Q(s, (u_−a, u'))``  (detached)

With ``advantage_value="td_lambda"`` the taken value is the critic's TD(λ) return of the sampled rewards instead of
its ``Q(s, u)`` (the same baseline; on navigation the critic's error dwarfs the counterfactual signal, and this is what
lifts COMA there from 0.40 to 0.81 normalized: the preset ``coma-navigation-observe_agents``).

The actor loss is ``−E[A_a log π_a(u_a | τ_a)] − c · H(π_a)``; the critic regresses ``Q(s, u)[u_a]`` on TD(λ)
targets of the team reward computed with a target critic (``SoftUpdate``/``HardUpdate``) at the next joint action:
the one taken at ``t + 1`` inside the sequence, sampled from the current actors where the sequence (or the episode)
ends. There is no COMA in TorchRL 0.14; :class:`COMALoss` is a ``LossModule`` in its style.

Shapes: the loss takes sequences ``[*B, T]`` (any number of batch dims, time last, as the trainer cuts them), with
``(g, "observation") [*B, T, n, d]``, ``(g, "action") [*B, T, n]``, ``"state" [*B, T, S]`` (or the joint
observations when the env has no state) and the team ``("next", "reward" | "done" | "terminated") [*B, T, 1]``;
agent-wise tensors are ``[*B, T, n, ·]`` and TD(λ) runs along ``T``. Discrete actions; MLP or GRU actors (a GRU
unrolls along ``T`` from the stored hidden state).

>>> import envs, torch
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("navigation", num_envs=4, seed=0)
>>> parts = build("coma", env, hidden_sizes=(16,), frames_per_batch=100)
>>> with torch.no_grad():
...     batch = parts.process_batch(env.rollout(25, parts.exploration_policy))
>>> batch.shape  # each env row's 25 steps
torch.Size([4, 25])
>>> sorted(k for k in parts.loss(batch).keys() if k.startswith("loss"))
['loss_actor', 'loss_critic', 'loss_entropy']

References:
    Foerster et al., Counterfactual Multi-Agent Policy Gradients, AAAI 2018. https://arxiv.org/abs/1705.08926
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value.functional import vec_td_lambda_return_estimate

from ..config import LOSS_FUNCTIONS, ConfigBase, RecurrentFields
from ..environments import group_map
from ..nn import CounterfactualCritic
from ..nn.recurrent import SequenceChunks
from ..transforms import StandardiseRewards, TeamReward
from .base import AlgorithmParts, AlgorithmSpec, Chain
from .mappo import make_ppo_actor
from .value import make_target_updater

__all__ = ["SPECS", "COMAConfig", "COMALoss", "build_coma"]

_CRITIC_INPUTS = ("state", "agent_specific")  # MAPPO's critic inputs, less "observations" (no joint-obs option)
_ADVANTAGE_VALUES = ("q", "td_lambda")  # COMALoss's advantage_value


@dataclass(frozen=True)
class COMAConfig(RecurrentFields, ConfigBase):
    """Hyper-parameters of COMA; validated on construction. Frames are env transitions."""

    lr: float = 5e-4  # Adam learning rate of actors and critic (pymarl's COMA: 5e-4)
    gamma: float = 0.99  # discount
    td_lambda: float = 0.8  # λ of the critic's TD(λ) targets (pymarl's COMA: 0.8)
    entropy_coeff: float = 0.01  # weight c of the actors' entropy bonus
    # None: COMA's policy gradient -A log pi; else PPO's clipped ratio objective with COMA's advantage, clipped at
    # 1 +- clip_epsilon against the collecting policy's log-probabilities (for several epochs over one batch)
    clip_epsilon: float | None = None
    normalize_advantage: bool = False  # standardise the advantages of each minibatch (mean 0, std 1) for the actor
    # the critic's input beside the others' actions: "state" = the state only (the joint observations where the env
    # has none); "agent_specific" = the state and the agent's own observation (COMA's critic; on navigation
    # observe_agents it scored 0.316 against the state-only 0.377, seed 0: benchmarks/results/coma_navigation.jsonl)
    critic_input: str = "state"
    # the value of the taken joint action in the advantage A_a = V_taken − Σ_u' π_a(u') Q(s, (u_−a, u')):
    # "q" = the critic's Q(s, u) (the paper); "td_lambda" = the TD(λ) return the critic regresses on (sampled
    # rewards, bootstrapped from the target critic), the baseline unchanged
    advantage_value: str = "q"
    standardise_rewards: bool = False  # the team reward standardised with running mean/std before the critic sees it
    critic_coeff: float = 1.0  # weight of the critic's loss in the summed loss
    # float in (0, 1): Polyak SoftUpdate of the target critic after every update; int >= 1: HardUpdate, copied
    # every `target_update` updates
    target_update: float | int = 0.01
    # env frames per collected batch (on-policy: each batch is used, then dropped); the critic's TD(λ) runs along each
    # env row's frames_per_batch / num_envs steps (seq_len: shorter sequences)
    frames_per_batch: int = 2_000
    minibatch_size: int = 1_000  # frames per gradient step (whole sequences)
    num_epochs: int = 4  # passes over each batch
    hidden_sizes: tuple[int, ...] = (64, 64)  # actor (MLP agents) and critic hidden layers
    activation: str = "relu"  # hidden activation, "tanh" or "elu"
    share_params: bool = True  # one actor for all agents
    agent_id: bool = True  # append a one-hot agent id to the actor's inputs
    policy_head_gain: float = 0.01  # scale of the actor's last layer at init (near-uniform initial policies)
    loss_function: str = "l2"  # the critic's TD-error loss
    max_grad_norm: float | None = 10.0  # clip the global gradient norm (pymarl's COMA: 10)
    optimizer: str = "adam"  # "adam" or "rmsprop"
    lr_end: float | None = None  # None: lr throughout; else lr decays linearly to lr_end at total_frames

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first field whose value makes no sense."""
        self.check_optimisation()
        self.check_ints("frames_per_batch", "minibatch_size", "num_epochs")
        self.check_probabilities("gamma", "td_lambda")
        self.check_number("entropy_coeff", 0.0)
        self.check_number("clip_epsilon", 0.0, 1.0, low_open=True, high_open=True, none_ok=True)
        self.check_bools("normalize_advantage", "standardise_rewards")
        self.check_choice("critic_input", _CRITIC_INPUTS)
        self.check_choice("advantage_value", _ADVANTAGE_VALUES)
        self.check_number("critic_coeff", 0.0, low_open=True)
        self.check_number("policy_head_gain", 0.0, low_open=True)
        tu = self.target_update
        if isinstance(tu, bool) or not ((isinstance(tu, float) and 0.0 < tu < 1.0) or (isinstance(tu, int)
                                                                                      and tu >= 1)):
            raise self.bad("target_update", "a float in (0, 1) (Polyak tau) or an int >= 1 (hard-update period)")
        self.check_networks()
        self.check_choice("loss_function", LOSS_FUNCTIONS)
        self.check_recurrence()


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
        if advantage_value not in _ADVANTAGE_VALUES:
            raise ValueError(f"advantage_value must be one of {_ADVANTAGE_VALUES} ('q': the critic's Q(s, u), the "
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


def build_coma(env: EnvBase, cfg: COMAConfig) -> AlgorithmParts:
    """COMA: decentralised actors (MLP or GRU), one counterfactual critic on the state (or, without one, the joint
    observations), TD(λ) targets of the agent-mean team reward along each env row's collected steps.

    >>> import envs
    >>> parts = build_coma(envs.make_env("navigation", num_envs=40, seed=0), COMAConfig(hidden_sizes=(8,)))
    >>> parts.loss.critic_network.in_keys, parts.seq_len  # 2,000 frames per batch from 40 envs: 50 steps each
    (['state', ('agents', 'action')], 50)
    """
    (g,) = group_map(env)  # check_compatible has refused multi-group envs
    spec = env.full_action_spec_unbatched[g, "action"]
    n_agents, n_actions = spec.shape[0], spec.space.n
    actor = make_ppo_actor(env, g, cfg)
    obs_dim = env.full_observation_spec_unbatched[g, "observation"].shape[-1]
    if "state" in env.full_observation_spec.keys():
        state_key, state_dim = "state", env.full_observation_spec_unbatched["state"].shape[-1]
    else:  # no global state: the group's joint observation
        state_key, state_dim = (g, "observation"), n_agents * obs_dim
    own = cfg.critic_input == "agent_specific" and state_key == "state"  # the joint observation has it already
    net = CounterfactualCritic(state_dim, n_agents, n_actions, hidden_sizes=cfg.hidden_sizes,
                               activation_class=cfg.activation_class, obs_dim=obs_dim if own else 0,
                               device=env.device)
    critic = TensorDictModule(net, in_keys=[state_key, (g, "action"), *([(g, "observation")] if own else [])],
                              out_keys=[(g, "counterfactual_q")])
    loss = COMALoss(actor, critic, gamma=cfg.gamma, lmbda=cfg.td_lambda, entropy_coeff=cfg.entropy_coeff,
                    critic_coeff=cfg.critic_coeff, loss_function=cfg.loss_function, clip_epsilon=cfg.clip_epsilon,
                    normalize_advantage=cfg.normalize_advantage, advantage_value=cfg.advantage_value)
    loss.set_keys(action=(g, "action"), q_values=(g, "counterfactual_q"), advantage=(g, "advantage"),
                  sample_log_prob=(g, "action_log_prob"))
    # on-policy sequences: each env row's whole collected stretch (frames_per_batch / rows steps; seq_len cuts it)
    seq_len = cfg.seq_len or max(1, cfg.frames_per_batch // max(1, env.batch_size.numel()))
    steps = [TeamReward(g, reduction="mean", out_key="reward")]
    if cfg.standardise_rewards:  # a submodule of the loss: checkpoints (its state_dict) keep the running statistics
        loss.reward_standardiser = StandardiseRewards("reward")
        steps.append(loss.reward_standardiser)
    process_batch = Chain(*steps, SequenceChunks(seq_len))
    return AlgorithmParts(loss=loss, policy=actor, exploration_policy=actor, process_batch=process_batch,
                          on_policy=True, loss_keys=("loss_actor", "loss_critic", "loss_entropy"), seq_len=seq_len,
                          target_updater=make_target_updater(loss, cfg))


#: this family's registry entries (read by :mod:`marl_trl.algorithms.registry`).
SPECS = (
    AlgorithmSpec(name="coma", config_cls=COMAConfig, builder=build_coma, action_spaces=frozenset({"discrete"}),
                  on_policy=True, needs_root_done=True,
                  description="COMA (COMALoss: counterfactual baseline from a centralised Q(s, u_-a, .), TD(lambda))"),
)
