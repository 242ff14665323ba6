"""IQL, VDN and QMIX: per-agent Q-networks trained by Q-learning, independently or through a value mixer.

All three share one per-agent Q-network (``MultiAgentMLP``, optionally fed a one-hot agent id), a greedy
``QValueModule`` and an ``EGreedyModule`` for collection; they differ only in what the TD target is computed on:

- ``"iql"``: independent Q-learning. TorchRL's ``DQNLoss`` run over the agent dimension: every agent has its own TD
  target from its own reward ``("next", g, "reward") [*B, n_agents, 1]`` and the per-agent done flags.
- ``"vdn"``: ``QMixerLoss`` with ``VDNMixer``: ``Q_tot = sum_i Q_i``, trained on the team reward.
- ``"qmix"``: ``QMixerLoss`` with ``QMixer``: ``Q_tot`` a monotonic mix of the ``Q_i`` whose weights a hypernetwork
  computes from the root ``"state"``.

Tensordict contract of the built parts (group ``g``, ``n = n_agents``, ``A = n_actions``):

- ``policy`` / ``exploration_policy`` read ``(g, "observation") [*B, n, obs_dim]`` and write ``(g, "action") [*B, n]``
  (plus ``(g, "action_value") [*B, n, A]`` and ``(g, "chosen_action_value") [*B, n, 1]``, which ``process_batch``
  drops before storage).
- ``loss`` reads ``(g, "observation")``, ``(g, "action")`` and under ``"next"``: ``(g, "observation")``, and for IQL
  ``(g, "reward" | "done" | "terminated") [*B, n, 1]``, for VDN/QMIX the team ``"reward" | "done" | "terminated"
  [*B, 1]`` (``process_batch`` adds the team reward with :class:`marl_trl.transforms.TeamReward`), for QMIX also
  ``"state" [*B, state_dim]`` at ``t`` and ``t+1``. It returns ``{"loss": scalar}`` and writes ``"td_error"``.

>>> import envs, torch
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("two_step", num_envs=8, seed=0)
>>> parts = build("vdn", env, hidden_sizes=(16,), eps_init=1.0, eps_end=1.0)
>>> batch = parts.process_batch(env.rollout(2, parts.exploration_policy)).reshape(-1)
>>> batch["next", "reward"].shape, batch.get(("agents", "action_value"), None) is None
(torch.Size([16, 1]), True)
>>> loss = parts.loss(batch)["loss"]
>>> loss.backward(); bool(torch.isfinite(loss))
True

References:
    Tan, Multi-agent reinforcement learning: independent vs. cooperative agents, ICML 1993.
    Sunehag et al., Value-Decomposition Networks for cooperative multi-agent learning, 2017.
    https://arxiv.org/abs/1706.05296
    Rashid et al., QMIX: monotonic value function factorisation for deep multi-agent reinforcement learning,
    ICML 2018. https://arxiv.org/abs/1803.11485
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, ExcludeTransform
from torchrl.envs.utils import step_mdp
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule
from torchrl.modules.models.multiagent import QMixer, VDNMixer
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, ValueEstimators
from torchrl.objectives.multiagent import QMixerLoss
from torchrl.objectives.utils import distance_loss

from ..compat import torchrl_version
from ..config import LOSS_FUNCTIONS, CommFields, ConfigBase, RecurrentFields
from ..environments import group_map
from ..nn import AgentIdEncoder
from ..nn.mixers import DeepHyperQMixer
from ..transforms import GroupDoneFlags, NStepReturns, StandardiseRewards, TeamReward
from .base import AlgorithmParts, AlgorithmSpec, agent_net, in_sequences, recurrent_agent_module

log = logging.getLogger(__name__)

MIXER_INPUTS = ("auto", "state", "observations")
HYPERNET_LAYERS = (1, 2)


__all__ = ["SPECS", "DoubleQMixerLoss", "ValueConfig", "build_iql", "build_qmix", "build_vdn", "make_q_policy",
           "make_target_updater", "mixer_key", "needs_state", "team_parts"]


@dataclass(frozen=True)
class ValueConfig(ConfigBase, RecurrentFields, CommFields):
    """Hyper-parameters of the value-based algorithms (IQL, VDN, QMIX); validated on construction.
    ``agent_net``, ``gru_hidden`` and ``seq_len`` (:class:`~marl_trl.config.RecurrentFields`) choose MLP or GRU agents;
    ``comm`` (:class:`~marl_trl.config.CommFields`) lets the agents' Q-networks exchange messages.

    Frames are env transitions: one step of a batch of ``B`` envs is ``B`` frames.
    """

    lr: float = 5e-4  # optimiser learning rate (pymarl's QMIX default)
    gamma: float = 0.99  # discount of the TD(0) target
    batch_size: int = 128  # transitions per gradient update, sampled from the replay buffer
    buffer_size: int = 100_000  # replay buffer capacity in transitions (oldest dropped first)
    frames_per_batch: int = 1_000  # env frames collected between rounds of updates
    updates_per_batch: int = 50  # gradient updates after each collected batch
    # a denser start: the batches collected within the first warmup_frames frames get warmup_updates_per_batch
    # updates each instead (0: no warm-up), so the greedy policy of the first evaluations has had more updates
    warmup_frames: int = 0
    warmup_updates_per_batch: int = 0
    eps_init: float = 1.0  # epsilon-greedy: initial probability of a uniformly random action (per agent)
    eps_end: float = 0.05  # epsilon after annealing
    eps_anneal_frames: int = 50_000  # frames over which epsilon goes linearly from eps_init to eps_end
    # float in (0, 1): Polyak SoftUpdate with tau=target_update after every update;
    # int >= 1: HardUpdate, target networks copied every `target_update` updates.
    target_update: float | int = 0.005
    hidden_sizes: tuple[int, ...] = (64, 64)  # per-agent Q-network hidden layers; () is a linear Q-network
    activation: str = "relu"  # hidden activation: "relu", "tanh" or "elu"
    share_params: bool = True  # one Q-network for all agents of a group (else one per agent)
    agent_id: bool = True  # append a one-hot agent id to the observations (lets a shared network specialise)
    max_grad_norm: float | None = 10.0  # clip the global gradient norm to this; None disables clipping
    optimizer: str = "adam"  # "adam" or "rmsprop" (RMSprop with alpha=0.99, eps=1e-5, as in pymarl)
    lr_end: float | None = None  # None: lr throughout; else lr decays linearly to lr_end at total_frames
    mixing_embed_dim: int = 32  # QMIX only: width of the hypernetwork-generated mixing layer
    # QMIX, OW-/CW-QMIX: layers of the hypernetworks that make the mixing weights: 1 (TorchRL's QMixer, one Linear
    # each, as pymarl) or 2 (Linear -> ReLU -> Linear of hypernet_embed units: pymarl2's tuned QMIX)
    hypernet_layers: int = 1
    hypernet_embed: int = 64  # QMIX with hypernet_layers=2: the hypernetworks' hidden width
    loss_function: str = "l2"  # TD-error loss: "l2", "l1" or "smooth_l1"
    n_steps: int = 1  # TD target over n steps (TorchRL's MultiStep on collected batches); 1 is TD(0)
    # QMIX only: what the mixer's hypernetworks read: "state" (the root "state"), "observations" (every agent's
    # observation of the group, as TorchRL's QMIX example and BenchMARL do without a state) or "auto" (the state
    # where the env has one, else the observations, said once in the log)
    mixer_input: str = "auto"
    # TD(lambda) targets over replayed sequences (TorchRL's TDLambda estimator; pymarl2's QMIX: 0.6); None is TD(0).
    # Any lambda replays sequences (seq_len steps), also for MLP agents.
    td_lambda: float | None = None
    # double Q-learning for IQL/VDN/QMIX: the next action by the online agents, its value by the target agents (and
    # mixer). The successors fix their own: QPLEX and Weighted QMIX take the online agents' action, QTRAN the target's
    double_q: bool = False
    # standardise the (team) reward with running mean/std before storing it (pymarl's standardise_rewards)
    standardise_rewards: bool = False
    qplex_heads: int = 4  # QPLEX only: attention heads of the duplex dueling mixer (its width: mixing_embed_dim)
    qplex_stop_gradient: bool = True  # QPLEX only: detach the advantages under lambda, as its code (QPLEXMixer)
    joint_hidden: int = 64  # QTRAN's Q_jt / V_jt and Weighted QMIX's central mixer: hidden width (2 layers)
    lambda_opt: float = 1.0  # QTRAN only: weight of L_opt (pymarl: 1)
    lambda_nopt: float = 0.1  # QTRAN only: weight of L_nopt (pymarl: 0.1)
    wqmix_alpha: float = 0.1  # OW-/CW-QMIX only: the weight alpha of the down-weighted joint actions (paper: 0.1)

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first field whose value makes no sense."""
        self.check_optimisation()
        self.check_probabilities("gamma", "eps_init", "eps_end")
        self.check_ints("batch_size", "buffer_size", "frames_per_batch", "updates_per_batch", "eps_anneal_frames",
                        "mixing_embed_dim", "n_steps")
        self.check_not_above("batch_size", "buffer_size", "a sample cannot exceed the buffer")
        self.check_not_above("eps_end", "eps_init", "epsilon anneals downwards")
        self.check_ints("warmup_frames", "warmup_updates_per_batch", minimum=0)
        if self.warmup_frames and not self.warmup_updates_per_batch:
            raise self.bad("warmup_updates_per_batch", f"an int >= 1 with warmup_frames={self.warmup_frames} (the "
                                                       f"updates of each warm-up batch); or set warmup_frames=0")
        tu = self.target_update
        if isinstance(tu, bool) or not (isinstance(tu, int) and tu >= 1 or isinstance(tu, float) and 0.0 < tu < 1.0):
            raise self.bad("target_update", "a float in (0, 1) (soft update tau) or an int >= 1 (hard update period)")
        self.check_networks(empty_ok=True)
        self.check_choice("loss_function", LOSS_FUNCTIONS)
        self.check_choice("mixer_input", MIXER_INPUTS)
        self.check_recurrence()
        self.check_comm()
        self.check_number("td_lambda", 0.0, 1.0, none_ok=True)
        self.check_bools("double_q", "standardise_rewards", "qplex_stop_gradient")
        self.check_ints("qplex_heads", "joint_hidden", "hypernet_embed", "hypernet_layers")
        self.check_choice("hypernet_layers", HYPERNET_LAYERS)
        self.check_number("lambda_opt", 0.0)
        self.check_number("lambda_nopt", 0.0)
        self.check_number("wqmix_alpha", 0.0, 1.0, low_open=True)
        if self.td_lambda is not None and self.n_steps > 1:
            raise self.bad("n_steps", "1 when td_lambda is set (TD(lambda) already mixes every n-step return)")


