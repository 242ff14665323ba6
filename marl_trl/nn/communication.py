"""Learned communication between the agents of a group: plain ``nn.Module``s over ``[*B, n_agents, d]`` hidden states.

- :class:`CommNet` (Sukhbaatar et al. 2016): each round, every agent receives the *mean* of the other agents'
  hidden states and mixes it into its own, ``h_j <- h_j + act(H_k h_j + C_k mean_{i != j} h_i)``.
- :class:`TarMAC` (Das et al. 2019): each round, every agent emits a signature (key) ``k_i`` and a message ``v_i``;
  each receiver attends with its own query ``q_j``, ``a_ji = softmax_i(q_j . k_i / sqrt(d_k))``, and mixes
  ``c_j = sum_i a_ji v_i`` into its state, ``h_j <- h_j + act(H_k h_j + C_k c_j)``. The attention says who listens
  to whom. ``qk_norm=True`` scores with unit-length queries and keys times a learnt temperature (cosine attention,
  "QK-norm"), so no sender's key can grow until it takes every receiver's attention. ``hear_self=False`` attends
  over the *other* agents only (as CommNet's mean does), so a receiver's own state cannot take the message's place.

The update is residual and its weights ``H_k``, ``C_k`` start at zero, so an untrained communicating agent computes
exactly what the same network without messages would, and the messages' weight grows only as far as it helps. (The
papers' plain update, ``h_j <- act(H h_j + C c_j)``, learned slower than no messages at all on navigation:
``docs/results/communication.md``.)
- :class:`CommAgentNet`: a per-agent encoder (observation plus one-hot id), ``rounds`` of one of the two, a
  per-agent head. It is what ``comm="commnet" | "tarmac"`` gives the MAPPO/IPPO actors and the value family's
  Q-networks (:mod:`marl_trl.algorithms`); a TorchRL user wraps it in a ``TensorDictModule`` like any other net.

Execution stays decentralised apart from the messages: an agent's output depends on the others only through what
they send. Both layers take an optional ``mask [*B, n, n]`` (``mask[..., j, i]``: ``j`` hears ``i``), which
:class:`CommAgentNet` builds from a communication range on the agents' positions.

>>> net = CommAgentNet(8, 5, n_agents=3, comm="tarmac", rounds=2, hidden_sizes=(16, 16))
>>> net(torch.zeros(4, 3, 8)).shape, net.attention(torch.zeros(4, 3, 8)).shape
(torch.Size([4, 3, 5]), torch.Size([2, 4, 3, 3]))

References:
    Sukhbaatar, Szlam and Fergus, Learning Multiagent Communication with Backpropagation, NeurIPS 2016.
    https://arxiv.org/abs/1605.07736
    Das et al., TarMAC: Targeted Multi-Agent Communication, ICML 2019. https://arxiv.org/abs/1810.11187
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torchrl.modules import MultiAgentMLP

from .agents import AgentIdEncoder, scale_output_layer

__all__ = ["COMM_KINDS", "CommAgentNet", "CommNet", "TarMAC", "neighbours"]

#: the communication layers ``comm=`` names
COMM_KINDS = ("commnet", "tarmac")


def _check(h: torch.Tensor, mask: torch.Tensor | None, name: str) -> None:
    if h.ndim < 2:
        raise ValueError(f"{name} expected hidden states [*B, n_agents, d], got shape {tuple(h.shape)}.")
    n = h.shape[-2]
    if mask is not None and (mask.dtype != torch.bool or mask.shape[-2:] != (n, n)):
        raise ValueError(f"{name} expected a bool mask [*B, {n}, {n}] (mask[..., j, i]: agent j hears agent i), "
                         f"got {mask.dtype} {tuple(mask.shape)}.")


@torch.no_grad()
def _zero(*layer_lists: nn.ModuleList) -> None:
    """Zero the residual update's weights: every round starts as the identity (no message effect)."""
    for layers in layer_lists:
        for layer in layers:
            layer.weight.zero_()
            if layer.bias is not None:
                layer.bias.zero_()


def neighbours(position: torch.Tensor, comm_range: float) -> torch.Tensor:
    """``position [*B, n, 2] -> mask [*B, n, n]``: ``mask[..., j, i]`` is ``‖p_i − p_j‖ <= comm_range`` (so every
    agent hears itself).

    >>> neighbours(torch.tensor([[0.0, 0.0], [0.5, 0.0], [2.0, 0.0]]), 1.0).int().tolist()
    [[1, 1, 0], [1, 1, 0], [0, 0, 1]]
    """
    return torch.cdist(position, position) <= comm_range


