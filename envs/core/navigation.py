"""Cooperative navigation, as in the classic QMIX tutorial: ``n_agents`` agents cover ``n_landmarks`` landmarks.

Card
----
- **Agents**: one group ``"agents"`` of ``n_agents`` agents named ``agent_0 .. agent_{n-1}``.
- **World**: the square ``[-world_size, world_size]^2``. At reset every agent and landmark position is drawn
  uniformly in it (independently per batch row).
- **Actions** (discrete, default): ``0`` stay, ``1`` up (+y), ``2`` down (−y), ``3`` left (−x), ``4`` right (+x),
  each a move of ``max_speed`` (0.1). With ``continuous_actions=True`` an action is a 2-d velocity ``(dx, dy)``
  in ``[-max_speed, max_speed]``; out-of-range values are clipped to those bounds (NaN/inf are rejected).
  After the move, positions are clipped to the world.
- **Observation** of agent ``i`` (``obs_dim = 2 + 2·n_landmarks``, 8 for 3/3): own position (2), then every
  landmark's position relative to it, ``landmark_j − pos_i`` (2 each). With ``observe_agents=True``, the other
  agents' positions relative to it follow, in index order (``+2·(n_agents−1)``, 12 for 3/3).
- **Global state** (``2·n_agents + 2·n_landmarks``, 12 for 3/3): all agent positions, then all landmark positions.
- **Reward**: the team reward ``−Σ_landmarks min_agents ‖landmark − agent‖`` after the move; every agent's reward
  entry carries it.
- **Episode end**: never terminated; truncated after ``max_steps`` (25) steps.
- **Arguments**: ``num_envs=1``, ``seed=None``, ``n_agents=3``, ``n_landmarks=3``, ``world_size=2.0``,
  ``max_speed=0.1``, ``max_steps=25``, ``observe_agents=False``, ``continuous_actions=False``.

>>> core = Navigation(num_envs=4, seed=0)
>>> obs = core.reset()
>>> obs["agents"].shape, core.global_state().shape
((4, 3, 8), (4, 12))
>>> out = core.step({"agents": np.zeros((4, 3), dtype=np.int64)})
>>> out.rewards["agents"].shape, bool((out.rewards["agents"] <= 0).all())
((4, 3), True)
"""

from __future__ import annotations

import numpy as np

from .base import BatchedCore, GroupInfo, check_positive_float, check_positive_int
from .render import draw_circles

#: unit moves of the five discrete actions: stay, up, down, left, right.
MOVES = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])