def make_q_policy(env: EnvBase, group: str, cfg: ValueConfig,
                  value_key=None) -> tuple[TensorDictSequential, EGreedyModule]:
    """Greedy per-agent Q-policy of ``group`` and its epsilon-greedy exploration module.

    Reads ``(group, "observation") [*B, n, obs_dim]``; writes ``(group, "action_value") [*B, n, A]`` (or
    ``value_key``), ``(group, "action") [*B, n]`` (the argmax) and ``(group, "chosen_action_value") [*B, n, 1]``.

    >>> import envs, torch
    >>> env = envs.make_env("navigation", num_envs=4, seed=0)
    >>> policy, egreedy = make_q_policy(env, "agents", ValueConfig(hidden_sizes=(8,)))
    >>> policy(env.reset())["agents", "action_value"].shape
    torch.Size([4, 3, 5])
    """
    obs_dim = env.full_observation_spec[group, "observation"].shape[-1]
    group_action_spec = env.full_action_spec_unbatched[group, "action"]  # Categorical, shape (n_agents,)
    n_agents = group_action_spec.shape[0]
    agent_action_spec = group_action_spec[0]  # one agent's spec, shape (): QValueModule wants it, not the group's
    n_actions = agent_action_spec.space.n
    value_key = (group, "action_value") if value_key is None else value_key
    if cfg.agent_net == "gru":
        q_values = recurrent_agent_module(cfg, env, group, obs_dim, n_actions, out_key=value_key)
    elif cfg.comm is not None:
        q_values = TensorDictModule(agent_net(cfg, env, obs_dim, n_actions, n_agents, comm=True),
                                    in_keys=[(group, "observation")], out_keys=[value_key])
    else:
        mlp = MultiAgentMLP(obs_dim + (n_agents if cfg.agent_id else 0), n_actions, n_agents, centralized=False,
                            share_params=cfg.share_params, device=env.device, depth=len(cfg.hidden_sizes),
                            num_cells=list(cfg.hidden_sizes), activation_class=cfg.activation_class)
        net = nn.Sequential(AgentIdEncoder(n_agents), mlp) if cfg.agent_id else mlp
        q_values = TensorDictModule(net, in_keys=[(group, "observation")], out_keys=[value_key])
    greedy = QValueModule(action_value_key=value_key, spec=agent_action_spec,
                          out_keys=[(group, "action"), value_key, (group, "chosen_action_value")])
    policy = TensorDictSequential(q_values, greedy)
    egreedy = EGreedyModule(spec=group_action_spec, eps_init=float(cfg.eps_init), eps_end=float(cfg.eps_end),
                            annealing_num_steps=cfg.eps_anneal_frames, action_key=(group, "action"),
                            device=env.device)
    return policy, egreedy


