"""The algorithm contract, the value-based config and the algorithm registry.

Every algorithm is built from an env (its specs) and a config, nothing more, into an :class:`AlgorithmParts`: the
TorchRL loss, a greedy policy, a policy for collection (with exploration), the target-network updater, the
exploration module whose schedule the trainer steps, and a ``process_batch`` callable applied to collected data before
it goes into the replay buffer. The registry :data:`ALGORITHMS` maps lower-case names to :class:`AlgorithmSpec`;
:func:`check_compatible` refuses an env whose action space or group layout the algorithm cannot handle *before*
anything is built, with a message that says which algorithms would fit.

>>> import envs
>>> from marl_trl.algorithms import build, list_algorithms
>>> list_algorithms()
['iddpg', 'ippo', 'iql', 'maddpg', 'mappo', 'qmix', 'vdn']
>>> parts = build("qmix", envs.make_env("navigation", num_envs=2, seed=0), hidden_sizes=(16,))
>>> type(parts.loss).__name__, type(parts.target_updater).__name__, parts.on_policy
('QMixerLoss', 'SoftUpdate', False)
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Binary, Bounded, Categorical, MultiCategorical, MultiOneHot, OneHot, TensorSpec, Unbounded
from torchrl.envs import EnvBase
from torchrl.modules import MLP, MultiAgentMLP
from torchrl.objectives import LossModule

__all__ = ["ALGORITHMS", "FIXED_POLICIES", "POLICY_PLACEHOLDER", "AgentIdEncoder", "AgentNet", "AlgorithmParts",
           "AlgorithmSpec", "CentralNet", "RandomActions", "ScheduleGroup", "UpdaterGroup", "ValueConfig",
           "action_space_of", "bad_field", "build", "check_actor_critic_fields", "check_compatible",
           "checkpointable_plan", "default_config", "get_spec", "group_plan", "is_fixed", "list_algorithms",
           "make_fixed_policy", "make_optimizer", "merge_plan", "register_algorithm", "resolve_algorithm",
           "sum_losses"]


# ------------------------------------------------------------------------------------------------------ contract
def identity(tensordict: TensorDictBase) -> TensorDictBase:
    """The ``process_batch`` of algorithms that store collected data as it comes."""
    return tensordict


@dataclass
class AlgorithmParts:
    """What a builder returns; the trainer needs nothing else from the algorithm.

    Attributes:
        loss: the TorchRL ``LossModule`` (or ``{group: LossModule}`` for algorithms with one loss per group); its
            output entries whose names start with ``"loss"`` are summed into the objective (see :func:`sum_losses`).
        policy: greedy policy, usable as ``env.rollout(n, policy)``; writes ``(g, "action")`` for every group.
        exploration_policy: the policy for collection (``policy`` followed by exploration).
        target_updater: ``SoftUpdate``/``HardUpdate`` over ``loss`` (call ``.step()`` after every optimiser step),
            or ``None`` for algorithms without target networks.
        exploration_module: the module whose schedule the trainer advances with ``.step(frames)`` (an
            ``EGreedyModule`` for value-based algorithms), or ``None``.
        on_policy: whether the loss must only see data from the current policy (no replay buffer).
        process_batch: ``tensordict -> tensordict`` applied to collected data before it is stored (e.g. adds the
            root team reward ``QMixerLoss`` reads and drops the policy's intermediate keys).
        loss_keys: the loss entries :func:`sum_losses` adds up (all ``"loss*"`` entries when empty).
        env_transform: a transform the collection env must carry for ``exploration_policy`` (``InitTracker`` for
            Ornstein-Uhlenbeck noise, which restarts where ``"is_init"`` is set), or ``None``. The trainer appends
            it; a hand-written loop wraps its env in ``TransformedEnv(env, parts.env_transform)``.
        config: the validated config the parts were built from.
        name: the registry name of the algorithm.
    """

    loss: LossModule | dict[str, LossModule]
    policy: TensorDictModuleBase
    exploration_policy: TensorDictModuleBase
    target_updater: Any | None = None
    exploration_module: nn.Module | None = None
    on_policy: bool = False
    process_batch: Callable[[TensorDictBase], TensorDictBase] = identity
    loss_keys: tuple[str, ...] = ("loss",)
    env_transform: Any | None = None
    config: Any = None
    name: str = ""

    def losses(self) -> dict[str, LossModule]:
        """``{group or "": loss}``: the loss modules whatever the shape of :attr:`loss`."""
        return dict(self.loss) if isinstance(self.loss, dict) else {"": self.loss}

    def parameters(self) -> Iterator[nn.Parameter]:
        """Every trainable parameter of the loss module(s), each once (what the optimiser steps)."""
        seen: set[int] = set()
        for loss in self.losses().values():
            for p in loss.parameters():
                if p.requires_grad and id(p) not in seen:
                    seen.add(id(p))
                    yield p


def sum_losses(loss_td: TensorDictBase, keys: tuple[str, ...] = ()) -> torch.Tensor:
    """Sum the scalar loss entries of a loss output: ``keys`` when given, else every entry named ``"loss*"``.

    TorchRL's ``DQNLoss``/``QMixerLoss`` return a single ``"loss"``; actor-critic losses return ``loss_objective``,
    ``loss_critic``, ``loss_entropy``; both sum the same way.

    >>> from tensordict import TensorDict
    >>> sum_losses(TensorDict(loss_a=torch.tensor(1.0), loss_b=torch.tensor(2.0), entropy=torch.tensor(5.0)))
    tensor(3.)
    """
    names = list(keys) if keys else [k for k in loss_td.keys() if isinstance(k, str) and k.startswith("loss")]
    if not names:
        raise KeyError(f"no loss entries ('loss*') in the loss output; its keys are {list(loss_td.keys())}.")
    return sum(loss_td.get(k) for k in names)


class AgentIdEncoder(nn.Module):
    """Append a one-hot agent id to every agent's input, so one shared network can still tell agents apart.

    ``[*B, n_agents, d] -> [*B, n_agents, d + n_agents]`` (a named module rather than a lambda, so it pickles).

    Args:
        n_agents: size of the agent dimension (``-2``) and of the one-hot id.

    >>> AgentIdEncoder(2)(torch.zeros(5, 2, 3)).shape
    torch.Size([5, 2, 5])
    >>> AgentIdEncoder(2)(torch.zeros(1, 2, 1))[0].tolist()
    [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents = int(n_agents)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.ndim < 2 or obs.shape[-2] != self.n_agents:
            raise ValueError(f"AgentIdEncoder expected input with shape [*B, n_agents={self.n_agents}, d], "
                             f"got {tuple(obs.shape)}.")
        eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)  # [n_agents, n_agents]
        return torch.cat([obs, eye.expand(*obs.shape[:-2], self.n_agents, self.n_agents)], dim=-1)

    def extra_repr(self) -> str:
        return f"n_agents={self.n_agents}"


class AgentNet(nn.Module):
    """Per-agent network: the agent's inputs concatenated (plus a one-hot id) through a ``MultiAgentMLP``.

    ``(x_1 [*B, n_agents, d_1], ...) -> [*B, n_agents, n_outputs]``; with ``centralized=True`` every agent's output
    sees all agents' inputs (``MultiAgentMLP``'s own flag).

    >>> net = AgentNet(3, 2, n_agents=4, agent_id=True, hidden_sizes=(8,))
    >>> net(torch.zeros(5, 4, 2), torch.zeros(5, 4, 1)).shape
    torch.Size([5, 4, 2])
    """

    def __init__(self, in_features: int, n_outputs: int, n_agents: int, *, agent_id: bool = True,
                 share_params: bool = True, centralized: bool = False, hidden_sizes: tuple[int, ...] = (64, 64),
                 activation_class: type[nn.Module] = nn.Tanh, device=None) -> None:
        super().__init__()
        self.id = AgentIdEncoder(n_agents) if agent_id else None
        self.mlp = MultiAgentMLP(in_features + (n_agents if agent_id else 0), n_outputs, n_agents,
                                 centralized=centralized, share_params=share_params, device=device,
                                 depth=len(hidden_sizes), num_cells=list(hidden_sizes),
                                 activation_class=activation_class)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        return self.mlp(self.id(x) if self.id is not None else x)

    @torch.no_grad()
    def scale_last_layer(self, gain: float) -> None:
        """Multiply the output layer's weights by ``gain`` (MAPPO's small policy-head init, gain 0.01)."""
        last = max(self.mlp.params.keys(), key=int)
        self.mlp.params[last]["weight"].mul_(gain)
        self.mlp.params[last]["bias"].zero_()


class CentralNet(nn.Module):
    """Centralised network of one group: an MLP over the joint input, one output head per agent.

    Inputs are root tensors ``[*B, d]`` (e.g. the global ``"state"``) or per-agent tensors ``[*B, n_agents, d]``
    (flattened to ``[*B, n_agents * d]``), as ``agent_inputs`` says; the output is ``[*B, n_agents, n_outputs]``.
    Each agent has its own head on a shared trunk, so agents with different rewards get different values (unlike a
    shared centralised ``MultiAgentMLP``, whose agents all get the same output).

    >>> net = CentralNet(6 + 4 * 2, 4, agent_inputs=(False, True), hidden_sizes=(8,))
    >>> net(torch.zeros(5, 6), torch.zeros(5, 4, 2)).shape
    torch.Size([5, 4, 1])
    """

    def __init__(self, in_features: int, n_agents: int, n_outputs: int = 1, *, agent_inputs: tuple[bool, ...],
                 hidden_sizes: tuple[int, ...] = (64, 64), activation_class: type[nn.Module] = nn.Tanh,
                 device=None) -> None:
        super().__init__()
        self.n_agents, self.n_outputs, self.agent_inputs = int(n_agents), int(n_outputs), tuple(agent_inputs)
        self.mlp = MLP(in_features=in_features, out_features=self.n_agents * self.n_outputs,
                       depth=len(hidden_sizes), num_cells=list(hidden_sizes), activation_class=activation_class,
                       device=device)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if len(inputs) != len(self.agent_inputs):
            raise ValueError(f"CentralNet expected {len(self.agent_inputs)} inputs, got {len(inputs)}.")
        flat = [t.flatten(-2) if per_agent else t for t, per_agent in zip(inputs, self.agent_inputs, strict=True)]
        x = torch.cat(flat, -1)
        return self.mlp(x).unflatten(-1, (self.n_agents, self.n_outputs))  # [*B, n_agents, n_outputs]


# -------------------------------------------------------------------------------------------------------- config
_OPTIMIZERS = ("adam", "rmsprop")
_LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")
_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


class ConfigBase:
    """Shared set-up of the (frozen) config dataclasses: lists from the CLI or JSON become tuples / dicts, then
    ``validate()`` runs, so a config that exists is a valid one."""

    def __post_init__(self) -> None:
        if isinstance(getattr(self, "hidden_sizes", None), list):
            object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))
        if hasattr(self, "group_algorithms"):
            object.__setattr__(self, "group_algorithms", dict(self.group_algorithms or {}))
        self.validate()

    def validate(self) -> None:  # pragma: no cover - every config defines its own
        raise NotImplementedError


