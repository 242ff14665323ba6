"""MADDPG and IDDPG: deterministic decentralised actors trained through a centralised (MADDPG) or per-agent (IDDPG) Q.

Built on ``torchrl.objectives.DDPGLoss`` (target actor and target critic, ``TD0`` targets) with ``SoftUpdate``
target networks and the trainer's replay buffer. Every group gets its own actor, critic and loss (``set_keys`` per
group) and learns from its own reward ``("next", g, "reward") [*B, n, 1]`` with per-agent done flags; the trainer
sums the group losses under one optimiser. A group may be held fixed to uniform random actions,
a checkpoint's policy or a scripted module (``algorithm={"adversaries": "maddpg", "agents": "random"}``; see
``resolve_algorithm``).

- Critic: ``"maddpg"``: ``Q_i(x, a_1 .. a_n)``, a ``CentralNet`` over the root ``"state"`` (the group's joint
  observation when the env has no state) and every agent's action of the group, one head per agent. In an env with
  several groups it also reads every other group's actions ``(h, "action")`` (``critic_actions="all"``, the
  paper's ``Q_i(x, a_1..a_N)``; :class:`JointDDPGLoss` fills their next actions from their target actors, or from
  the fixed policy of a fixed group, for the TD target). ``"iddpg"``: ``Q_i(o_i, a_i)``, an ``AgentNet`` per agent.
  ``DDPGLoss.loss_actor`` recomputes *all* of the group's actions with the current actors (as TorchRL's and
  BenchMARL's MADDPG do; the paper substitutes only agent ``i``'s action).
- Continuous actions: ``AgentNet`` → ``TanhModule`` onto the ``Bounded`` spec's ``[low, high]``; collection adds
  ``AdditiveGaussianModule`` noise of ``sigma · (high − low) / 2`` (sigma annealed by the trainer), projected back
  into the box.
- Discrete actions (the MADDPG paper's MPE setting): the actor outputs logits and :class:`GumbelSoftmaxAction`
  draws a straight-through Gumbel-softmax sample ``(g, "action_onehot") [*B, n, A]``: a hard one-hot in the
  forward pass, the relaxed sample's gradient in the backward pass. The env gets its argmax ``(g, "action")``; the
  critic reads the one-hot, both for stored actions (the one-hot of the action taken) and for the actor's own in
  ``loss_actor`` and the target. Greedy (``ExplorationType.DETERMINISTIC``): the argmax of the logits. The Gumbel
  sampling is the exploration, so discrete groups get no extra noise.

Tensordict contract (group ``g``, ``n`` agents, ``A`` action dims / actions): the policy reads
``(g, "observation") [*B, n, obs_dim]`` and writes ``(g, "action")`` (``[*B, n, A]`` float or ``[*B, n]`` int64)
plus, for discrete groups, ``(g, "action_onehot") [*B, n, A]``; the loss reads those, ``"state"`` at ``t`` and
``t+1`` (MADDPG), ``("next", g, "observation")`` and ``("next", g, "reward" | "done" | "terminated") [*B, n, 1]``;
it returns ``loss_actor`` and ``loss_value`` and writes the TD error to ``(g, "td_error")``.

Defaults follow the MADDPG paper (Lowe et al. 2017, appendix): gamma 0.95, tau 0.01, batch 1024, two 64-unit ReLU
layers, one update per 100 collected frames, and gradient clip 0.5 as in the authors' code; the learning rate is 1e-3
rather than the paper's 0.01 and the buffer holds 1e5 transitions rather than 1e6 (see the fields).

>>> import torch
>>> from marl_trl import envs
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("navigation", num_envs=4, seed=0)
>>> parts = build("maddpg", env, hidden_sizes=(16,))
>>> with torch.no_grad():
...     batch = parts.process_batch(env.rollout(3, parts.exploration_policy, break_when_any_done=False))
>>> batch["agents", "action"].dtype, batch["agents", "action_onehot"].shape
(torch.int64, torch.Size([4, 3, 3, 5]))
>>> out = parts.loss["agents"](batch.reshape(-1))
>>> sorted(k for k in out.keys() if k.startswith("loss"))
['loss_actor', 'loss_value']

References:
    Lowe et al., Multi-Agent Actor-Critic for Mixed Cooperative-Competitive Environments, NeurIPS 2017.
    https://arxiv.org/abs/1706.02275
    Lillicrap et al., Continuous control with deep reinforcement learning (DDPG), ICLR 2016.
    https://arxiv.org/abs/1509.02971
    Jang et al., Categorical Reparameterization with Gumbel-Softmax, ICLR 2017. https://arxiv.org/abs/1611.01144
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, ExcludeTransform, InitTracker
from torchrl.envs.utils import ExplorationType
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule, TanhModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from ..config import LOSS_FUNCTIONS, ConfigBase
from ..environments import action_space_of
from ..nn import GumbelSoftmaxAction, agent_net, make_critic
from ..objectives import JointDDPGLoss
from ..transforms import GroupDoneFlags
from .base import AlgorithmParts, AlgorithmSpec, ScheduleGroup, UpdaterGroup
from .groups import check_group_algorithms, group_plan, is_fixed, make_fixed_policy

__all__ = ["SPECS", "DDPGConfig", "GroupOUNoise", "build_iddpg", "build_maddpg", "make_ddpg_actor"]

_DISCRETE_MODES = ("gumbel", "none")
_NOISES = ("gaussian", "ou")
FAMILY = ("iddpg", "maddpg")  #: the algorithms a DDPGConfig trains (and a per-group plan may mix)


@dataclass(frozen=True)
class DDPGConfig(ConfigBase):
    """Hyper-parameters of MADDPG and IDDPG; validated on construction.

    Frames are env transitions: one step of a batch of ``B`` envs is ``B`` frames (each holds every agent).
    """

    lr: float = 1e-3  # Adam learning rate, actors and critics (MADDPG paper: 0.01, which saturated the tanh actor
    # on continuous navigation: greedy score -0.43 flat over 60k frames, 0.36 with 1e-3)
    gamma: float = 0.95  # discount of the TD(0) target (MADDPG paper: 0.95)
    tau: float = 0.01  # Polyak rate of the target actor and critic, after every update (MADDPG paper: 0.01)
    batch_size: int = 1024  # transitions per update, sampled from the replay buffer (MADDPG paper: 1024)
    buffer_size: int = 100_000  # replay capacity in transitions (MADDPG paper: 1e6; the trainer preallocates the
    # storage and checkpoints all of it, about 1.2 kB per transition on simple_tag)
    frames_per_batch: int = 1_000  # env frames collected between rounds of updates
    updates_per_batch: int = 10  # updates per collected batch: one per 100 frames (MADDPG paper)
    sigma_init: float = 1.0  # continuous actions: Gaussian noise std at the start, in half action ranges
    sigma_end: float = 0.1  # ... after annealing
    sigma_anneal_frames: int = 200_000  # frames over which sigma goes linearly from sigma_init to sigma_end
    noise: str = "gaussian"  # continuous exploration: "gaussian" (independent per step, AdditiveGaussianModule) or
    # "ou" (Ornstein-Uhlenbeck, OrnsteinUhlenbeckProcessModule, as in the DDPG paper: temporally correlated, zero at
    # each episode start, stationary std sigma half-ranges; needs an ``is_init`` entry, see ``AlgorithmParts``)
    ou_theta: float = 0.15  # OU mean-reversion rate per step (DDPG paper: 0.15); correlation time ~ 1/theta steps
    # MADDPG with several groups: "all": the critic Q_i(x, a_1..a_N) also reads every other group's actions (the
    # paper's critic; targets use their target actors); "group": only its own group's actions
    critic_actions: str = "all"
    discrete_actions: str = "gumbel"  # "gumbel": straight-through Gumbel-softmax; "none": refuse discrete groups
    gumbel_temperature: float = 1.0  # Gumbel-softmax temperature of the relaxed sample
    hidden_sizes: tuple[int, ...] = (64, 64)  # actor and critic hidden layers (MADDPG paper: 2 x 64)
    activation: str = "relu"  # hidden activation (MADDPG paper: ReLU), "tanh" or "elu"
    share_params: bool = True  # one actor (and IDDPG critic) for all agents of a group
    agent_id: bool = True  # append a one-hot agent id to the actor's (and IDDPG critic's) inputs
    loss_function: str = "l2"  # TD-error loss of the critic: "l2", "l1" or "smooth_l1"
    max_grad_norm: float | None = 0.5  # clip the global gradient norm (the MADDPG authors' code: 0.5)
    optimizer: str = "adam"  # "adam" or "rmsprop"
    lr_end: float | None = None  # None: lr throughout; else lr decays linearly to lr_end at total_frames
    group_algorithms: dict = field(default_factory=dict)  # {group: "maddpg" | "iddpg" | fixed policy}; others: default

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first field whose value makes no sense."""
        self.check_optimisation()
        self.check_ints("batch_size", "buffer_size", "frames_per_batch", "updates_per_batch", "sigma_anneal_frames")
        self.check_probabilities("gamma", "sigma_init", "sigma_end")
        self.check_networks()
        self.check_not_above("batch_size", "buffer_size", "a sample cannot exceed the buffer")
        self.check_number("tau", 0.0, 1.0, low_open=True)
        self.check_not_above("sigma_end", "sigma_init", "the noise anneals downwards")
        self.check_choice("critic_actions", ("all", "group"))
        self.check_choice("noise", _NOISES)
        self.check_number("ou_theta", 0.0, 1.0, low_open=True)
        self.check_choice("discrete_actions", _DISCRETE_MODES)
        self.check_number("gumbel_temperature", 0.0, low_open=True)
        self.check_choice("loss_function", LOSS_FUNCTIONS)
        check_group_algorithms(self, FAMILY)


