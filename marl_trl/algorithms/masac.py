"""MASAC and ISAC: soft actor-critic with stochastic decentralised actors and centralised (MASAC) or per-agent
(ISAC) twin critics, automatic entropy tuning.

Built on TorchRL's ``SACLoss`` (continuous actions: ``TanhNormal`` actors, ``Q_i(·, a)`` critics) and
``DiscreteSACLoss`` (discrete actions: ``Categorical`` actors, critics that output the value of every action of an
agent), two Q-networks with target copies (``SoftUpdate``), ``TD0`` targets, the entropy coefficient ``alpha``
learnt towards a target entropy per agent. As in MADDPG (:mod:`marl_trl.algorithms.maddpg`, whose critics these
are), every group gets its own actor, critics and loss on its own keys and per-agent rewards and done flags; a group
may be held fixed (``{"adversaries": "masac", "agents": "random"}``).

- Critics. ``"masac"``: a ``CentralNet`` over the root ``"state"`` (the group's joint observation when the env has
  none), one head per agent; continuous: ``Q_i(x, a_1..a_n)``; discrete: ``Q_i(x, ·)`` (BenchMARL's discrete
  MASAC: the critic conditions on the state, and the actor loss averages over the agent's own action
  distribution). In an env with several groups it also reads the other groups' actions (``critic_actions="all"``);
  :class:`JointSACLoss` fills their next actions for the TD target by sampling the other groups' current actors
  (SAC has no target actor), or from a fixed group's policy. ``"isac"``: ``Q_i(o_i, a_i)`` / ``Q_i(o_i, ·)``.
- Target entropy: ``-action_dim`` per agent (continuous, SAC's heuristic), ``discrete_target_entropy_weight ·
  log(A)`` per agent (discrete; TorchRL's default weight 0.98 keeps the policy near uniform, BenchMARL uses 0.2).
- Exploration is the policy's own sampling (collection runs under ``ExplorationType.RANDOM``); the greedy policy
  acts with the mode (``tanh`` of the mean, the argmax).

Tensordict contract (group ``g``, ``n`` agents): the actor reads ``(g, "observation") [*B, n, obs_dim]`` and
writes ``(g, "action")`` (``[*B, n, A]`` float in the ``Bounded`` box, or ``[*B, n]`` int64); the loss reads those,
``"state"`` (MASAC), ``("next", g, "observation")`` and ``("next", g, "reward" | "done" | "terminated")
[*B, n, 1]``, and returns ``loss_actor``, ``loss_qvalue``, ``loss_alpha`` (and ``alpha``, ``entropy``).

>>> import torch
>>> from marl_trl import envs
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("navigation", num_envs=4, seed=0, continuous_actions=True)
>>> parts = build("masac", env, hidden_sizes=(16,))
>>> with torch.no_grad():
...     batch = parts.process_batch(env.rollout(3, parts.exploration_policy, break_when_any_done=False))
>>> out = parts.loss["agents"](batch.reshape(-1))
>>> sorted(k for k in out.keys() if k.startswith("loss"))
['loss_actor', 'loss_alpha', 'loss_qvalue']

References:
    Haarnoja et al., Soft Actor-Critic Algorithms and Applications, 2018. https://arxiv.org/abs/1812.05905
    Christodoulou, Soft Actor-Critic for Discrete Action Settings, 2019. https://arxiv.org/abs/1910.07207
    Bettini et al., BenchMARL (MASAC/ISAC), JMLR 2024. https://arxiv.org/abs/2312.01472
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, ExcludeTransform
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import DiscreteSACLoss, SACLoss, SoftUpdate, ValueEstimators

from ..config import LOSS_FUNCTIONS, ConfigBase
from ..environments import action_space_of
from ..nn import agent_net, make_critic
from ..objectives import JointDiscreteSACLoss, JointSACLoss
from ..transforms import GroupDoneFlags
from .base import AlgorithmParts, AlgorithmSpec, UpdaterGroup
from .groups import check_group_algorithms, group_plan, is_fixed, make_fixed_policy

__all__ = ["SPECS", "SACConfig", "build_isac", "build_masac", "make_sac_actor"]

FAMILY = ("isac", "masac")  #: the algorithms a SACConfig trains (and a per-group plan may mix)


@dataclass(frozen=True)
class SACConfig(ConfigBase):
    """Hyper-parameters of MASAC and ISAC; validated on construction. Frames are env transitions."""

    lr: float = 1e-3  # Adam learning rate of actors, critics and alpha
    gamma: float = 0.95  # discount of the TD(0) target
    tau: float = 0.01  # Polyak rate of the target critics, after every update
    batch_size: int = 1024  # transitions per update, sampled from the replay buffer
    buffer_size: int = 200_000  # replay capacity in transitions
    frames_per_batch: int = 1_000  # env frames collected between rounds of updates
    updates_per_batch: int = 30  # updates per collected batch
    num_qvalue_nets: int = 2  # twin critics: the target and the actor use their minimum
    alpha_init: float = 0.2  # initial entropy coefficient
    fixed_alpha: bool = False  # True: alpha stays alpha_init (no entropy tuning)
    # continuous groups: the target entropy per agent; None = -action_dim (SAC's heuristic)
    target_entropy: float | None = None
    # discrete groups: target entropy = weight * log(n_actions) per agent
    discrete_target_entropy_weight: float = 0.2
    # MASAC with several groups: "all": the critic also reads every other group's actions; "group": only its own
    critic_actions: str = "all"
    hidden_sizes: tuple[int, ...] = (64, 64)  # actor and critic hidden layers
    activation: str = "relu"  # hidden activation, "tanh" or "elu"
    share_params: bool = True  # one actor (and ISAC critic) for all agents of a group
    agent_id: bool = True  # append a one-hot agent id to the actor's (and ISAC critic's) inputs
    loss_function: str = "l2"  # TD-error loss of the critics: "l2", "l1" or "smooth_l1"
    max_grad_norm: float | None = 1.0  # clip the global gradient norm (None: no clipping)
    optimizer: str = "adam"  # "adam" or "rmsprop"
    lr_end: float | None = None  # None: lr throughout; else lr decays linearly to lr_end at total_frames
    group_algorithms: dict = field(default_factory=dict)  # {group: "masac" | "isac" | fixed policy}; others: default

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first field whose value makes no sense."""
        self.check_optimisation()
        self.check_ints("batch_size", "buffer_size", "frames_per_batch", "updates_per_batch", "num_qvalue_nets")
        self.check_probabilities("gamma", "discrete_target_entropy_weight")
        self.check_number("tau", 0.0, 1.0, low_open=True)
        self.check_number("alpha_init", 0.0, low_open=True)
        self.check_number("target_entropy", none_ok=True)
        self.check_bools("fixed_alpha")
        self.check_networks()
        self.check_not_above("batch_size", "buffer_size", "a sample cannot exceed the buffer")
        self.check_choice("critic_actions", ("all", "group"))
        self.check_choice("loss_function", LOSS_FUNCTIONS)
        check_group_algorithms(self, FAMILY)