@dataclass(frozen=True)
class ValueConfig(ConfigBase):
    """Hyper-parameters of the value-based algorithms (IQL, VDN, QMIX); validated on construction.

    Frames are env transitions: one step of a batch of ``B`` envs is ``B`` frames.
    """

    lr: float = 5e-4  # optimiser learning rate (pymarl's QMIX default)
    gamma: float = 0.99  # discount of the TD(0) target
    batch_size: int = 128  # transitions per gradient update, sampled from the replay buffer
    buffer_size: int = 100_000  # replay buffer capacity in transitions (oldest dropped first)
    frames_per_batch: int = 1_000  # env frames collected between rounds of updates
    updates_per_batch: int = 50  # gradient updates after each collected batch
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
    mixing_embed_dim: int = 32  # QMIX only: width of the hypernetwork-generated mixing layer
    loss_function: str = "l2"  # TD-error loss: "l2", "l1" or "smooth_l1"
    n_steps: int = 1  # TD target over n steps (TorchRL's MultiStep on collected batches); 1 is TD(0)

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first field whose value makes no sense."""

        def bad(name: str, want: str) -> ValueError:
            return ValueError(f"{type(self).__name__}.{name} must be {want}, got {getattr(self, name)!r}.")

        def positive_int(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise bad(name, "an int >= 1")

        def probability(name: str) -> None:
            v = getattr(self, name)
            if not _is_number(v) or not 0.0 <= v <= 1.0:
                raise bad(name, "a number in [0, 1]")

        if not _is_number(self.lr) or not math.isfinite(self.lr) or self.lr <= 0:
            raise bad("lr", "a finite number > 0")
        probability("gamma")
        for name in ("batch_size", "buffer_size", "frames_per_batch", "updates_per_batch", "eps_anneal_frames",
                     "mixing_embed_dim", "n_steps"):
            positive_int(name)
        if self.batch_size > self.buffer_size:
            raise ValueError(f"{type(self).__name__}.batch_size ({self.batch_size}) must not exceed "
                             f"buffer_size ({self.buffer_size}).")
        probability("eps_init")
        probability("eps_end")
        if self.eps_end > self.eps_init:
            raise bad("eps_end", f"<= eps_init ({self.eps_init}): epsilon anneals downwards")
        tu = self.target_update
        if isinstance(tu, bool) or not _is_number(tu):
            raise bad("target_update", "a float in (0, 1) (soft update tau) or an int >= 1 (hard update period)")
        if isinstance(tu, int) and tu < 1 or isinstance(tu, float) and not 0.0 < tu < 1.0:
            raise bad("target_update", "a float in (0, 1) (soft update tau) or an int >= 1 (hard update period)")
        if not isinstance(self.hidden_sizes, tuple) or not all(
                isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.hidden_sizes):
            raise bad("hidden_sizes", "a tuple of ints >= 1")
        if self.activation not in _ACTIVATIONS:
            raise bad("activation", f"one of {sorted(_ACTIVATIONS)}")
        for name in ("share_params", "agent_id"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "a bool")
        mg = self.max_grad_norm
        if mg is not None and (not _is_number(mg) or not math.isfinite(mg) or mg <= 0):
            raise bad("max_grad_norm", "a finite number > 0 or None")
        if self.optimizer not in _OPTIMIZERS:
            raise bad("optimizer", f"one of {list(_OPTIMIZERS)}")
        if self.loss_function not in _LOSS_FUNCTIONS:
            raise bad("loss_function", f"one of {list(_LOSS_FUNCTIONS)}")

    @property
    def activation_class(self) -> type[nn.Module]:
        return _ACTIVATIONS[self.activation]


def make_optimizer(parts: AlgorithmParts, cfg: Any | None = None) -> torch.optim.Optimizer:
    """The optimiser over every trainable parameter of ``parts.loss`` (``cfg`` defaults to ``parts.config``).

    ``cfg.optimizer`` ``"adam"`` gives ``Adam(lr)``; ``"rmsprop"`` gives ``RMSprop(lr, alpha=0.99, eps=1e-5)``, the
    settings of pymarl's QMIX.
    """
    cfg = parts.config if cfg is None else cfg
    params = list(parts.parameters())
    if not params:
        raise ValueError(f"algorithm {parts.name!r} has no trainable parameters to optimise.")
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr)
    if cfg.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=cfg.lr, alpha=0.99, eps=1e-5)
    raise ValueError(f"unknown optimizer {cfg.optimizer!r}; valid ones are {list(_OPTIMIZERS)}.")


# ------------------------------------------------------------------------------------------------------ registry
@dataclass(frozen=True)
class AlgorithmSpec:
    """A registry entry.

    Attributes:
        name: registry name (lower case), e.g. ``"qmix"``.
        config_cls: the config dataclass; ``config_cls()`` gives the defaults.
        builder: ``builder(env, cfg) -> AlgorithmParts``.
        action_spaces: the action spaces it handles, e.g. ``{"discrete"}`` (names from :func:`action_space_of`).
        multi_group: whether it can train an env with several agent groups.
        on_policy: whether it learns only from data of the current policy.
        needs_state: whether it reads the env's global ``"state"`` at the root (e.g. QMIX's mixer).
        needs_root_done: whether its loss reads root ``"done"``/``"terminated"`` (team-value losses).
        description: one line for ``--help`` listings.
    """

    name: str
    config_cls: type
    builder: Callable[[EnvBase, Any], AlgorithmParts]
    action_spaces: frozenset[str] = field(default_factory=lambda: frozenset({"discrete"}))
    multi_group: bool = False
    on_policy: bool = False
    needs_state: bool = False
    needs_root_done: bool = False
    description: str = ""


#: name -> spec; value-based algorithms register themselves when :mod:`marl_trl.algorithms.value` is imported.
ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(spec: AlgorithmSpec) -> AlgorithmSpec:
    """Add ``spec`` to :data:`ALGORITHMS` (a name can be registered once)."""
    if spec.name in ALGORITHMS and ALGORITHMS[spec.name] is not spec:
        raise ValueError(f"algorithm {spec.name!r} is already registered.")
    ALGORITHMS[spec.name] = spec
    return spec


def list_algorithms() -> list[str]:
    """Names of the registered algorithms, sorted."""
    return sorted(ALGORITHMS)


def get_spec(name: str) -> AlgorithmSpec:
    """The registry entry of ``name``; an unknown name raises a ``ValueError`` listing the valid ones."""
    if not isinstance(name, str) or name.lower() not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; registered algorithms are {list_algorithms()}.")
    return ALGORITHMS[name.lower()]


def _fields(config_cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(config_cls)]


def _check_overrides(name: str, config_cls: type, overrides: dict) -> None:
    unknown = sorted(set(overrides) - set(_fields(config_cls)))
    if unknown:
        raise TypeError(f"unknown config field(s) {unknown} for algorithm {name!r}; valid fields of "
                        f"{config_cls.__name__} are {_fields(config_cls)}.")


def default_config(name: str, **overrides) -> Any:
    """The default config of algorithm ``name`` with ``overrides`` applied (and validated).

    >>> default_config("qmix", lr=1e-3).lr
    0.001
    """
    spec = get_spec(name)
    _check_overrides(spec.name, spec.config_cls, overrides)
    return spec.config_cls(**overrides)


def action_space_of(spec: TensorSpec) -> str:
    """Name of the action space of ``spec``, the vocabulary of :attr:`AlgorithmSpec.action_spaces`.

    ``"discrete"`` (``Categorical``: integer actions), ``"continuous"`` (floating ``Bounded``/``Unbounded``),
    ``"one-hot"`` (``OneHot``), else the spec's class name (e.g. ``"MultiCategorical"``).

    >>> action_space_of(Categorical(5, shape=(3,))), action_space_of(Bounded(-1.0, 1.0, shape=(3, 2)))
    ('discrete', 'continuous')
    """
    if isinstance(spec, (MultiCategorical, MultiOneHot, Binary)):
        return type(spec).__name__
    if isinstance(spec, Categorical):
        return "discrete"
    if isinstance(spec, OneHot):
        return "one-hot"
    if isinstance(spec, (Bounded, Unbounded)) and spec.dtype.is_floating_point:
        return "continuous"
    return type(spec).__name__


def _fitting(space: str, multi_group: bool) -> list[str]:
    return [n for n, s in sorted(ALGORITHMS.items()) if space in s.action_spaces and (s.multi_group or not multi_group)]


def _fitting_any_space(multi_group: bool) -> list[str]:
    return [n for n, s in sorted(ALGORITHMS.items()) if s.multi_group or not multi_group]


def check_compatible(name: str, env: EnvBase, group_algorithms: Mapping[str, str] | None = None) -> None:
    """Raise a ``ValueError`` when algorithm ``name`` cannot train ``env``; nothing is built.

    Checks, in order: the name is registered; the number of groups (single-group algorithms refuse several groups);
    the groups named in ``group_algorithms`` (a per-group mapping, see :func:`resolve_algorithm`) exist; every
    group's action space against the algorithm that group runs; the per-group reward ``(g, "reward")``; the root
    ``"state"`` (for mixers that read it) and the root ``"done"``/``"terminated"`` (for team-value losses). Messages
    name the group, the space and the registered algorithms that would fit.
    """
    spec = get_spec(name)
    groups = list(env.group_map)
    multi = len(groups) > 1
    if multi and not spec.multi_group:
        raise ValueError(f"{spec.name} trains a single agent group, but this env has {len(groups)} groups {groups}; "
                         f"algorithms that handle several groups: {_fitting_any_space(multi_group=True) or 'none'}.")
    plan = dict(group_algorithms or {})
    unknown = [g for g in plan if g not in groups]
    if unknown:
        raise ValueError(f"the per-group mapping names group(s) {unknown} that this env does not have; its groups "
                         f"are {groups}.")
    action_spec = env.full_action_spec
    for g in groups:
        if (g, "action") not in action_spec.keys(True, True):
            raise ValueError(f"{spec.name} needs an action entry ({g!r}, 'action') in the env's action spec; "
                             f"found {list(action_spec.keys(True, True))}.")
        a = action_spec[g, "action"]
        space = action_space_of(a)
        algo = plan.get(g, spec.name)
        if is_fixed(algo):
            continue
        algo_spec = get_spec(algo)
        if space not in algo_spec.action_spaces:
            fits = _fitting(space, multi) or f"none registered for {space} actions"
            shape = tuple(a.shape[len(env.batch_size):])
            raise ValueError(f"{algo_spec.name} supports {sorted(algo_spec.action_spaces)} actions, but group {g!r} "
                             f"has {space} actions ({type(a).__name__}, per-env shape {shape}); algorithms that fit: "
                             f"{fits}.")
        if (g, "reward") not in env.full_reward_spec.keys(True, True):
            raise ValueError(f"{spec.name} needs a per-agent reward ({g!r}, 'reward'); the env's reward keys are "
                             f"{env.reward_keys}.")
    if spec.needs_state and "state" not in env.full_observation_spec.keys():
        fits = [n for n in _fitting(action_space_of(action_spec[groups[0], "action"]), multi)
                if not ALGORITHMS[n].needs_state]
        raise ValueError(f"{spec.name} mixes agent values conditioned on a global 'state' at the root of the "
                         f"observation spec, which this env lacks; algorithms without that need: {fits}.")
    if spec.needs_root_done:
        done_keys = env.full_done_spec.keys()
        missing = [k for k in ("done", "terminated") if k not in done_keys]
        if missing:
            raise ValueError(f"{spec.name} reads the root flags {missing} (its loss has one team value), which this "
                             f"env's done spec lacks; it has {env.done_keys}.")


def build(name: str | Mapping[str, str], env: EnvBase, config: Any | None = None, **overrides) -> AlgorithmParts:
    """Check ``env`` fits algorithm ``name``, then build its :class:`AlgorithmParts`.

    Args:
        name: a registered algorithm (see :func:`list_algorithms`), or a per-group mapping
            ``{group: algorithm or fixed policy}`` (see :func:`resolve_algorithm`).
        env: the TorchRL env to train on (only its specs, group map and device are read).
        config: a config of the algorithm's config class; ``None`` uses the defaults.
        **overrides: config fields to replace (unknown fields raise a ``TypeError`` listing the valid ones).
    """
    name, plan = resolve_algorithm(name)
    if plan:
        overrides = merge_plan(overrides, plan)
    spec = get_spec(name)
    if config is None:
        config = default_config(spec.name, **overrides)
    else:
        if not isinstance(config, spec.config_cls):
            raise TypeError(f"config for {spec.name!r} must be a {spec.config_cls.__name__}, "
                            f"got {type(config).__name__}.")
        _check_overrides(spec.name, spec.config_cls, overrides)
        config = dataclasses.replace(config, **overrides) if overrides else config
        config.validate()
    check_compatible(spec.name, env, getattr(config, "group_algorithms", None))
    parts = spec.builder(env, config)
    parts.config, parts.name, parts.on_policy = config, spec.name, spec.on_policy
    return parts


# -------------------------------------------------------------------------------------------- per-group training
#: fixed (non-learning) policies a group can be held to by name in a per-group mapping: uniform random actions.
#: A mapping may also give a checkpoint path (``str`` or ``os.PathLike`` ending in ``.pt``: the group's greedy policy
#: from that marl-trl checkpoint) or a TorchRL policy module (a scripted policy writing ``(group, "action")``).
FIXED_POLICIES = ("random",)
#: placeholder stored in a checkpoint's config for a group held to a policy object (modules are not checkpointed).
POLICY_PLACEHOLDER = "<policy object>"


def is_fixed(entry: Any) -> bool:
    """Whether a per-group entry holds its group fixed: ``"random"``, a ``.pt`` checkpoint path or a policy module.

    >>> is_fixed("random"), is_fixed("runs/prey/checkpoint.pt"), is_fixed("mappo")
    (True, True, False)
    """
    if isinstance(entry, TensorDictModuleBase):
        return True
    return isinstance(entry, str) and (entry.lower() in FIXED_POLICIES or entry.endswith(".pt"))


def _plan_entry(g: Any, a: Any) -> Any:
    if not isinstance(g, str):
        raise TypeError(f"a per-group mapping maps group names to algorithms, got the key {g!r}.")
    if isinstance(a, TensorDictModuleBase):
        return a
    if isinstance(a, os.PathLike):
        a = os.fspath(a)
    if not isinstance(a, str):
        raise TypeError(f"group {g!r}: a per-group entry is an algorithm name, 'random', a checkpoint path (.pt) or "
                        f"a TorchRL policy module (TensorDictModuleBase), got {type(a).__name__} {a!r}.")
    if a.endswith(".pt"):
        return a
    if a.lower() not in FIXED_POLICIES and a.lower() not in ALGORITHMS:
        raise ValueError(f"group {g!r}: unknown algorithm {a!r}; registered algorithms are {list_algorithms()}, "
                         f"fixed policies are {list(FIXED_POLICIES)}, a checkpoint path (.pt) or a policy module.")
    return a.lower()


def resolve_algorithm(algorithm: str | Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(registry name, per-group plan)`` of an algorithm argument.

    A name gives ``(name, {})``. A mapping ``{group: entry}`` gives the first learning algorithm and the mapping
    itself, which becomes the config's ``group_algorithms``: groups it names run that algorithm, or are held fixed
    (they act and do not learn) to ``"random"`` (uniform actions), to the greedy policy of a marl-trl checkpoint
    (a ``.pt`` path, trained on an env of the same layout) or to a given TorchRL policy module (a scripted policy
    that writes ``(group, "action")``); the groups it does not name run the first algorithm. Every learning group
    must use the same family (one config class, e.g. ``mappo`` with ``ippo``, or ``maddpg`` with ``iddpg``),
    because a run has one update scheme: on-policy epochs or off-policy replay.

    >>> resolve_algorithm("mappo")
    ('mappo', {})
    >>> resolve_algorithm({"adversaries": "mappo", "agents": "random"})
    ('mappo', {'adversaries': 'mappo', 'agents': 'random'})
    """
    if isinstance(algorithm, str):
        return get_spec(algorithm).name, {}
    if not isinstance(algorithm, Mapping) or not algorithm:
        raise TypeError(f"algorithm must be a registered name or a non-empty {{group: algorithm}} mapping, "
                        f"got {algorithm!r}.")
    plan = {g: _plan_entry(g, a) for g, a in algorithm.items()}
    learners = [a for a in plan.values() if not is_fixed(a)]
    if not learners:
        raise ValueError(f"the per-group mapping {plan} has no learning group; give at least one group an algorithm "
                         f"from {per_group_algorithms()}.")
    first = get_spec(learners[0])
    if "group_algorithms" not in _fields(first.config_cls):
        raise ValueError(f"{first.name} trains every group alike and takes no per-group mapping; algorithms that do: "
                         f"{per_group_algorithms()}.")
    for a in learners:
        if ALGORITHMS[a].config_cls is not first.config_cls:
            same = [n for n, s in sorted(ALGORITHMS.items()) if s.config_cls is first.config_cls]
            raise ValueError(f"the per-group mapping {plan} mixes {first.name} with {a}; one run has one update "
                             f"scheme, so every learning group must use the same family: {same} with {first.name}.")
    return first.name, plan