def make_ddpg_actor(env: EnvBase, group: str, cfg: DDPGConfig) -> TensorDictSequential:
    """Deterministic decentralised actor of ``group`` (``TanhModule`` or :class:`GumbelSoftmaxAction` head).

    >>> from marl_trl import envs
    >>> env = envs.make_env("navigation", num_envs=4, seed=0, continuous_actions=True)
    >>> td = make_ddpg_actor(env, "agents", DDPGConfig(hidden_sizes=(8,)))(env.reset())
    >>> td["agents", "action"].shape, bool(td["agents", "action"].abs().max() <= 0.1)
    (torch.Size([4, 3, 2]), True)
    """
    obs_dim = env.full_observation_spec_unbatched[group, "observation"].shape[-1]
    spec = env.full_action_spec_unbatched[group, "action"]
    n_agents = spec.shape[0]
    space = action_space_of(spec)
    if space == "discrete" and cfg.discrete_actions == "none":
        raise ValueError(f"with discrete_actions='none', MADDPG/IDDPG handle continuous actions only, but group "
                         f"{group!r} has discrete actions; set discrete_actions='gumbel' (Gumbel-softmax relaxation).")
    n_out = spec.space.n if space == "discrete" else spec.shape[-1]
    net = agent_net(cfg, env, obs_dim, n_out, n_agents)
    obs_key = (group, "observation")
    if space == "discrete":
        logits = TensorDictModule(net, in_keys=[obs_key], out_keys=[(group, "logits")])  # [*B, n, A]
        head = TensorDictModule(GumbelSoftmaxAction(cfg.gumbel_temperature), in_keys=[(group, "logits")],
                                out_keys=[(group, "action_onehot"), (group, "action")])
        return TensorDictSequential(logits, head)
    param = TensorDictModule(net, in_keys=[obs_key], out_keys=[(group, "action_param")])
    return TensorDictSequential(param, TanhModule(in_keys=[(group, "action_param")], out_keys=[(group, "action")],
                                                  spec=spec))