# -------------------------------------------------------------------------------------------------------- modules
def make_sac_actor(env: EnvBase, group: str, cfg: SACConfig) -> ProbabilisticActor:
    """Stochastic decentralised actor of ``group``: ``TanhNormal`` onto the ``Bounded`` box (continuous) or
    ``Categorical`` over logits (discrete); samples under ``RANDOM``, the mode under ``DETERMINISTIC``.

    >>> from marl_trl import envs
    >>> env = envs.make_env("navigation", num_envs=4, seed=0, continuous_actions=True)
    >>> td = make_sac_actor(env, "agents", SACConfig(hidden_sizes=(8,)))(env.reset())
    >>> td["agents", "action"].shape, bool(td["agents", "action"].abs().max() <= 1.0)
    (torch.Size([4, 3, 2]), True)
    """
    obs_dim = env.full_observation_spec_unbatched[group, "observation"].shape[-1]
    spec = env.full_action_spec_unbatched[group, "action"]
    continuous = action_space_of(spec) == "continuous"
    net = agent_net(cfg, env, obs_dim, 2 * spec.shape[-1] if continuous else spec.space.n, spec.shape[0])
    if continuous:
        params = TensorDictModule(nn.Sequential(net, NormalParamExtractor()), in_keys=[(group, "observation")],
                                  out_keys=[(group, "loc"), (group, "scale")])
        return ProbabilisticActor(params, in_keys=[(group, "loc"), (group, "scale")], out_keys=[(group, "action")],
                                  spec=spec, distribution_class=TanhNormal,
                                  distribution_kwargs={"low": spec.space.low, "high": spec.space.high})
    params = TensorDictModule(net, in_keys=[(group, "observation")], out_keys=[(group, "logits")])
    return ProbabilisticActor(params, in_keys=[(group, "logits")], out_keys=[(group, "action")], spec=spec,
                              distribution_class=torch.distributions.Categorical)