def checkpointable_plan(plan: Mapping[str, Any]) -> dict[str, str]:
    """``plan`` with policy modules replaced by :data:`POLICY_PLACEHOLDER` (what a checkpoint stores)."""
    return {g: POLICY_PLACEHOLDER if isinstance(a, TensorDictModuleBase) else a for g, a in plan.items()}


def per_group_algorithms() -> list[str]:
    """The registered algorithms that take a per-group mapping (their config has ``group_algorithms``)."""
    return [n for n, s in sorted(ALGORITHMS.items()) if "group_algorithms" in _fields(s.config_cls)]


def merge_plan(overrides: dict, plan: dict[str, str]) -> dict:
    """``overrides`` with ``group_algorithms=plan``; a different ``group_algorithms`` already there is an error."""
    given = overrides.get("group_algorithms")
    if given is not None and checkpointable_plan(given) != checkpointable_plan(plan):
        raise ValueError(f"the per-group mapping {plan} and the override group_algorithms={dict(given)} disagree; "
                         f"give one of them.")
    return {**overrides, "group_algorithms": plan}


def group_plan(env: EnvBase, cfg: Any, default: str) -> dict[str, str]:
    """``{group: algorithm or fixed policy}`` for every group of ``env`` (in env order): ``cfg.group_algorithms`` where
    it names the group, else ``default``."""
    given = dict(getattr(cfg, "group_algorithms", None) or {})
    return {g: given.get(g, default) for g in env.group_map}