def make_target_updater(loss, cfg: ValueConfig) -> SoftUpdate | HardUpdate:
    """``SoftUpdate(tau=cfg.target_update)`` for a float, ``HardUpdate`` every ``cfg.target_update`` updates for an int.

    The copy lands on every ``target_update``-th ``step()`` on either TorchRL this project supports: torchrl 0.15's
    ``HardUpdate`` copies on every ``value_network_update_interval``-th call, 0.14's when its counter (from 0)
    equalled the interval, i.e. on every ``(interval + 1)``-th call, so there the interval is ``target_update - 1``.
    """
    if isinstance(cfg.target_update, float):
        return SoftUpdate(loss, tau=cfg.target_update)
    interval = cfg.target_update if torchrl_version() >= (0, 15) else cfg.target_update - 1
    return HardUpdate(loss, value_network_update_interval=interval)


def _only_group(env: EnvBase) -> str:
    (group,) = group_map(env)  # check_compatible has refused multi-group envs
    return group


def _policy_intermediates(group: str) -> ExcludeTransform:
    # the action values are recomputed by the loss; storing them would only fill the buffer
    return ExcludeTransform((group, "action_value"), (group, "chosen_action_value"))


def _parts(loss, policy, egreedy, cfg: ValueConfig, process_batch, env: EnvBase, reward_key,
           loss_keys: tuple[str, ...] = ("loss",)) -> AlgorithmParts:
    if not cfg.td_lambda:  # None, or lambda 0, which is TD(0) (TorchRL 0.14's vectorised TD(lambda) fails at 0)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    else:
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.gamma, lmbda=cfg.td_lambda)
    if cfg.standardise_rewards:
        # a submodule of the loss, so checkpoints (the loss's state_dict) keep its running statistics
        loss.reward_standardiser = StandardiseRewards(reward_key)
        process_batch = Compose(process_batch, loss.reward_standardiser)
    process_batch, seq_len = in_sequences(process_batch, env, cfg)
    return AlgorithmParts(loss=loss, policy=policy, exploration_policy=TensorDictSequential(policy, egreedy),
                          target_updater=make_target_updater(loss, cfg), exploration_module=egreedy,
                          on_policy=False, process_batch=process_batch, loss_keys=loss_keys, seq_len=seq_len)