class _TargetAction:
    """``next_td -> (group, "action")`` of a learning group's *target* actor (a named class, so parts pickle)."""

    def __init__(self, loss: DDPGLoss, group: str) -> None:
        self.loss, self.group = loss, group

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        actor = self.loss.actor_network
        with self.loss.target_actor_network_params.to_module(actor):
            return actor(td.select(*actor.in_keys, strict=False)).get((self.group, "action"))


class _FixedAction:
    """``next_td -> (group, "action")`` of a fixed group's policy."""

    def __init__(self, policy, group: str) -> None:
        self.policy, self.group = policy, group

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        return self.policy(td.select(*self.policy.in_keys, strict=False)).get((self.group, "action"))


class GroupOUNoise(OrnsteinUhlenbeckProcessModule):
    """TorchRL's ``OrnsteinUhlenbeckProcessModule`` whose process state lives under root keys named after the group
    (``"_ou_prev_noise_<group>"``, ``"_ou_steps_<group>"``), so several groups can each carry their own process."""

    def __init__(self, group: str, **kwargs) -> None:
        super().__init__(**kwargs)
        self.ou._noise_key, self.ou._steps_key = f"_ou_prev_noise_{group}", f"_ou_steps_{group}"
        self.ou.out_keys = [self.ou.noise_key, self.ou.steps_key]
        self.out_keys = [self.ou.key, *self.ou.out_keys]