def bad_field(cfg, name: str, want: str) -> ValueError:
    """The ``ValueError`` of a config field whose value makes no sense."""
    return ValueError(f"{type(cfg).__name__}.{name} must be {want}, got {getattr(cfg, name)!r}.")


def check_actor_critic_fields(cfg, *, positive_ints=(), probabilities=()) -> None:
    """Validation shared by the per-group (actor-critic) configs: ``lr``, the named ints and probabilities, the
    network fields, ``max_grad_norm``, ``optimizer`` and ``group_algorithms`` (names of the config's own family)."""
    lr = cfg.lr
    if not _is_number(lr) or not math.isfinite(lr) or lr <= 0:
        raise bad_field(cfg, "lr", "a finite number > 0")
    for name in positive_ints:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise bad_field(cfg, name, "an int >= 1")
    for name in probabilities:
        v = getattr(cfg, name)
        if not _is_number(v) or not 0.0 <= v <= 1.0:
            raise bad_field(cfg, name, "a number in [0, 1]")
    if not isinstance(cfg.hidden_sizes, tuple) or not cfg.hidden_sizes or not all(
            isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in cfg.hidden_sizes):
        raise bad_field(cfg, "hidden_sizes", "a non-empty tuple of ints >= 1")
    if cfg.activation not in _ACTIVATIONS:
        raise bad_field(cfg, "activation", f"one of {sorted(_ACTIVATIONS)}")
    for name in ("share_params", "agent_id"):
        if not isinstance(getattr(cfg, name), bool):
            raise bad_field(cfg, name, "a bool")
    mg = cfg.max_grad_norm
    if mg is not None and (not _is_number(mg) or not math.isfinite(mg) or mg <= 0):
        raise bad_field(cfg, "max_grad_norm", "a finite number > 0 or None")
    if cfg.optimizer not in _OPTIMIZERS:
        raise bad_field(cfg, "optimizer", f"one of {list(_OPTIMIZERS)}")
    plan = cfg.group_algorithms
    if not isinstance(plan, dict) or not all(isinstance(k, str) and (isinstance(v, str) or is_fixed(v))
                                             for k, v in plan.items()):
        raise bad_field(cfg, "group_algorithms", "a dict {group: algorithm name, 'random', a checkpoint path (.pt) "
                                                 "or a policy module}")
    family = sorted(n for n, s in ALGORITHMS.items() if s.config_cls is type(cfg))
    for g, a in plan.items():
        if a == POLICY_PLACEHOLDER:
            raise ValueError(f"{type(cfg).__name__}.group_algorithms: group {g!r} was held to a policy object, "
                             f"which a checkpoint does not store; pass the same per-group mapping again, with the "
                             f"policy, e.g. marl_trl.train({{{g!r}: policy, ...}}, resume=...).")
        if not is_fixed(a) and a not in family:
            raise ValueError(f"{type(cfg).__name__}.group_algorithms: group {g!r} asks for {a!r}, but this config "
                             f"trains {family}; valid entries are {family + list(FIXED_POLICIES)}.")


