"""Critic networks over ``[*B, n_agents, d]`` tensors (no keys).

- :class:`CentralNet` — one trunk over the joint input, one head per agent (MAPPO's and MADDPG's centralised critics).
- :class:`CounterfactualCritic` — COMA's critic: ``Q(s, u^-a, ·)`` for every action of every agent.
- :class:`Denormalized` — a critic predicting in normalised units (MAPPO's value normalisation).
- :class:`AgentStateNet` — the global state broadcast to every agent before an
  :class:`~marl_trl.nn.agents.AgentNet`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchrl.modules import MLP

__all__ = ["AgentStateNet", "CentralNet", "CounterfactualCritic", "Denormalized"]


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

    >>> from marl_trl.nn.agents import AgentNet
    >>> AgentStateNet(AgentNet(3 + 2, 1, n_agents=2, hidden_sizes=(4,)))(torch.zeros(5, 2, 3), torch.zeros(5, 2)).shape
    torch.Size([5, 2, 1])
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.net(obs, state.unsqueeze(-2).expand(*obs.shape[:-1], state.shape[-1]))
