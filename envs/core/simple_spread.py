"""MPE ``simple_spread`` (cooperative navigation), batched in numpy; reproduces ``mpe2.simple_spread_v4`` (mpe2
1.2) step for step, every option included (see ``tests/test_mpe_parity.py``).

Card
----
- **Agents**: one group ``"agents"`` of ``N`` agents named ``agent_0 .. agent_{N-1}`` (radius 0.15, accel 5, no
  speed limit, silent), and ``N`` landmarks (radius 0.05, not colliding). Physics: :mod:`envs.core.mpe`.
- **State**: ``pos [B, 2N, 2]`` (agents, then landmarks) and ``vel [B, N, 2]`` (agents). At reset every agent and
  landmark position is drawn uniformly in ``[-1, 1]^2``, velocities are zero (as mpe2's ``reset_world``).
- **Actions**: discrete (default) ``0`` no-op, ``1`` ``-x``, ``2`` ``+x``, ``3`` ``-y``, ``4`` ``+y``; with
  ``continuous_actions=True`` a 5-vector in ``[0, 1]`` (out-of-range values are clipped) whose force is
  ``(a[2] − a[1], a[4] − a[3])``. Either is multiplied by the accel 5.
- **Observation** of agent ``i``: own velocity (2), own position (2), the landmark block (2 per slot), the
  other-agent block (2 per slot), the communication block (2 per other-agent slot, always zeros: the agents are
  silent). By default every landmark and every other agent is seen in index order: ``obs_dim = 4 + 2N + 4(N−1)``,
  18 for ``N=3``. With partial observability (below) an entity is *visible* when it lies within ``radius`` and is
  among the ``num_*_neighbors`` nearest of its kind that do; ``knn_mode="compact"`` gives a block
  ``num_*_neighbors`` slots (all entities when only ``radius`` is set) holding the visible entities' relative
  positions nearest first, then zeros; ``"masked"`` keeps the default layout and zeroes hidden entities. E.g.
  ``N=4, num_agent_neighbors=2, num_landmark_neighbors=2`` (compact) gives ``4 + 4 + 4 + 4 = 16``.
- **Global state** (``N · full obs_dim``, 54 for ``N=3``): the agents' *full* observations concatenated in agent
  order (mpe2's ``state()`` without partial observability), whatever the observation options, so a centralised
  critic or mixer sees the whole world while the agents see part of it.
- **Reward** (after the move): ``r_i = (1 − local_ratio) · G + local_ratio · L_i`` with the team term
  ``G = −Σ_landmarks min_agents ‖landmark − agent‖`` and ``L_i = −#{j ≠ i : ‖p_j − p_i‖ < 0.3}`` (collisions with
  the other agents). Curriculum stage 0 drops the collision term (``L_i = 0``); stage 1 restores it.
- **Episode end**: truncated after ``max_cycles`` (25) steps. With ``terminate_on_success=True`` a row terminates
  once every landmark has an agent within 0.1 of it; success on the last allowed step is a termination, not a
  truncation (mpe2 1.2's rule; ``simple_spread_v3`` reported a truncation).
- **Arguments**: ``num_envs=1``, ``seed=None``, ``N=3``, ``local_ratio=0.5`` (in ``[0, 1]``), ``max_cycles=25``,
  ``continuous_actions=False``, ``dynamic_rescaling=True`` (mpe2's render-only zoom; nothing here depends on it),
  ``curriculum=False`` (stages 0 and 1, set with :meth:`set_curriculum_stage` / :meth:`advance_curriculum`; a
  change applies from the next step on), ``terminate_on_success=False``, ``num_agent_neighbors=None`` (an int in
  ``[0, N−1]``), ``num_landmark_neighbors=None`` (in ``[0, N]``), ``radius=None`` (a number > 0),
  ``knn_mode="compact"`` (or ``"masked"``).
- **Scripted policy**: :func:`oracle_actions` (also :meth:`SimpleSpread.oracle_actions`), a centralised oracle
  on the global state; ``marl_trl.evaluation.baselines`` wraps it as a TorchRL policy.

>>> core = SimpleSpread(num_envs=4, seed=0)
>>> core.observe()["agents"].shape, core.global_state().shape
((4, 3, 18), (4, 54))
>>> out = core.step({"agents": np.zeros((4, 3), dtype=np.int64)})
>>> out.rewards["agents"].shape, bool((out.rewards["agents"] <= 0).all()), out.truncated.tolist()
((4, 3), True, [False, False, False, False])
>>> po = SimpleSpread(num_envs=4, seed=0, N=4, num_agent_neighbors=2, num_landmark_neighbors=2)
>>> po.observe()["agents"].shape, po.global_state().shape  # agents see part; the state stays the full world
((4, 4, 16), (4, 96))
"""