def _make_loss(env: EnvBase, group: str, cfg: SACConfig, centralised: bool, others: tuple[str, ...], actor):
    spec = env.full_action_spec_unbatched[group, "action"]
    discrete = action_space_of(spec) == "discrete"
    critic = make_critic(env, group, cfg, centralised, others, own_action=not discrete)
    common = dict(num_qvalue_nets=cfg.num_qvalue_nets, loss_function=cfg.loss_function, alpha_init=cfg.alpha_init,
                  fixed_alpha=cfg.fixed_alpha, delay_qvalue=True)
    if discrete:
        n = spec.space.n
        loss = (JointDiscreteSACLoss if others else DiscreteSACLoss)(
            actor, critic, num_actions=n, action_space="categorical",
            target_entropy=cfg.discrete_target_entropy_weight * math.log(n), **common)
        loss.set_keys(action_value=(group, "action_value"))
    else:
        target = -float(spec.shape[-1]) if cfg.target_entropy is None else float(cfg.target_entropy)
        loss = (JointSACLoss if others else SACLoss)(actor, critic, target_entropy=target, **common)
        loss.set_keys(state_action_value=(group, "state_action_value"))
    loss.set_keys(action=(group, "action"), reward=(group, "reward"), done=(group, "done"),
                  terminated=(group, "terminated"), priority=(group, "td_error"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    return loss


def _build_sac(env: EnvBase, cfg: SACConfig, default: str) -> AlgorithmParts:
    plan = group_plan(env, cfg, default)
    policies, losses, drop = {}, {}, []
    for g, algorithm in plan.items():
        if is_fixed(algorithm):
            policies[g] = make_fixed_policy(env, g, algorithm)
            continue
        policies[g] = make_sac_actor(env, g, cfg)
        drop += [(g, "loc"), (g, "scale"), (g, "logits")]
        centralised = algorithm == "masac"
        others = tuple(h for h in plan if h != g) if centralised and cfg.critic_actions == "all" else ()
        losses[g] = _make_loss(env, g, cfg, centralised, others, policies[g])
    for g, loss in losses.items():  # every actor exists now: wire the other groups' next actions
        if isinstance(loss, (JointSACLoss, JointDiscreteSACLoss)):
            loss.next_actors = {h: policies[h] for h in plan if h != g}
    policy = TensorDictSequential(*policies.values())
    return AlgorithmParts(
        loss=losses, policy=policy, exploration_policy=policy,
        target_updater=UpdaterGroup(SoftUpdate(loss, tau=cfg.tau) for loss in losses.values()),
        exploration_module=None, on_policy=False,
        # per-agent done flags where the env has root ones only; the distribution parameters are recomputed
        process_batch=Compose(GroupDoneFlags(plan), ExcludeTransform(*dict.fromkeys(drop))),
        loss_keys=("loss_actor", "loss_qvalue", "loss_alpha"))


def build_masac(env: EnvBase, cfg: SACConfig) -> AlgorithmParts:
    """MASAC: per group, stochastic decentralised actors and centralised twin critics.

    >>> from marl_trl import envs
    >>> parts = build_masac(envs.make_env("navigation", num_envs=2, seed=0), SACConfig(hidden_sizes=(8,)))
    >>> parts.loss["agents"].qvalue_network.in_keys, parts.loss["agents"].qvalue_network.out_keys
    (['state'], [('agents', 'action_value')])
    """
    return _build_sac(env, cfg, "masac")


def build_isac(env: EnvBase, cfg: SACConfig) -> AlgorithmParts:
    """ISAC: per group, stochastic decentralised actors and per-agent twin critics.

    >>> from marl_trl import envs
    >>> env = envs.make_env("navigation", num_envs=2, seed=0, continuous_actions=True)
    >>> build_isac(env, SACConfig(hidden_sizes=(8,))).loss["agents"].qvalue_network.in_keys
    [('agents', 'observation'), ('agents', 'action')]
    """
    return _build_sac(env, cfg, "isac")


_SPACES = frozenset({"discrete", "continuous"})

#: this family's registry entries (read by :mod:`marl_trl.algorithms.registry`).
SPECS = (
    AlgorithmSpec(name="masac", config_cls=SACConfig, builder=build_masac, action_spaces=_SPACES, multi_group=True,
                  description="MASAC (SACLoss / DiscreteSACLoss, centralised twin Q, automatic entropy tuning)"),
    AlgorithmSpec(name="isac", config_cls=SACConfig, builder=build_isac, action_spaces=_SPACES, multi_group=True,
                  description="ISAC (SACLoss / DiscreteSACLoss, per-agent twin Q, automatic entropy tuning)"),
)