def _make_noise(env: EnvBase, group: str, cfg: DDPGConfig) -> AdditiveGaussianModule | OrnsteinUhlenbeckProcessModule:
    """Exploration noise of a continuous group, ``sigma`` in half action ranges, annealed ``sigma_init -> sigma_end``.

    ``"ou"``: ``x_{t+1} = (1 − θ) x_t + s·N(0, 1)`` with ``s = half_range·sqrt(2θ − θ²)`` (stationary std one
    half-range), added times the annealed ``eps = sigma``; it restarts at 0 where the root ``"is_init"`` flag is set.

    >>> from marl_trl import envs
    >>> env = envs.make_env("navigation", num_envs=2, seed=0, continuous_actions=True)
    >>> _make_noise(env, "agents", DDPGConfig(noise="ou")).out_keys
    [('agents', 'action'), '_ou_prev_noise_agents', '_ou_steps_agents']
    """
    spec = env.full_action_spec_unbatched[group, "action"]
    half_range = float((spec.space.high - spec.space.low).mean()) / 2
    if cfg.noise == "ou":
        th = float(cfg.ou_theta)
        return GroupOUNoise(
            group, spec=spec, eps_init=float(cfg.sigma_init), eps_end=float(cfg.sigma_end),
            annealing_num_steps=cfg.sigma_anneal_frames, theta=th, dt=1.0,
            sigma=half_range * math.sqrt(2 * th - th * th), action_key=(group, "action"), is_init_key="is_init",
            device=env.device)
    return AdditiveGaussianModule(spec=spec, sigma_init=float(cfg.sigma_init), sigma_end=float(cfg.sigma_end),
                                  annealing_num_steps=cfg.sigma_anneal_frames, std=half_range,
                                  action_key=(group, "action"), device=env.device)