class RandomActions(nn.Module):
    """Uniform random actions of one group's action spec, drawn from torch's global RNG (so runs stay seeded).

    ``obs [*B, n_agents, obs_dim] -> action [*B, *spec.shape]``: the observation only gives the batch shape.

    >>> from torchrl.data import Categorical
    >>> RandomActions(Categorical(5, shape=(3,)))(torch.zeros(2, 3, 4)).shape
    torch.Size([2, 3])
    """

    def __init__(self, spec: TensorSpec) -> None:
        super().__init__()
        self.spec = spec.clone()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.spec.rand(obs.shape[:-2]).to(obs.device)


def _group_module(policy: TensorDictModuleBase, group: str) -> TensorDictModuleBase | None:
    """The part of ``policy`` that writes ``(group, "action")``: the policy itself, or one of its modules."""
    modules = list(policy.module) if isinstance(policy, TensorDictSequential) else []
    writers = [m for m in modules if (group, "action") in m.out_keys]
    if len(writers) == 1 and len(modules) > 1:
        return writers[0]
    return policy if (group, "action") in policy.out_keys else None


def make_fixed_policy(env: EnvBase, group: str, kind: Any = "random") -> TensorDictModuleBase:
    """The policy of a group held fixed (see :data:`FIXED_POLICIES`): reads the group's inputs, writes
    ``(group, "action")``; it has no loss, so it never learns.

    ``kind``: ``"random"`` (uniform actions from torch's global RNG), a checkpoint path (``.pt``: the group's greedy
    module of the policy stored there; its env must have this env's layout) or a TorchRL policy module, used as
    given. A stochastic module (e.g. a MAPPO actor) samples during collection and acts greedily in evaluation.

    >>> import envs
    >>> env = envs.make_env("simple_tag", num_envs=2, seed=0)
    >>> make_fixed_policy(env, "agents")(env.reset())["agents", "action"].shape
    torch.Size([2, 1])
    """
    if isinstance(kind, TensorDictModuleBase):
        if (group, "action") not in kind.out_keys:
            raise ValueError(f"the policy given for group {group!r} writes {kind.out_keys}, not ({group!r}, "
                             f"'action'); give a module whose out_keys include ({group!r}, 'action').")
        return kind
    if isinstance(kind, str) and kind.endswith(".pt"):
        from ..checkpoint import load_checkpoint
        from ..training import policy_from_checkpoint  # the trainer imports this module: import late

        policy, _ = policy_from_checkpoint(load_checkpoint(kind), env, path=kind)
        module = _group_module(policy, group)
        if module is None:
            raise ValueError(f"checkpoint {kind} holds no policy for group {group!r} (its policy writes "
                             f"{policy.out_keys}).")
        return module.requires_grad_(False)
    if kind not in FIXED_POLICIES:
        raise ValueError(f"unknown fixed policy {kind!r} for group {group!r}; valid ones are {list(FIXED_POLICIES)}, "
                         f"a checkpoint path (.pt) or a policy module.")
    spec = env.full_action_spec_unbatched[group, "action"]
    return TensorDictModule(RandomActions(spec), in_keys=[(group, "observation")], out_keys=[(group, "action")])


class ScheduleGroup(nn.ModuleList):
    """Several exploration modules (one per group) stepped as one: the trainer's ``exploration_module``."""

    def step(self, frames: int = 1) -> None:
        for module in self:
            module.step(frames)


class UpdaterGroup:
    """Several target-network updaters (one per group's loss) stepped as one: the trainer's ``target_updater``."""

    def __init__(self, updaters) -> None:
        self.updaters = list(updaters)

    def step(self) -> None:
        for updater in self.updaters:
            updater.step()