class DoubleQMixerLoss(QMixerLoss):
    """``QMixerLoss`` with a double-Q target: the next joint action is the online agents' greedy one, its value
    ``Q_tot`` the target agents' and target mixer's at that action (van Hasselt et al.; pymarl's ``double_q``).
    ``QMixerLoss`` itself takes the next action from the target agents.

    The rest is ``QMixerLoss``'s: predicted ``Q_tot(s, u)`` of the online networks, the target from the value
    estimator (TD(0) or TD(λ)) given the next values, ``{"loss": scalar}`` out. Discrete (categorical) actions.

    >>> import envs
    >>> from marl_trl.algorithms import build
    >>> parts = build("vdn", envs.make_env("two_step", num_envs=4, seed=0), double_q=True, hidden_sizes=(8,))
    >>> batch = parts.process_batch(parts.policy(envs.make_env("two_step", num_envs=4).rollout(2)))
    >>> type(parts.loss).__name__, parts.loss(batch)["loss"].shape
    ('DoubleQMixerLoss', torch.Size([]))
    """

    @torch.no_grad()
    def next_values(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``Q_tot^target(s', argmax_u Q^online(o', u))`` ``[*B, 1]`` for the ``"next"`` entries of ``tensordict``."""
        keys = self.tensor_keys
        online = step_mdp(tensordict, keep_other=False)
        target = online.clone()
        with self.local_value_network_params.data.to_module(self.local_value_network, preserve_module_state=False):
            action = self.local_value_network(online).get(keys.action)  # [*B, n]
        with self.target_local_value_network_params.to_module(self.local_value_network,
                                                              preserve_module_state=False):
            q = self.local_value_network(target).get(keys.action_value)  # [*B, n, A]
        target.set(keys.local_value, q.gather(-1, action.unsqueeze(-1)))
        with self.target_mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            return self.mixer_network(target).get(keys.global_value)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        td = tensordict.clone(False)
        with self.local_value_network_params.to_module(self.local_value_network, preserve_module_state=False):
            self.local_value_network(td)
        action = tensordict.get(keys.action)
        td.set(keys.local_value, td.get(keys.action_value).gather(-1, action.unsqueeze(-1)))
        with self.mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            self.mixer_network(td)
        predicted = td.get(keys.global_value).squeeze(-1)
        target = self.value_estimator.value_estimate(td, target_params=self._cached_target_params,
                                                     next_value=self.next_values(td)).squeeze(-1)
        return TensorDict({"loss": distance_loss(predicted, target, self.loss_function).mean()}, [])


def build_iql(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """Independent Q-learning: ``DQNLoss`` over the agent dimension, per-agent rewards and done flags.

    ``process_batch`` only drops the policy's intermediate keys.

    >>> import envs
    >>> parts = build_iql(envs.make_env("navigation", num_envs=2, seed=0), ValueConfig(hidden_sizes=(8,)))
    >>> sorted(parts.loss.tensor_keys.reward), parts.loss.action_space
    (['agents', 'reward'], 'categorical')
    """
    g = _only_group(env)
    policy, egreedy = make_q_policy(env, g, cfg)
    loss = DQNLoss(policy, action_space=env.full_action_spec_unbatched[g, "action"], delay_value=True,
                   loss_function=cfg.loss_function, double_dqn=cfg.double_q)
    # done/terminated at the reward's shape [*B, n, 1], so each agent's target is its own
    loss.set_keys(action=(g, "action"), action_value=(g, "action_value"), value=(g, "chosen_action_value"),
                  reward=(g, "reward"), done=(g, "done"), terminated=(g, "terminated"))
    # per-agent done flags where the env has root ones only (VMAS, LBForaging)
    process_batch = Compose(GroupDoneFlags([g]), _policy_intermediates(g),
                            NStepReturns(cfg.n_steps, cfg.gamma, reward_key=(g, "reward")))
    return _parts(loss, policy, egreedy, cfg, process_batch, env, (g, "reward"))


def _build_mixed(env: EnvBase, cfg: ValueConfig, mixer: nn.Module, mixer_in_keys: list) -> AlgorithmParts:
    g = _only_group(env)
    policy, egreedy = make_q_policy(env, g, cfg)
    mixer = TensorDictModule(mixer, in_keys=mixer_in_keys, out_keys=["chosen_action_value"])  # [*B, 1]
    loss_cls = DoubleQMixerLoss if cfg.double_q else QMixerLoss
    loss = loss_cls(policy, mixer, action_space=env.full_action_spec_unbatched[g, "action"], delay_value=True,
                    loss_function=cfg.loss_function)
    # the team value is trained on a team reward and the root done flags, both [*B, 1]
    loss.set_keys(local_value=(g, "chosen_action_value"), global_value="chosen_action_value", action=(g, "action"),
                  action_value=(g, "action_value"), reward="reward", done="done", terminated="terminated")
    return team_parts(loss, policy, egreedy, cfg, env, g)


def team_parts(loss, policy, egreedy, cfg: ValueConfig, env: EnvBase, group: str,
               loss_keys: tuple[str, ...] = ("loss",)) -> AlgorithmParts:
    """The parts of a team-value loss (VDN, QMIX and their successors): data stored with the agent-mean team reward
    ``("next", "reward") [*B, 1]``, without the policy's intermediate keys, n-step/standardised/cut into sequences
    as the config says; the target updater and the value estimator of ``cfg``."""
    process_batch = Compose(TeamReward(group, reduction="mean", out_key="reward"), _policy_intermediates(group),
                            NStepReturns(cfg.n_steps, cfg.gamma, reward_key="reward"))
    return _parts(loss, policy, egreedy, cfg, process_batch, env, "reward", loss_keys)


def build_vdn(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """VDN: ``QMixerLoss`` with ``VDNMixer`` (``Q_tot = sum_i Q_i``) on the agent-mean team reward.

    >>> import envs
    >>> parts = build_vdn(envs.make_env("navigation", num_envs=2, seed=0), ValueConfig(hidden_sizes=(8,)))
    >>> type(parts.loss.mixer_network.module).__name__
    'VDNMixer'
    """
    g = _only_group(env)
    n_agents = len(group_map(env)[g])
    return _build_mixed(env, cfg, VDNMixer(n_agents=n_agents, device=env.device), [(g, "chosen_action_value")])


def build_qmix(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """QMIX: ``QMixerLoss`` with a ``QMixer`` conditioned on the root ``"state"`` (or, without one, the agents' joint
    observations: ``ValueConfig.mixer_input``), on the agent-mean team reward.

    >>> import envs
    >>> parts = build_qmix(envs.make_env("navigation", num_envs=2, seed=0), ValueConfig(mixing_embed_dim=8))
    >>> parts.loss.mixer_network.module.embed_dim, parts.loss.mixer_network.in_keys
    (8, [('agents', 'chosen_action_value'), 'state'])
    """
    g = _only_group(env)
    n_agents = len(group_map(env)[g])
    key = mixer_key(env, g, cfg)
    if key != "state":
        log.info("qmix: this env has no root 'state'; the mixer reads the agents' joint observations %s "
                 "(mixer_input='observations')", key)
    state_shape = env.full_observation_spec[key].shape[len(env.batch_size):]
    return _build_mixed(env, cfg, make_qmixer(state_shape, n_agents, cfg, env.device),
                        [(g, "chosen_action_value"), key])


def make_qmixer(state_shape, n_agents: int, cfg: ValueConfig, device) -> QMixer:
    """TorchRL's ``QMixer`` (``cfg.hypernet_layers == 1``) or the :class:`~marl_trl.nn.mixers.DeepHyperQMixer`."""
    if cfg.hypernet_layers == 1:
        return QMixer(state_shape=state_shape, mixing_embed_dim=cfg.mixing_embed_dim, n_agents=n_agents,
                      device=device)
    return DeepHyperQMixer(state_shape=state_shape, mixing_embed_dim=cfg.mixing_embed_dim, n_agents=n_agents,
                           hypernet_embed=cfg.hypernet_embed, device=device)


