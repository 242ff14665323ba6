"""Every reusable network of marl-trl: plain ``nn.Module``s over ``[*B, n_agents, d]`` tensors, no keys.

A TorchRL user imports networks from here and wraps them in ``TensorDictModule`` with their own keys. The algorithm
files (:mod:`marl_trl.algorithms`) build these into policies, critics and mixers; nothing here knows about configs,
envs or losses.

- :class:`AgentIdEncoder` — one-hot agent ids appended to each agent's input.
- :class:`AgentNet` — per-agent MLP (shared or per-agent parameters) over each agent's inputs.
- :class:`MultiAgentGRU` — per-agent recurrent network (encoder, GRU cell, head; shared or per-agent parameters).
- :class:`CentralNet` — one trunk over the joint input, one head per agent.
- :class:`AgentStateNet` — the global state broadcast to every agent before an :class:`AgentNet`.
- :class:`Denormalized` — a critic predicting in normalised units (MAPPO's value normalisation).
- :class:`OneHotActions` — integer actions turned into one-hots in front of a critic.
- :class:`GumbelSoftmaxAction` — straight-through Gumbel-softmax action head (MADDPG on discrete actions).
- :class:`RandomActions` — uniform random actions of an action spec (a fixed, non-learning group).

The learned-communication networks (``CommNet``, ``TarMAC``, ``CommAgentNet``) live beside, in
:mod:`marl_trl.communication`, built on :class:`AgentIdEncoder` from here.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP, MultiAgentMLP

__all__ = ["AgentIdEncoder", "AgentNet", "AgentStateNet", "CentralNet", "CounterfactualCritic", "Denormalized",
           "GumbelSoftmaxAction", "MultiAgentGRU", "OneHotActions", "RandomActions", "scale_output_layer"]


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

    def scale_last_layer(self, gain: float) -> None:
        """Multiply the output layer's weights by ``gain`` (MAPPO's small policy-head init, gain 0.01)."""
        scale_output_layer(self.mlp, gain)


@torch.no_grad()
def scale_output_layer(mlp: MultiAgentMLP, gain: float) -> None:
    """Multiply a ``MultiAgentMLP``'s output layer weights by ``gain`` and zero its bias (every agent's copy)."""
    last = max(mlp.params.keys(), key=int)
    mlp.params[last]["weight"].mul_(gain)
    mlp.params[last]["bias"].zero_()


class MultiAgentGRU(nn.Module):
    """Per-agent recurrent network: ``[one-hot id] -> linear -> activation -> GRU cell -> linear``, the agents batched
    in one call (their parameters shared, or one set per agent applied with a batched matmul, i.e. vmapped over the
    agent dimension), as pymarl's ``RNNAgent`` and BenchMARL's GRU do for every agent at once.

    - :meth:`forward` (one step): ``(x [*B, n, d], h [*B, n, H]) -> (out [*B, n, o], h' [*B, n, H])``.
    - :meth:`unroll` (a sequence, time dim ``-3``): ``(x [*B, T, n, d], h [*B, T, n, H], restart [*B, T] | None)``
      ``-> (out [*B, T, n, o], h' [*B, T, n, H])``. The recurrence starts from ``h[..., 0, :, :]`` and restarts from
      the given ``h[..., t, :, :]`` wherever ``restart[..., t]`` is set (episode starts, whose stored state is
      zeros); ``h'[..., t, :, :]`` is the state after step ``t``.

    Args:
        in_features: one agent's input size ``d``.
        out_features: one agent's output size ``o`` (e.g. its number of actions).
        n_agents: size of the agent dimension.
        hidden_size: the GRU state size ``H`` (also the encoder's width).
        agent_id: append a one-hot agent id to the input.
        share_params: one set of parameters for every agent (else one per agent).

    >>> net = MultiAgentGRU(3, 4, n_agents=2, hidden_size=8)
    >>> out, h = net(torch.zeros(5, 2, 3), torch.zeros(5, 2, 8))
    >>> out.shape, h.shape
    (torch.Size([5, 2, 4]), torch.Size([5, 2, 8]))
    >>> seq_out, seq_h = net.unroll(torch.zeros(5, 7, 2, 3), torch.zeros(5, 7, 2, 8))
    >>> seq_out.shape, bool(torch.allclose(seq_out[:, 0], out))
    (torch.Size([5, 7, 2, 4]), True)
    """

    def __init__(self, in_features: int, out_features: int, n_agents: int, *, hidden_size: int = 64,
                 agent_id: bool = True, share_params: bool = True, activation_class: type[nn.Module] = nn.ReLU,
                 device=None) -> None:
        super().__init__()
        self.n_agents, self.hidden_size = int(n_agents), int(hidden_size)
        self.share_params = bool(share_params)
        self.id = AgentIdEncoder(n_agents) if agent_id else None
        d_in = in_features + (n_agents if agent_id else 0)
        p, hs = 1 if share_params else self.n_agents, self.hidden_size
        bound = hs ** -0.5  # nn.GRUCell's and nn.Linear's uniform initialisation

        def param(*shape, fan_in=None):
            b = bound if fan_in is None else fan_in ** -0.5
            return nn.Parameter(torch.empty(p, *shape, device=device).uniform_(-b, b))

        self.w_in, self.b_in = param(hs, d_in, fan_in=d_in), param(hs, fan_in=d_in)
        self.w_ih, self.b_ih = param(3 * hs, hs), param(3 * hs)
        self.w_hh, self.b_hh = param(3 * hs, hs), param(3 * hs)
        self.w_out, self.b_out = param(out_features, hs), param(out_features)
        self.activation = activation_class()

    def _linear(self, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        if self.share_params:
            return F.linear(x, w[0], b[0])
        return torch.einsum("...ni,noi->...no", x, w) + b

    def _cell(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        gi, gh = self._linear(x, self.w_ih, self.b_ih), self._linear(h, self.w_hh, self.b_hh)
        i_r, i_z, i_n = gi.chunk(3, -1)
        h_r, h_z, h_n = gh.chunk(3, -1)
        r, z = torch.sigmoid(i_r + h_r), torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return (1 - z) * n + z * h

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-2] != self.n_agents:
            raise ValueError(f"MultiAgentGRU expected inputs [*B, n_agents={self.n_agents}, d], got {tuple(x.shape)}.")
        return self.activation(self._linear(self.id(x) if self.id is not None else x, self.w_in, self.b_in))

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self._cell(self._encode(x), h)
        return self._linear(h, self.w_out, self.b_out), h

    def unroll(self, x: torch.Tensor, h: torch.Tensor,
               restart: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        e = self._encode(x)  # [*B, T, n, H]: the input layer for every step at once
        state, states = h[..., 0, :, :], []
        for t in range(x.shape[-3]):
            if restart is not None and t > 0:
                state = torch.where(restart[..., t, None, None], h[..., t, :, :], state)
            state = self._cell(e[..., t, :, :], state)
            states.append(state)
        hs = torch.stack(states, -3)
        return self._linear(hs, self.w_out, self.b_out), hs

    @torch.no_grad()
    def scale_last_layer(self, gain: float) -> None:
        """Multiply the head's weights by ``gain`` and zero its bias (MAPPO's small policy-head init)."""
        self.w_out.mul_(gain)
        self.b_out.zero_()

    def extra_repr(self) -> str:
        return f"n_agents={self.n_agents}, hidden_size={self.hidden_size}, share_params={self.share_params}"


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


class CounterfactualCritic(nn.Module):
    """COMA's centralised critic: for every agent ``a``, the values of all of ``a``'s actions given the state and the
    *other* agents' actions, ``Q(s, u_−a, ·)``.

    Agent ``a``'s input is the state ``[*B, S]`` (or per-agent inputs ``[*B, n, d]``, flattened), with ``obs_dim``
    > 0 also ``a``'s own observation (COMA's critic input), the one-hot joint action with ``a``'s own row zeroed
    ``[*B, n·A]`` and ``a``'s one-hot id; one MLP, shared by the agents, maps it to ``[*B, n, A]``. Changing ``a``'s
    own action leaves its row of the output unchanged, so one pass gives every counterfactual ``Q(s, (u_−a, u'))``
    COMA's baseline sums over.

    >>> net = CounterfactualCritic(state_dim=4, n_agents=3, n_actions=5, hidden_sizes=(8,), obs_dim=2)
    >>> u, obs = torch.tensor([[0, 1, 2]]), torch.zeros(1, 3, 2)
    >>> q = net(torch.zeros(1, 4), u, obs)
    >>> q.shape, torch.equal(q[:, 0], net(torch.zeros(1, 4), torch.tensor([[4, 1, 2]]), obs)[:, 0])
    (torch.Size([1, 3, 5]), True)
    """

    def __init__(self, state_dim: int, n_agents: int, n_actions: int, *, hidden_sizes: tuple[int, ...] = (64, 64),
                 activation_class: type[nn.Module] = nn.ReLU, obs_dim: int = 0, device=None) -> None:
        super().__init__()
        self.n_agents, self.n_actions = int(n_agents), int(n_actions)
        self.mlp = MLP(in_features=state_dim + obs_dim + self.n_agents * (self.n_actions + 1),
                       out_features=self.n_actions, depth=len(hidden_sizes), num_cells=list(hidden_sizes),
                       activation_class=activation_class, device=device)
        self.register_buffer("others", 1.0 - torch.eye(self.n_agents, device=device), persistent=False)

    def forward(self, state: torch.Tensor, action: torch.Tensor, observation: torch.Tensor | None = None
                ) -> torch.Tensor:
        n = self.n_agents
        if state.shape[-2:-1] == (n,) and state.ndim == action.ndim + 1:  # per-agent inputs [*B, n, d]
            state = state.flatten(-2)
        batch = action.shape[:-1]
        joint = F.one_hot(action.long(), self.n_actions).to(state.dtype)  # [*B, n, A]
        masked = (self.others[..., None] * joint.unsqueeze(-3)).flatten(-2)  # [*B, n(agent a), n*A], a's row 0
        ids = torch.eye(n, dtype=state.dtype, device=state.device).expand(*batch, n, n)
        own = () if observation is None else (observation,)
        x = torch.cat([state.unsqueeze(-2).expand(*batch, n, state.shape[-1]), *own, masked, ids], -1)
        return self.mlp(x)  # [*B, n, A]


class Denormalized(nn.Module):
    """A critic whose network predicts values in normalised units: ``V = value_norm.denormalize(net(x))``.

    MAPPO's value normalisation: the network's output stays on a unit scale whatever the return scale, so it needs
    no thousands of steps to reach returns of -80; GAE sees real-scale values, and the loss (which normalises target
    and prediction with the same running stats) regresses the raw output on the normalised target. The
    ``ValueNorm`` is held by reference, not as a submodule: the loss owns, updates and checkpoints its statistics.
    """

    def __init__(self, net: nn.Module, value_norm) -> None:
        super().__init__()
        self.net = net
        self.__dict__["value_norm"] = value_norm

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.value_norm.denormalize(self.net(*inputs))


class AgentStateNet(nn.Module):
    """``(obs [*B, n, d], state [*B, s]) -> net([obs_i ‖ state]) [*B, n, out]``: the state broadcast to every agent.

    >>> AgentStateNet(AgentNet(3 + 2, 1, n_agents=2, hidden_sizes=(4,)))(torch.zeros(5, 2, 3), torch.zeros(5, 2)).shape
    torch.Size([5, 2, 1])
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.net(obs, state.unsqueeze(-2).expand(*obs.shape[:-1], state.shape[-1]))


class OneHotActions(nn.Module):
    """Critic input adapter: the inputs at the positions given by ``n_classes`` are integer actions ``[*B, n]``,
    turned into one-hots ``[*B, n, A]`` (other groups' discrete actions as stored); the rest pass through.

    >>> net = OneHotActions(lambda *x: torch.cat([x[0], x[1].flatten(-2)], -1), n_classes=(None, 3))
    >>> net(torch.zeros(2, 1), torch.tensor([[0, 2], [1, 1]])).tolist()
    [[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]]
    """

    def __init__(self, net, n_classes: tuple[int | None, ...]) -> None:
        super().__init__()
        self.net, self.n_classes = net, tuple(n_classes)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        dtype = next(x.dtype for x, k in zip(inputs, self.n_classes) if k is None)
        return self.net(*(x if k is None else F.one_hot(x.long(), k).to(dtype) for x, k in zip(inputs, self.n_classes)))


class GumbelSoftmaxAction(nn.Module):
    """Logits ``[*B, n, A]`` -> ``(one-hot [*B, n, A], index [*B, n])``: a straight-through Gumbel-softmax sample.

    Under ``ExplorationType.RANDOM`` (collection, and the DDPG loss, whose ``deterministic_sampling_mode`` the
    builder sets to ``RANDOM``) and when no exploration type is set, it draws
    ``F.gumbel_softmax(logits, tau, hard=True)``: the forward value is the one-hot of a sample of
    ``Categorical(logits)``, the gradient that of the relaxed sample. Under ``DETERMINISTIC``/``MODE``/``MEAN`` it
    returns the one-hot of the argmax.

    >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
    >>> logits = torch.tensor([[0.0, 3.0, 0.0]], requires_grad=True)
    >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
    ...     onehot, index = GumbelSoftmaxAction()(logits)
    >>> onehot.tolist(), index.tolist()
    ([[0.0, 1.0, 0.0]], [1])
    >>> onehot, index = GumbelSoftmaxAction()(logits)
    >>> onehot.sum().item(), onehot.requires_grad
    (1.0, True)
    """

    def __init__(self, temperature: float = 1.0) -> None:
        super().__init__()
        self.temperature = float(temperature)

    def forward(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if exploration_type() in (ExplorationType.RANDOM, None):
            onehot = F.gumbel_softmax(logits, tau=self.temperature, hard=True)
        else:
            onehot = F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
        return onehot, onehot.detach().argmax(-1)

    def extra_repr(self) -> str:
        return f"temperature={self.temperature}"


class RandomActions(nn.Module):
    """Uniform random actions of one group's action spec, drawn from ``generator`` (a ``torch.Generator``, e.g.
    shared by several groups' modules) or, when it is ``None``, from torch's global RNG (so runs stay seeded).

    ``obs [*B, n_agents, obs_dim] -> action [*B, *spec.shape]``: the observation only gives the batch shape.

    >>> from torchrl.data import Categorical
    >>> RandomActions(Categorical(5, shape=(3,)))(torch.zeros(2, 3, 4)).shape
    torch.Size([2, 3])
    >>> gen = torch.Generator().manual_seed(0)
    >>> RandomActions(Categorical(5, shape=(3,)), gen)(torch.zeros(1, 3, 4)).tolist()
    [[4, 4, 3]]
    """

    def __init__(self, spec: TensorSpec, generator: torch.Generator | None = None) -> None:
        super().__init__()
        # not ``spec``: TensorDictModule forwards attribute lookups to its module, and collectors read ``.spec``
        self.action_spec = spec.clone()
        self.generator = generator

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-2]
        if self.generator is None:
            return self.action_spec.rand(lead).to(obs.device)
        spec = self.action_spec
        if hasattr(spec, "n") and spec.dtype == torch.int64:
            a = torch.randint(0, spec.n, (*lead, *spec.shape), generator=self.generator)
        else:
            u = torch.rand((*lead, *spec.shape), generator=self.generator)
            a = spec.space.low + u * (spec.space.high - spec.space.low)
        return a.to(obs.device)
