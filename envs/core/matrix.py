"""Matrix games: the QMIX paper's two-step game and one-shot cooperative / general-sum matrix games.

Card: ``"matrix"``
------------------
- **Agents**: one group ``"agents"`` of 2 agents (``agent_0`` picks the row, ``agent_1`` the column).
- **Actions**: discrete, one per row (agent 0) / column (agent 1) of the payoff matrix.
- **Observation** (both agents) and **state**: the constant ``[1.0]`` (one-shot game, nothing to observe).
- **Reward**: cooperative payoffs ``payoff[a0, a1]`` go to both agents (team reward). A general-sum payoff of shape
  ``[rows, cols, 2]`` gives agent ``k`` the entry ``payoff[a0, a1, k]`` (e.g. ``prisoners_dilemma``).
- **Episode end**: terminated after the single step (``max_steps = 1``).
- **Arguments**: ``num_envs=1``, ``seed=None``, ``payoff=None`` (array ``[rows, cols]`` or ``[rows, cols, 2]``),
  ``preset=None`` (one of :data:`PRESETS`; default ``"climbing"`` when neither is given), ``k=-100.0``
  (the ``penalty`` preset's miscoordination payoff).

Presets (row = agent 0's action, column = agent 1's action):

- ``climbing`` ``[[11,-30,0],[-30,7,6],[0,0,5]]``; ``penalty`` ``[[10,0,k],[0,2,0],[k,0,10]]``;
  ``qtran`` ``[[8,-12,-12],[-12,0,0],[-12,0,0]]``; ``qplex`` ``[[8,-12,-12],[-12,6,0],[-12,0,6]]`` (QPLEX's harder
  variant: two decoy optima of 6); ``coordination`` ``[[10,0],[0,8]]``;
  ``prisoners_dilemma`` ``[[(3,3),(0,5)],[(5,0),(1,1)]]`` (action 0 cooperate, 1 defect; general-sum).

Card: ``"two_step"``
--------------------
The two-step game of Rashid et al. (QMIX, ICML 2018, Fig. 3 / Table 2).

- **Agents**: one group ``"agents"`` of 2 agents, 2 actions each.
- **Dynamics**: step 1 in state 1: agent 0's action picks the next state, ``2A`` (action 0) or ``2B`` (action 1);
  reward 0. Step 2: payoff ``[[7,7],[7,7]]`` in 2A and ``[[0,1],[1,8]]`` in 2B (row = agent 0); then terminated.
- **Observation** (both agents) and **state**: one-hot of the current state over ``(1, 2A, 2B)`` (3), as the paper's
  agents see the state. The optimum (agent 0 picks 2B, both then play 1) earns 8.
- **Arguments**: ``num_envs=1``, ``seed=None``.

References:
    Rashid et al., QMIX, ICML 2018. https://arxiv.org/abs/1803.11485
    Son et al., QTRAN, ICML 2019. https://arxiv.org/abs/1905.05408
    Wang et al., QPLEX, ICLR 2021. https://arxiv.org/abs/2008.01062
    Claus & Boutilier, The dynamics of reinforcement learning in cooperative multiagent systems, AAAI 1998.

>>> game = MatrixGame(num_envs=2, preset="climbing")
>>> out = game.step({"agents": np.array([[0, 0], [0, 1]])})
>>> out.rewards["agents"].tolist(), out.terminated.tolist()
([[11.0, 11.0], [-30.0, -30.0]], [True, True])
>>> TwoStepGame().reset()["agents"].tolist()
[[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]]
"""

from __future__ import annotations

import numpy as np

from .base import BatchedCore, GroupInfo

TWO_AGENTS = ("agent_0", "agent_1")


def _penalty(k: float) -> list:
    return [[10, 0, k], [0, 2, 0], [k, 0, 10]]


#: payoff presets by name; ``penalty`` takes the keyword ``k``.
PRESETS = {
    "climbing": lambda k: [[11, -30, 0], [-30, 7, 6], [0, 0, 5]],
    "penalty": _penalty,
    "qtran": lambda k: [[8, -12, -12], [-12, 0, 0], [-12, 0, 0]],
    "qplex": lambda k: [[8, -12, -12], [-12, 6, 0], [-12, 0, 6]],
    "coordination": lambda k: [[10, 0], [0, 8]],
    "prisoners_dilemma": lambda k: [[(3, 3), (0, 5)], [(5, 0), (1, 1)]],
}