class CommNet(nn.Module):
    """CommNet's communication rounds over ``h [*B, n, d]``; the message of a round is the mean of the hidden
    states of the *other* agents an agent hears (zeros when it hears none).

    >>> layer = CommNet(4, rounds=2)
    >>> layer(torch.zeros(3, 2, 4)).shape
    torch.Size([3, 2, 4])
    >>> h = torch.randn(1, 3, 4)
    >>> torch.equal(layer(h), h)  # untrained: the residual update starts at zero
    True
    >>> _ = [torch.nn.init.normal_(w) for w in layer.parameters()]
    >>> alone = torch.eye(3, dtype=torch.bool)  # everyone hears only itself: no message reaches anyone
    >>> torch.allclose(layer(h, alone)[0, 0], layer(h[:, :1])[0, 0])
    True
    """

    def __init__(self, dim: int, rounds: int = 1, *, activation_class: type[nn.Module] = nn.Tanh,
                 device=None) -> None:
        super().__init__()
        self.dim, self.rounds = int(dim), int(rounds)
        self.own = nn.ModuleList(nn.Linear(dim, dim, device=device) for _ in range(self.rounds))
        self.heard = nn.ModuleList(nn.Linear(dim, dim, bias=False, device=device) for _ in range(self.rounds))
        self.activation = activation_class()
        _zero(self.own, self.heard)

    def forward(self, h: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        _check(h, mask, "CommNet")
        n = h.shape[-2]
        others = ~torch.eye(n, dtype=torch.bool, device=h.device)
        hears = others if mask is None else mask & others  # [*B, n, n]
        weights = hears.to(h.dtype)
        weights = weights / weights.sum(-1, keepdim=True).clamp(min=1.0)  # the mean over who j hears
        for own, heard in zip(self.own, self.heard, strict=True):
            h = h + self.activation(own(h) + heard(weights @ h))
        return h

    def extra_repr(self) -> str:
        return f"dim={self.dim}, rounds={self.rounds}"


class TarMAC(nn.Module):
    """TarMAC's targeted communication rounds over ``h [*B, n, d]``: signatures and messages from every sender,
    soft attention by each receiver's query over the agents it hears: itself included (``hear_self=True``), or the
    others only; a receiver that hears no one gets a zero message.

    :meth:`forward` returns the new hidden states; :meth:`attention` the attention weights of every round,
    ``[rounds, *B, n(receiver), n(sender)]`` (rows sum to 1).

    >>> layer = TarMAC(4, key_dim=2, rounds=1)
    >>> a = layer.attention(torch.randn(3, 2, 4))
    >>> a.shape, bool(torch.allclose(a.sum(-1), torch.ones(1, 3, 2)))
    (torch.Size([1, 3, 2, 2]), True)
    >>> TarMAC(4, key_dim=2, hear_self=False).attention(torch.randn(1, 2, 4))[0, 0].tolist()  # two agents
    [[0.0, 1.0], [1.0, 0.0]]
    """

    def __init__(self, dim: int, key_dim: int = 16, rounds: int = 1, *, qk_norm: bool = False,
                 hear_self: bool = True, activation_class: type[nn.Module] = nn.Tanh, device=None) -> None:
        super().__init__()
        self.dim, self.key_dim, self.rounds, self.qk_norm = int(dim), int(key_dim), int(rounds), bool(qk_norm)
        self.hear_self = bool(hear_self)

        def layers(d_out: int, bias: bool = True) -> nn.ModuleList:
            return nn.ModuleList(nn.Linear(dim, d_out, bias=bias, device=device) for _ in range(self.rounds))

        self.key, self.query, self.value = layers(key_dim, False), layers(key_dim, False), layers(dim)
        self.own, self.heard = layers(dim), layers(dim, False)
        self.activation = activation_class()
        # QK-norm: one learnt log-temperature per round, starting where a dot product of unit vectors scaled by
        # sqrt(key_dim) would (scores in [-sqrt(d_k), sqrt(d_k)])
        self.log_temperature = (nn.Parameter(torch.full((self.rounds,), 0.5 * math.log(key_dim), device=device))
                                if self.qk_norm else None)
        _zero(self.own, self.heard)

    def _scores(self, k: int, h: torch.Tensor) -> torch.Tensor:
        q, key = self.query[k](h), self.key[k](h)
        if not self.qk_norm:
            return q @ key.transpose(-1, -2) / self.key_dim ** 0.5
        q, key = nn.functional.normalize(q, dim=-1), nn.functional.normalize(key, dim=-1)
        return self.log_temperature[k].exp() * (q @ key.transpose(-1, -2))

    def _rounds(self, h: torch.Tensor, mask: torch.Tensor | None):
        _check(h, mask, "TarMAC")
        eye = torch.eye(h.shape[-2], dtype=torch.bool, device=h.device)
        if self.hear_self:
            hears = None if mask is None else mask | eye  # an agent always hears itself
        else:
            hears = ~eye if mask is None else mask & ~eye
        for k in range(self.rounds):
            scores = self._scores(k, h)  # [*B, n(receiver), n(sender)]
            if hears is None:
                attention = scores.softmax(-1)
            else:  # a finite floor, so a receiver that hears no one gets zeros, not NaN
                attention = scores.masked_fill(~hears, torch.finfo(scores.dtype).min).softmax(-1) * hears
            h = h + self.activation(self.own[k](h) + self.heard[k](attention @ self.value[k](h)))
            yield h, attention

    def forward(self, h: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        out = h
        for out, _ in self._rounds(h, mask):  # noqa: B007 - the last round's states are the output
            pass
        return out

    def attention(self, h: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return torch.stack([a for _, a in self._rounds(h, mask)])

    def extra_repr(self) -> str:
        return (f"dim={self.dim}, key_dim={self.key_dim}, rounds={self.rounds}, qk_norm={self.qk_norm}, "
                f"hear_self={self.hear_self}")


class CommAgentNet(nn.Module):
    """Per-agent network with learned communication: ``x [*B, n, d] -> [*B, n, n_outputs]``.

    ``[one-hot id] -> MultiAgentMLP encoder (hidden_sizes; its last size is the message width) -> activation ->
    rounds of CommNet / TarMAC -> MultiAgentMLP linear head``. The encoder and head are shared by the agents or one
    per agent (``share_params``); the communication layers are one protocol every agent uses.

    Args:
        in_features: one agent's input size ``d``.
        n_outputs: one agent's output size (its number of actions, or twice its action dims).
        n_agents: size of the agent dimension.
        comm: ``"commnet"`` or ``"tarmac"``.
        rounds: communication rounds ``K``.
        key_dim: TarMAC's signature / query size.
        qk_norm: TarMAC only: cosine attention with a learnt temperature (see :class:`TarMAC`).
        hear_self: TarMAC only: ``False`` attends over the other agents only (see :class:`TarMAC`).
        comm_range: when set, an agent hears only the agents within this distance; positions are read from the
            input, ``x[..., position_index : position_index + 2]`` (navigation: 0, the agent's own position).
    """

    def __init__(self, in_features: int, n_outputs: int, n_agents: int, *, comm: str = "tarmac", rounds: int = 1,
                 key_dim: int = 16, qk_norm: bool = False, hear_self: bool = True, comm_range: float | None = None,
                 position_index: int = 0,
                 hidden_sizes: tuple[int, ...] = (64, 64), activation_class: type[nn.Module] = nn.Tanh,
                 agent_id: bool = True, share_params: bool = True, device=None) -> None:
        super().__init__()
        if comm not in COMM_KINDS:
            raise ValueError(f"comm must be one of {list(COMM_KINDS)}, got {comm!r}.")
        if comm_range is not None and not 0 <= position_index <= in_features - 2:
            raise ValueError(f"comm_range needs the agents' 2-d positions at input[..., position_index : "
                             f"position_index + 2], but position_index={position_index} does not fit inputs of "
                             f"size {in_features}; pass the index of the position's x coordinate.")
        self.comm_kind, self.comm_range, self.position_index = comm, comm_range, int(position_index)
        self.id = AgentIdEncoder(n_agents) if agent_id else None
        width = hidden_sizes[-1]
        self.encoder = MultiAgentMLP(in_features + (n_agents if agent_id else 0), width, n_agents, centralized=False,
                                     share_params=share_params, depth=len(hidden_sizes) - 1,
                                     num_cells=list(hidden_sizes[:-1]), activation_class=activation_class,
                                     device=device)
        self.activation = activation_class()
        self.comm = (CommNet(width, rounds, activation_class=activation_class, device=device) if comm == "commnet"
                     else TarMAC(width, key_dim, rounds, qk_norm=qk_norm, hear_self=hear_self,
                                 activation_class=activation_class, device=device))
        self.head = MultiAgentMLP(width, n_outputs, n_agents, centralized=False, share_params=share_params, depth=0,
                                  device=device)

    def _encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        mask = None
        if self.comm_range is not None:
            mask = neighbours(x[..., self.position_index: self.position_index + 2], self.comm_range)
        return self.activation(self.encoder(self.id(x) if self.id is not None else x)), mask

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.comm(*self._encode(x)))

    @torch.no_grad()
    def attention(self, x: torch.Tensor) -> torch.Tensor:
        """TarMAC only: the attention of every round, ``[rounds, *B, n(receiver), n(sender)]``."""
        if not isinstance(self.comm, TarMAC):
            raise ValueError(f"attention() is TarMAC's; this net communicates with {self.comm_kind!r}.")
        return self.comm.attention(*self._encode(x))

    def scale_last_layer(self, gain: float) -> None:
        """Multiply the head's weights by ``gain`` and zero its bias (MAPPO's small policy-head init)."""
        scale_output_layer(self.head, gain)
