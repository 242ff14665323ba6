"""A memory task: each agent must recall a private cue it saw only at the first step.

Card: ``"memory"``
------------------
- **Agents**: one group ``"agents"`` of ``n_agents`` agents named ``agent_0 .. agent_{n-1}``.
- **Cue**: at reset every agent draws its own cue uniformly from ``n_cues`` values (independently per agent and per
  batch row).
- **Observation** of agent ``i`` (``obs_dim = n_cues``): the one-hot of its cue at the first step (``t = 0``) and
  zeros at every later step. Nothing else: no clock, no other agent's cue.
- **Actions**: discrete, ``n_cues`` per agent (action ``k`` means "my cue was ``k``").
- **Reward**: 0 at every step before the last; at step ``t = delay`` (the ``delay + 1``-th action) every agent gets
  the team reward 1 if every agent's action equals its own cue, else 0. The episode then terminates, so an episode
  is ``delay + 1`` steps long and its return is 1 (success) or 0.
- **Global state** (``n_agents·n_cues + 1``): every agent's cue one-hot, then ``t / delay``.
- **What it tests**: at the judged step every observation is zeros, so a feed-forward (memoryless) policy acts the
  same whatever the cues and succeeds with probability at most ``n_cues ** -n_agents`` (0.25 for 2 agents, 2 cues),
  exactly as uniform random actions do; a recurrent policy that carries its first observation succeeds always.
  An end-to-end check that a hidden state is carried between steps, reset at episode starts and replayed.
- **Arguments**: ``num_envs=1``, ``seed=None``, ``n_agents=2``, ``n_cues=2``, ``delay=5``.

>>> core = Memory(num_envs=3, seed=0)
>>> first = core.reset()["agents"]
>>> first.shape, first.sum(-1).tolist()
((3, 2, 2), [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
>>> cues = core.cue.copy()
>>> for _ in range(5):
...     out = core.step({"agents": cues})
>>> bool(out.obs["agents"].any()), out.rewards["agents"].tolist(), out.terminated.tolist()
(False, [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], [False, False, False])
>>> out = core.step({"agents": cues})
>>> out.rewards["agents"].tolist(), out.terminated.tolist()
([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]], [True, True, True])
"""

from __future__ import annotations

import numpy as np

from .base import BatchedCore, GroupInfo, check_positive_int


class Memory(BatchedCore):
    """The memory task (see the module card)."""

    name = "memory"
    _state_fields = ("cue",)

    def __init__(self, num_envs: int = 1, seed: int | None = None, n_agents: int = 2, n_cues: int = 2,
                 delay: int = 5) -> None:
        self.n_agents = check_positive_int("n_agents", n_agents)
        self.n_cues = check_positive_int("n_cues", n_cues, minimum=2)
        self.delay = check_positive_int("delay", delay)
        super().__init__(num_envs, seed, max_steps=self.delay + 1)
        self._set_groups(GroupInfo("agents", tuple(f"agent_{i}" for i in range(self.n_agents)),
                                   obs_dim=self.n_cues, n_actions=self.n_cues))
        self.state_dim = self.n_agents * self.n_cues + 1
        self.cue = np.zeros((self.num_envs, self.n_agents), dtype=np.int64)
        self.reset()

    def _reset_rows(self, idx: np.ndarray) -> None:
        self.cue[idx] = self.rng.integers(0, self.n_cues, (idx.size, self.n_agents))

    def _advance(self, actions: dict[str, np.ndarray]):
        judged = self.t == self.delay  # the step being taken now is the judged one
        success = (actions["agents"] == self.cue).all(axis=1)
        r = (judged & success).astype(np.float64)
        return {"agents": np.repeat(r[:, None], self.n_agents, axis=1)}, judged

    def observe(self) -> dict[str, np.ndarray]:
        one_hot = np.eye(self.n_cues, dtype=self.obs_dtype)[self.cue]  # [B, n, n_cues]
        return {"agents": one_hot * (self.t == 0)[:, None, None]}

    def global_state(self) -> np.ndarray:
        cues = np.eye(self.n_cues, dtype=self.obs_dtype)[self.cue].reshape(self.num_envs, -1)
        return np.concatenate([cues, (self.t / self.delay)[:, None].astype(self.obs_dtype)], axis=1)