def resolve_payoff(payoff=None, preset: str | None = None, k: float = -100.0) -> np.ndarray:
    """Return the payoff array ``[rows, cols]`` or ``[rows, cols, 2]`` for ``payoff`` or the named ``preset``."""
    if payoff is not None and preset is not None:
        raise ValueError("give either payoff= or preset=, not both.")
    if payoff is None:
        preset = "climbing" if preset is None else preset
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; valid presets are {sorted(PRESETS)}.")
        if isinstance(k, bool) or not isinstance(k, (int, float, np.integer, np.floating)) or not np.isfinite(k):
            raise ValueError(f"k must be a finite number, got {k!r}.")
        payoff = PRESETS[preset](float(k))
    try:
        arr = np.asarray(payoff, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"payoff must be a numeric array [rows, cols] or [rows, cols, 2], got {payoff!r}.") from exc
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 2)) or min(arr.shape[:2]) < 1:
        raise ValueError(f"payoff must have shape [rows, cols] (team reward) or [rows, cols, 2] (one reward per "
                         f"agent) with rows, cols >= 1; got shape {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError("payoff entries must be finite.")
    return arr


class MatrixGame(BatchedCore):
    """One-shot two-player matrix game (see the module card)."""

    name = "matrix"
    _state_fields = ()

    def __init__(self, num_envs: int = 1, seed: int | None = None, *, payoff=None, preset: str | None = None,
                 k: float = -100.0) -> None:
        super().__init__(num_envs, seed, max_steps=1)
        self.payoff = resolve_payoff(payoff, preset, k)
        self.general_sum = self.payoff.ndim == 3
        rows, cols = self.payoff.shape[:2]
        if rows != cols:
            # Agents of one group share an action spec, so both must have the same number of actions.
            raise ValueError(f"payoff must be square (both agents share one action space), got {rows}x{cols}.")
        self._set_groups(GroupInfo("agents", TWO_AGENTS, obs_dim=1, n_actions=rows))
        self.state_dim = 1
        self.reset()

    def _reset_rows(self, idx):
        pass

    def _advance(self, actions):
        a = actions["agents"]
        r = self.payoff[a[:, 0], a[:, 1]]  # [B] or [B, 2]
        rewards = r if self.general_sum else np.repeat(r[:, None], 2, axis=1)
        return {"agents": rewards}, np.ones(self.num_envs, dtype=bool)

    def observe(self):
        return {"agents": np.ones((self.num_envs, 2, 1))}

    def global_state(self):
        return np.ones((self.num_envs, 1))


class TwoStepGame(BatchedCore):
    """The QMIX paper's two-step game (see the module card)."""

    name = "two_step"
    _state_fields = ("stage",)
    PAYOFF_2A = np.array([[7.0, 7.0], [7.0, 7.0]])
    PAYOFF_2B = np.array([[0.0, 1.0], [1.0, 8.0]])

    def __init__(self, num_envs: int = 1, seed: int | None = None) -> None:
        super().__init__(num_envs, seed, max_steps=2)
        self._set_groups(GroupInfo("agents", TWO_AGENTS, obs_dim=3, n_actions=2))
        self.state_dim = 3
        self.stage = np.zeros(self.num_envs, dtype=np.int64)  # 0: state 1, 1: 2A, 2: 2B
        self.reset()

    def _reset_rows(self, idx):
        self.stage[idx] = 0

    def _advance(self, actions):
        a = actions["agents"]
        first = self.stage == 0
        payoff = np.where(self.stage[:, None, None] == 1, self.PAYOFF_2A, self.PAYOFF_2B)  # [B, 2, 2]
        r = np.where(first, 0.0, payoff[np.arange(self.num_envs), a[:, 0], a[:, 1]])
        self.stage = np.where(first, 1 + a[:, 0], self.stage)
        return {"agents": np.repeat(r[:, None], 2, axis=1)}, ~first

    def observe(self):
        one_hot = np.eye(3)[self.stage]  # [B, 3]
        return {"agents": np.repeat(one_hot[:, None, :], 2, axis=1)}

    def global_state(self):
        return np.eye(3)[self.stage]