def _build_ddpg(env: EnvBase, cfg: DDPGConfig, default: str) -> AlgorithmParts:
    plan = group_plan(env, cfg, default)
    greedy, exploring, losses, noises, drop, fixed = [], [], {}, [], [], {}
    for g, algorithm in plan.items():
        if is_fixed(algorithm):
            fixed[g] = make_fixed_policy(env, g, algorithm)
            greedy.append(fixed[g])
            exploring.append(fixed[g])
            continue
        actor = make_ddpg_actor(env, g, cfg)
        greedy.append(actor)
        if action_space_of(env.full_action_spec_unbatched[g, "action"]) == "continuous":
            noises.append(_make_noise(env, g, cfg))
            exploring.append(TensorDictSequential(actor, noises[-1]))
            drop.append((g, "action_param"))
            if cfg.noise == "ou":  # the process's state travels with the data; it is not a transition feature
                drop += [noises[-1].ou.noise_key, noises[-1].ou.steps_key, "is_init", ("next", "is_init")]
        else:
            exploring.append(actor)
            drop.append((g, "logits"))
        centralised = algorithm == "maddpg"
        others = tuple(h for h in plan if h != g) if centralised and cfg.critic_actions == "all" else ()
        loss_cls = JointDDPGLoss if others else DDPGLoss
        loss = loss_cls(actor, make_critic(env, g, cfg, centralised, others), loss_function=cfg.loss_function,
                        delay_actor=True, delay_value=True)
        if (g, "logits") in drop:
            # LossModule.forward runs under its deterministic_sampling_mode (DETERMINISTIC by default), where the
            # Gumbel head returns the argmax, which has no gradient; the actor and target actions must be sampled
            loss.deterministic_sampling_mode = ExplorationType.RANDOM
        # one loss per group on its own keys; per-agent reward and done flags at the reward's shape
        loss.set_keys(state_action_value=(g, "state_action_value"), reward=(g, "reward"), done=(g, "done"),
                      terminated=(g, "terminated"), priority=(g, "td_error"))
        loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        losses[g] = loss
    for g, loss in losses.items():  # every loss exists now: wire the other groups' next actions
        if isinstance(loss, JointDDPGLoss):
            loss.next_actors = {h: _FixedAction(fixed[h], h) if h in fixed else _TargetAction(losses[h], h)
                                for h in plan if h != g}
    return AlgorithmParts(
        loss=losses, policy=TensorDictSequential(*greedy), exploration_policy=TensorDictSequential(*exploring),
        target_updater=UpdaterGroup(SoftUpdate(loss, tau=cfg.tau) for loss in losses.values()),
        exploration_module=ScheduleGroup(noises) if noises else None, on_policy=False,
        # per-agent done flags where the env has root ones only (VMAS, LBForaging); the actor's pre-activation
        # outputs are recomputed by the loss, storing them would only fill the buffer
        process_batch=Compose(GroupDoneFlags(plan), ExcludeTransform(*dict.fromkeys(drop))),
        loss_keys=("loss_actor", "loss_value"),
        env_transform=InitTracker() if any(isinstance(m, OrnsteinUhlenbeckProcessModule) for m in noises) else None)


def build_maddpg(env: EnvBase, cfg: DDPGConfig) -> AlgorithmParts:
    """MADDPG: per group, deterministic decentralised actors and a centralised critic ``Q_i(x, a_1..a_n)``.

    >>> from marl_trl import envs
    >>> parts = build_maddpg(envs.make_env("navigation", num_envs=2, seed=0), DDPGConfig(hidden_sizes=(8,)))
    >>> parts.loss["agents"].value_network.in_keys
    ['state', ('agents', 'action_onehot')]
    """
    return _build_ddpg(env, cfg, "maddpg")


def build_iddpg(env: EnvBase, cfg: DDPGConfig) -> AlgorithmParts:
    """IDDPG: per group, deterministic decentralised actors and per-agent critics ``Q_i(o_i, a_i)``.

    >>> from marl_trl import envs
    >>> env = envs.make_env("navigation", num_envs=2, seed=0, continuous_actions=True)
    >>> build_iddpg(env, DDPGConfig(hidden_sizes=(8,))).loss["agents"].value_network.in_keys
    [('agents', 'observation'), ('agents', 'action')]
    """
    return _build_ddpg(env, cfg, "iddpg")


_SPACES = frozenset({"discrete", "continuous"})


def config_spaces(cfg: DDPGConfig) -> tuple[frozenset[str], str]:
    """The action spaces a DDPG config handles, and why when it narrows them (``discrete_actions="none"``)."""
    if cfg.discrete_actions == "gumbel":
        return _SPACES, ""
    return frozenset({"continuous"}), ("with discrete_actions='none'; set discrete_actions='gumbel' (Gumbel-softmax "
                                       "relaxation) to train discrete groups")


#: this family's registry entries (read by :mod:`marl_trl.algorithms.registry`).
SPECS = (
    AlgorithmSpec(name="maddpg", config_cls=DDPGConfig, builder=build_maddpg, action_spaces=_SPACES, multi_group=True,
                  config_spaces=config_spaces,
                  description="MADDPG (DDPGLoss, centralised Q on state + group actions; Gumbel-softmax for discrete)"),
    AlgorithmSpec(name="iddpg", config_cls=DDPGConfig, builder=build_iddpg, action_spaces=_SPACES, multi_group=True,
                  config_spaces=config_spaces,
                  description="IDDPG (DDPGLoss, per-agent Q; Gumbel-softmax for discrete)"),
)
