"""Per-agent networks over ``[*B, n_agents, d]`` tensors (no keys; wrap them in a ``TensorDictModule``).

- :class:`AgentIdEncoder` — one-hot agent ids appended to each agent's input.
- :class:`BoxScale` — inputs mapped from their spec's bounds to ``[-1, 1]`` (:func:`box_scale` builds it from a spec).
- :class:`AgentNet` — per-agent MLP (shared or per-agent parameters) over each agent's inputs.
- :class:`MultiAgentGRU` — per-agent recurrent network (encoder, GRU cell, head; shared or per-agent parameters);
  :mod:`marl_trl.nn.recurrent` gives it keys and a hidden state.
- :func:`scale_output_layer` — shrink an MLP's last layer at init (near-uniform first policies).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MultiAgentMLP

__all__ = ["AgentIdEncoder", "AgentNet", "BoxScale", "MultiAgentGRU", "box_scale", "scale_output_layer"]


class BoxScale(nn.Module):
    """Map each input entry from its bounds ``[low, high]`` to ``[-1, 1]`` (an entry with ``low == high`` to 0):
    raw integer inputs (grid coordinates, levels) on the scale a freshly initialised network expects.

    ``[..., d] -> [..., d]``; ``low`` and ``high`` are ``[d]`` and finite.

    >>> BoxScale(torch.tensor([-1.0, 0.0]), torch.tensor([7.0, 0.0]))(torch.tensor([[3.0, 0.0], [7.0, 0.0]])).tolist()
    [[0.0, 0.0], [1.0, 0.0]]
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        low, high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
        if low.shape != high.shape or low.ndim != 1 or not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError(f"BoxScale needs finite 1-d low and high of one shape, got {tuple(low.shape)} and "
                             f"{tuple(high.shape)}.")
        if (high < low).any():
            raise ValueError("BoxScale needs low <= high in every entry.")
        width = high - low
        scale = torch.where(width > 0, 2.0 / width.clamp_min(1e-12), torch.zeros_like(width))
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("scale", scale)
        self.register_buffer("shift", torch.where(width > 0, -1.0 - low * scale, torch.zeros_like(width)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.shift

    def repeat(self, k: int) -> BoxScale:
        """The same bounds ``k`` times over (``[k·d]``): for ``k`` agents' inputs flattened into one vector."""
        return BoxScale(self.low.repeat(k), self.high.repeat(k))

    def extra_repr(self) -> str:
        return f"d={self.scale.numel()}"


class ScaledInputs(nn.Module):
    """``net`` with each positional input passed through its scale first (``scales[i]`` for input ``i``; ``None``:
    that input as it comes): a critic whose inputs (observations, the state) the env bounds.

    >>> net = ScaledInputs(nn.Identity(), (BoxScale(torch.zeros(1), torch.full((1,), 4.0)),))
    >>> net(torch.tensor([[4.0]])).tolist()
    [[1.0]]
    """

    def __init__(self, net: nn.Module, scales: tuple[BoxScale | None, ...]) -> None:
        super().__init__()
        self.net = net
        self.scales = nn.ModuleList(nn.Identity() if s is None else s for s in scales)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if len(inputs) != len(self.scales):
            raise ValueError(f"ScaledInputs holds {len(self.scales)} scales, got {len(inputs)} inputs.")
        return self.net(*(scale(x) for scale, x in zip(self.scales, inputs)))


def box_scale(spec) -> BoxScale | None:
    """The :class:`BoxScale` of a TorchRL spec whose entries are bounded along the last axis (``Bounded``, the same
    bounds for every leading index, e.g. every agent of a group), else ``None``.

    >>> from torchrl.data import Bounded, Unbounded
    >>> box_scale(Bounded(0.0, 4.0, shape=(2, 3))).scale.tolist(), box_scale(Unbounded((2, 3)))
    ([0.5, 0.5, 0.5], None)
    """
    if not isinstance(spec, Bounded) or not spec.dtype.is_floating_point:
        return None
    d = spec.shape[-1]
    low, high = spec.space.low.reshape(-1, d), spec.space.high.reshape(-1, d)
    if not ((low == low[0]).all() and (high == high[0]).all()):
        return None
    if not (torch.isfinite(low[0]).all() and torch.isfinite(high[0]).all()):
        return None
    return BoxScale(low[0], high[0])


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
        input_scale: a :class:`BoxScale` applied to the input first (``None``: the input as it comes).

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
                 device=None, input_scale: BoxScale | None = None) -> None:
        super().__init__()
        self.n_agents, self.hidden_size = int(n_agents), int(hidden_size)
        self.share_params = bool(share_params)
        self.input_scale = input_scale.to(device) if input_scale is not None else None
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
        if self.input_scale is not None:
            x = self.input_scale(x)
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