class Navigation(BatchedCore):
    """Batched cooperative navigation core (see the module card).

    Positions are stored coordinate-major with the batch innermost (``_agent [2, n, B]``, ``_landmark [2, m, B]``),
    so every numpy loop runs over the batch; :attr:`agent_pos` and :attr:`landmark_pos` are ``[B, n, 2]`` views.
    """

    name = "navigation"
    _state_fields = ("agent_pos", "landmark_pos")

    def __init__(self, num_envs: int = 1, seed: int | None = None, *, n_agents: int = 3, n_landmarks: int = 3,
                 world_size: float = 2.0, max_speed: float = 0.1, max_steps: int = 25,
                 observe_agents: bool = False, continuous_actions: bool = False) -> None:
        super().__init__(num_envs, seed, max_steps, continuous_actions)
        self.n_agents = check_positive_int("n_agents", n_agents)
        self.n_landmarks = check_positive_int("n_landmarks", n_landmarks)
        self.world_size = check_positive_float("world_size", world_size)
        self.max_speed = check_positive_float("max_speed", max_speed)
        if not isinstance(observe_agents, (bool, np.bool_)):
            raise TypeError(f"observe_agents must be a bool, got {observe_agents!r}.")
        self.observe_agents = bool(observe_agents)
        n, m = self.n_agents, self.n_landmarks
        obs_dim = 2 + 2 * m + (2 * (n - 1) if self.observe_agents else 0)
        names = tuple(f"agent_{i}" for i in range(n))
        if self.continuous_actions:
            info = GroupInfo("agents", names, obs_dim, action_dim=2, action_low=-self.max_speed,
                             action_high=self.max_speed)
        else:
            info = GroupInfo("agents", names, obs_dim, n_actions=len(MOVES))
        self._set_groups(info)
        self.state_dim = 2 * (n + m)
        self._agent = np.zeros((2, n, self.num_envs))  # [2, n, B]
        self._landmark = np.zeros((2, m, self.num_envs))  # [2, m, B]
        self._moves = MOVES.T * self.max_speed  # [2, 5]
        # other-agent index table for observe_agents: row i lists every j != i in order.
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)],
                                dtype=np.int64).reshape(n, n - 1)
        self.reset()

    # [B, n, 2] views of the batch-innermost storage (get_state/set_state and tests use these)
    @property
    def agent_pos(self) -> np.ndarray:
        return self._agent.transpose(2, 1, 0)

    @agent_pos.setter
    def agent_pos(self, value: np.ndarray) -> None:
        self._agent[...] = np.asarray(value).transpose(2, 1, 0)

    @property
    def landmark_pos(self) -> np.ndarray:
        return self._landmark.transpose(2, 1, 0)

    @landmark_pos.setter
    def landmark_pos(self, value: np.ndarray) -> None:
        self._landmark[...] = np.asarray(value).transpose(2, 1, 0)

    def _reset_rows(self, idx: np.ndarray) -> None:
        w = self.world_size
        self.agent_pos[idx] = self.rng.uniform(-w, w, size=(idx.size, self.n_agents, 2))
        self.landmark_pos[idx] = self.rng.uniform(-w, w, size=(idx.size, self.n_landmarks, 2))

    def _advance(self, actions):
        a = actions["agents"]
        if self.continuous_actions:
            self._agent += a.transpose(2, 1, 0)
        else:
            self._agent += self._moves[:, a.T]  # [2, n, B]
        np.clip(self._agent, -self.world_size, self.world_size, out=self._agent)
        dx, dy = self._relative_landmarks()
        team = -np.sqrt(dx * dx + dy * dy).min(axis=1).sum(axis=0)  # [B]
        return {"agents": np.broadcast_to(team[:, None], (self.num_envs, self.n_agents))}, \
            np.zeros(self.num_envs, dtype=bool)

    def _relative_landmarks(self) -> tuple[np.ndarray, np.ndarray]:
        """``landmark_j − agent_i`` per coordinate, ``[m, n, B]`` each."""
        return (self._landmark[0][:, None] - self._agent[0][None], self._landmark[1][:, None] - self._agent[1][None])

    def observe(self):
        n, m, B = self.n_agents, self.n_landmarks, self.num_envs
        obs = np.empty((self.groups["agents"].obs_dim, n, B), dtype=self.obs_dtype)  # [obs_dim, n, B]
        obs[0:2] = self._agent
        dx, dy = self._relative_landmarks()
        obs[2: 2 + 2 * m: 2], obs[3: 3 + 2 * m: 2] = dx, dy
        if self.observe_agents and n > 1:
            rel = self._agent[:, self._others] - self._agent[:, :, None]  # [2, n, n-1, B]
            obs[2 + 2 * m::2], obs[3 + 2 * m::2] = rel[0].transpose(1, 0, 2), rel[1].transpose(1, 0, 2)
        return {"agents": np.ascontiguousarray(obs.transpose(2, 1, 0))}

    def global_state(self):
        return np.concatenate([self.agent_pos.reshape(self.num_envs, -1),
                               self.landmark_pos.reshape(self.num_envs, -1)], axis=-1).astype(self.obs_dtype)

    def render(self, index: int = 0, size: int = 256) -> np.ndarray:
        pos = np.concatenate([self.landmark_pos[index], self.agent_pos[index]])
        radii = np.r_[np.full(self.n_landmarks, 0.05), np.full(self.n_agents, 0.08)] * self.world_size
        colors = np.r_[np.tile([[0.25, 0.25, 0.25]], (self.n_landmarks, 1)),
                       np.tile([[0.35, 0.35, 0.85]], (self.n_agents, 1))]
        return draw_circles(pos, radii, colors, extent=self.world_size, size=size)