from __future__ import annotations

import numpy as np

from .base import GroupInfo, check_positive_int
from .mpe import (
    ACTION_DIM,
    DAMPING,
    DEFAULT_SENSITIVITY,
    DIM_C,
    DISCRETE_MOVES,
    DT,
    N_ACTIONS,
    MPECore,
    ParticleWorld,
    check_visibility,
    fill_slots,
    ordered_sum,
    pair_dist,
    slot_count,
    slot_weights,
)
from .navigation import assign_landmarks

AGENT_SIZE = 0.15  #: agent radius
LANDMARK_SIZE = 0.05  #: landmark radius (mpe2's Entity default)
AGENT_COLOR = np.array([0.35, 0.35, 0.85])
LANDMARK_COLOR = np.array([0.25, 0.25, 0.25])
CAPTURE_RADIUS = 0.1  #: an agent this close to a landmark covers it (terminate_on_success)


def oracle_actions(state: np.ndarray, *, n_agents: int, continuous_actions: bool = False) -> np.ndarray:
    """The centralised oracle's actions from global states ``state [..., N · full obs_dim]`` (:meth:`global_state`).

    Each call assigns the agents to landmarks (:func:`~envs.core.navigation.assign_landmarks`) and steers every
    agent towards its own by its predicted *resting* point ``p + v·dt + v'·dt·Σ_k (1 − damping)^k`` (after this
    step and free coasting under damping, ``v'`` the velocity after this step's force), so it brakes instead of
    overshooting. Discrete: the action whose resting point is closest to the landmark, ``[..., N]`` int64;
    continuous: the force that puts the resting point on the landmark, clipped to ``[-1, 1]`` per axis and split
    into mpe2's 5-vector, ``[..., N, 5]`` float32. It ignores collisions, so it is a strong reference, not the
    optimum. The state is read in float64; ``n_agents`` is the core's ``N``.

    >>> core = SimpleSpread(num_envs=2, seed=0)
    >>> oracle_actions(core.global_state(), n_agents=3).shape
    (2, 3)
    """
    n = n_agents
    s = np.asarray(state, dtype=np.float64)
    lead = s.shape[:-1]
    obs = s.reshape(-1, n, s.shape[-1] // n)  # global state = every agent's full observation
    vel, pos = obs[:, :, 0:2], obs[:, :, 2:4]
    lm = obs[:, 0, 4: 4 + 2 * n].reshape(-1, n, 2) + pos[:, :1, :]  # landmark absolute positions
    target = np.take_along_axis(lm, assign_landmarks(pos, lm)[..., None], axis=1)
    coast = DT / DAMPING  # dt · Σ_k (1 − damping)^k / dt
    drift = pos + vel * DT + vel * (1 - DAMPING) * coast  # resting point with no force
    if continuous_actions:
        u = np.clip((target - drift) / (DEFAULT_SENSITIVITY * DT * coast), -1.0, 1.0)  # [B, n, 2]
        act = np.zeros(u.shape[:-1] + (ACTION_DIM,))
        act[..., 1], act[..., 2] = np.maximum(-u[..., 0], 0), np.maximum(u[..., 0], 0)
        act[..., 3], act[..., 4] = np.maximum(-u[..., 1], 0), np.maximum(u[..., 1], 0)
        return act.astype(np.float32).reshape(*lead, n, ACTION_DIM)
    rest = drift[:, :, None, :] + DISCRETE_MOVES * DEFAULT_SENSITIVITY * DT * coast  # [B, n, 5, 2]
    return ((rest - target[:, :, None, :]) ** 2).sum(-1).argmin(-1).reshape(*lead, n)


class SimpleSpread(MPECore):
    """Batched MPE ``simple_spread`` core (see the module card)."""

    name = "simple_spread"
    _state_fields = ("pos", "vel")

    #: stage 0 learns to cover the landmarks without the collision penalty, stage 1 adds it (mpe2's stages).
    CURRICULUM_STAGES = ({"collision_penalty": False}, {"collision_penalty": True})

    def __init__(self, num_envs: int = 1, seed: int | None = None, *, N: int = 3, local_ratio: float = 0.5,
                 max_cycles: int = 25, continuous_actions: bool = False, dynamic_rescaling: bool = True,
                 curriculum: bool = False, terminate_on_success: bool = False, num_agent_neighbors: int | None = None,
                 num_landmark_neighbors: int | None = None, radius: float | None = None,
                 knn_mode: str = "compact") -> None:
        super().__init__(num_envs, seed, check_positive_int("max_cycles", max_cycles), continuous_actions)
        self.N = n = check_positive_int("N", N)
        if isinstance(local_ratio, bool) or not isinstance(local_ratio, (int, float, np.integer, np.floating)):
            raise TypeError(f"local_ratio must be a number in [0, 1], got {local_ratio!r}.")
        if not 0.0 <= float(local_ratio) <= 1.0:
            raise ValueError(f"local_ratio must lie in [0, 1], got {local_ratio}.")
        self.local_ratio = float(local_ratio)
        self._init_options(curriculum, terminate_on_success, dynamic_rescaling)
        self.visibility = vis = check_visibility(num_agent_neighbors, num_landmark_neighbors, radius, knn_mode,
                                                 n_other_agents=n - 1, n_landmarks=n)
        self._init_world(ParticleWorld(agent_size=np.full(n, AGENT_SIZE), landmark_size=np.full(n, LANDMARK_SIZE),
                                       agent_collide=True, landmark_collide=False))
        self._colors = np.r_[np.tile(AGENT_COLOR, (n, 1)), np.tile(LANDMARK_COLOR, (n, 1))]
        full_obs_dim = 4 + 2 * n + 2 * (n - 1) + DIM_C * (n - 1)
        agent_slots = vis.slots(vis.num_agent_neighbors, n - 1)
        self.obs_dim = 4 + 2 * vis.slots(vis.num_landmark_neighbors, n) + 2 * agent_slots + DIM_C * agent_slots
        names = tuple(f"agent_{i}" for i in range(n))
        if self.continuous_actions:
            info = GroupInfo("agents", names, self.obs_dim, action_dim=ACTION_DIM, action_low=0.0, action_high=1.0)
        else:
            info = GroupInfo("agents", names, self.obs_dim, n_actions=N_ACTIONS)
        self._set_groups(info)
        self.state_dim = n * full_obs_dim
        # full observation of agent i as 2-d pieces: vel, pos, landmarks - pos, other agents - pos, silent comm.
        slots = []
        for i in range(n):
            slots += [(("vel", i), None), (("pos", i), None)]
            slots += [(("pos", n + j), ("pos", i)) for j in range(n)]
            slots += [(("pos", j), ("pos", i)) for j in range(n) if j != i]
            slots += [(None, None)] * (DIM_C * (n - 1) // 2)
        self._obs_m = self._obs_matrix(slots)  # [S, N * full_obs_dim]
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
        self._abs_sign = np.abs(self.world.pair_sign)  # [N, P]: pair p involves agent a
        self.reset()

    @property
    def agent_pos(self) -> np.ndarray:
        """``[B, N, 2]`` view of the agents' positions."""
        return self.pos[:, : self.N]

    @property
    def landmark_pos(self) -> np.ndarray:
        """``[B, N, 2]`` view of the landmarks' positions."""
        return self.pos[:, self.N:]

    def _reset_rows(self, idx: np.ndarray) -> None:
        self.pos[idx] = self.rng.uniform(-1.0, 1.0, size=(idx.size, 2 * self.N, 2))
        self.vel[idx] = 0.0

    def _advance(self, actions):
        w, p, n = self.world, self._p, self.N
        w.step(p, self._v, actions["agents"], self.continuous_actions)
        d = p[:, n:, None, :] - p[:, None, :n, :]  # [2, landmarks, agents, B]
        np.multiply(d, d, out=d)
        sq = np.add(d[0], d[1], out=d[0])  # [landmarks, agents, B] squared distances
        # sqrt is monotonic, so sqrt(min d^2) is exactly min(sqrt d^2), at a third of the square roots.
        nearest = np.sqrt(sq.min(axis=1))  # [landmarks, B]: distance from each landmark to its nearest agent
        terminated = (nearest < CAPTURE_RADIUS).all(axis=0) if self.terminate_on_success else np.zeros(
            self.num_envs, dtype=bool)
        team = ordered_sum(nearest, axis=0)  # [B]: minus the team reward
        team *= self.local_ratio - 1.0
        penalty = not self.curriculum or self.CURRICULUM_STAGES[self.curriculum_stage]["collision_penalty"]
        if w.n_pairs and penalty:
            _, pd = pair_dist(p, w.pair_i, w.pair_j)  # [P, B]
            hits = (pd < w._pair_dist_min_col).astype(np.float64)  # [P, B]
            reward = self._abs_sign @ hits  # [N, B]: number of other agents touching agent i
            reward *= -self.local_ratio
            reward += team
        else:
            reward = np.broadcast_to(team, (n, self.num_envs))
        return {"agents": np.ascontiguousarray(reward.T)}, terminated

    def observe(self):
        vis, n, B = self.visibility, self.N, self.num_envs
        if vis.full:
            return {"agents": self._apply(self._obs_m).reshape(B, n, self.obs_dim)}
        p = self._p  # [2, 2N, B]: batch-last, so every product below loops over the batch
        own = p[:, :n, None, :]  # [2, N, 1, B]
        blocks = ((p[:, None, n:, :] - own, vis.num_landmark_neighbors),  # [2, N, N, B]: landmark j - agent i
                  (p[:, self._others] - own, vis.num_agent_neighbors))  # [2, N, N-1, B]: other agent j - agent i
        obs = np.zeros((self.obs_dim, n, B), dtype=self.obs_dtype)  # [obs_dim, N, B]; comm slots stay zero
        obs[0:2], obs[2:4] = self._v, p[:, :n]
        start = 4
        for rel, k in blocks:
            w = None if k is None and vis.radius is None else slot_weights(rel, k, vis)
            width = 2 * slot_count(w, rel)
            fill_slots(obs[start:start + width], rel, w)
            start += width
        return {"agents": np.ascontiguousarray(obs.transpose(2, 1, 0))}

    def global_state(self):
        return self._apply(self._obs_m)

    def oracle_actions(self, state: np.ndarray | None = None) -> np.ndarray:
        """:func:`oracle_actions` with this core's settings, on ``state`` (default: :meth:`global_state`)."""
        return oracle_actions(self.global_state() if state is None else state, n_agents=self.N,
                              continuous_actions=self.continuous_actions)

    def global_state_from(self, obs):
        if not self.visibility.full:
            return self.global_state()
        # mpe2's state() is the agents' observations concatenated: reuse them instead of a second product
        return obs["agents"].reshape(self.num_envs, -1)