def mixer_key(env: EnvBase, group: str, cfg: ValueConfig):
    """What the QMIX mixer reads: ``"state"`` or ``(group, "observation")`` (see ``ValueConfig.mixer_input``)."""
    has_state = "state" in env.full_observation_spec.keys()
    if cfg.mixer_input == "state" or (cfg.mixer_input == "auto" and has_state):
        return "state"
    return (group, "observation")


def needs_state(cfg: ValueConfig | None) -> bool:
    """QMIX needs a root state only when told to read it (``mixer_input="state"``)."""
    return cfg is not None and cfg.mixer_input == "state"


#: this family's registry entries (read by :mod:`marl_trl.algorithms.registry`).
SPECS = (
    AlgorithmSpec(name="iql", config_cls=ValueConfig, builder=build_iql, action_spaces=frozenset({"discrete"}),
                  description="independent Q-learning (DQNLoss per agent)"),
    AlgorithmSpec(name="vdn", config_cls=ValueConfig, builder=build_vdn, action_spaces=frozenset({"discrete"}),
                  needs_root_done=True, description="value decomposition networks (QMixerLoss + VDNMixer)"),
    AlgorithmSpec(name="qmix", config_cls=ValueConfig, builder=build_qmix, action_spaces=frozenset({"discrete"}),
                  needs_state=needs_state, needs_root_done=True,
                  description="QMIX (QMixerLoss + QMixer on the state, or the joint observations without one)"),
)
