"""MPE ``simple_tag`` (predator-prey), batched in numpy; reproduces ``mpe2.simple_tag_v4`` (mpe2 1.2) step for
step, every option included (see ``tests/test_mpe_parity.py``).

Card
----
- **Agents**: two groups, in mpe2's order: ``"adversaries"`` (``num_adversaries`` predators ``adversary_0 ..``,
  radius 0.075, accel 3, max speed 1.0) and ``"agents"`` (``num_good`` prey ``agent_0 ..``, radius 0.05, accel 4,
  max speed 1.3); all silent. ``num_obstacles`` immovable obstacles (radius 0.2) that every agent collides with;
  agents collide with each other too. Physics: :mod:`envs.core.mpe`.
- **State**: ``pos [B, n + num_obstacles, 2]`` (adversaries, prey, obstacles) and ``vel [B, n, 2]``
  (``n = num_adversaries + num_good``). At reset agent positions are uniform in ``[-1, 1]^2``, obstacle positions
  uniform in ``[-0.9, 0.9]^2``, velocities zero (mpe2's ``reset_world``).
- **Actions**: discrete (default) ``0`` no-op, ``1`` ``-x``, ``2`` ``+x``, ``3`` ``-y``, ``4`` ``+y``; with
  ``continuous_actions=True`` a 5-vector in ``[0, 1]`` (clipped) whose force is ``(a[2] − a[1], a[4] − a[3])``.
  Either is multiplied by the agent's accel; speeds are clipped to the agent's max speed.
- **Observation** of agent ``i``: own velocity (2), own position (2), the obstacle block (2 per slot), the
  other-agent block (2 per slot), then a velocity block. By default every obstacle and every other agent is seen in
  mpe2 order, and the velocity block holds the velocity of every *other prey* (``2·num_good`` for an adversary,
  ``2(num_good−1)`` for a prey): 16 for an adversary, 14 for a prey. With partial observability (``radius``,
  ``num_*_neighbors``, ``knn_mode`` as in :mod:`~envs.core.simple_spread`), the position blocks hold the visible
  entities (``"compact"``: nearest first in ``num_*_neighbors`` slots, then zeros; ``"masked"``: the default slots,
  hidden ones zeroed); the velocity block then has, in ``"compact"`` mode, one pair per other-agent slot (the
  velocity of a visible prey, zeros for an adversary or an empty slot) and, in ``"masked"`` mode, one pair per
  other prey (zeros when hidden).
- **Global state**: the agents' *full* observations concatenated, adversaries first (mpe2's ``state()`` without
  partial observability; 62 by default), whatever the observation options.
- **Reward** (after the move), with ``caught(a, g) = ‖p_a − p_g‖ < 0.125``: every adversary gets
  ``10 · #{(a, g) : caught(a, g)}`` (the count over *all* adversary/prey pairs, so the adversaries share it);
  prey ``g`` gets ``−10 · #{a : caught(a, g)} − Σ_{x, y} bound(|p_g|)`` with the boundary penalty
  ``bound(v) = 0`` for ``v < 0.9``, ``10(v − 0.9)`` for ``v < 1``, else ``min(exp(2v − 2), 10)``.
- **Curriculum** (``curriculum=True``): the prey's accel and max speed are scaled by 0.5, 0.75, 1.0 in stages
  0, 1, 2; a row takes the stage's speeds at its next reset (as mpe2's ``reset_world``).
- **Episode end**: truncated after ``max_cycles`` (25) steps. With ``terminate_on_success=True`` a row terminates
  once every prey is caught by at least one adversary at the same time; success on the last allowed step is a
  termination (mpe2 1.2's rule).
- **Arguments**: ``num_envs=1``, ``seed=None``, ``num_good=1``, ``num_adversaries=3``, ``num_obstacles=2`` (may
  be 0), ``max_cycles=25``, ``continuous_actions=False``, ``dynamic_rescaling=True`` (render-only in mpe2),
  ``curriculum=False``, ``terminate_on_success=False``, ``num_agent_neighbors=None`` (in ``[0, n−1]``),
  ``num_landmark_neighbors=None`` (in ``[0, num_obstacles]``), ``radius=None`` (> 0), ``knn_mode="compact"``.

>>> core = SimpleTag(num_envs=4, seed=0)
>>> obs = core.observe()
>>> obs["adversaries"].shape, obs["agents"].shape, core.global_state().shape
((4, 3, 16), (4, 1, 14), (4, 62))
>>> out = core.step({"adversaries": np.zeros((4, 3), dtype=np.int64), "agents": np.zeros((4, 1), dtype=np.int64)})
>>> out.rewards["adversaries"].shape, out.rewards["agents"].shape
((4, 3), (4, 1))
>>> po = SimpleTag(num_envs=4, seed=0, num_agent_neighbors=1, radius=0.5)
>>> po.observe()["adversaries"].shape, po.global_state().shape  # compact: 1 agent slot and its velocity slot
((4, 3, 12), (4, 62))
"""

from __future__ import annotations

import numpy as np

from .base import GroupInfo, check_positive_int
from .mpe import (
    ACTION_DIM,
    N_ACTIONS,
    MPECore,
    ParticleWorld,
    check_visibility,
    fill_slots,
    norm2,
    slot_count,
    slot_weights,
)

ADVERSARY_SIZE, GOOD_SIZE, OBSTACLE_SIZE = 0.075, 0.05, 0.2  #: radii
ADVERSARY_ACCEL, GOOD_ACCEL = 3.0, 4.0  #: action-to-force gains
ADVERSARY_MAX_SPEED, GOOD_MAX_SPEED = 1.0, 1.3  #: speed limits
CATCH_REWARD = 10.0  #: adversary bonus / prey penalty per collision
ADVERSARY_COLOR = np.array([0.85, 0.35, 0.35])
GOOD_COLOR = np.array([0.35, 0.85, 0.35])
OBSTACLE_COLOR = np.array([0.25, 0.25, 0.25])


def boundary_penalty(x: np.ndarray) -> np.ndarray:
    """mpe2's prey penalty ``bound(x)`` for ``x = |coordinate|``, elementwise.

    >>> boundary_penalty(np.array([0.5, 0.95, 1.0, 1.5, 3.0])).round(4).tolist()
    [0.0, 0.5, 1.0, 2.7183, 10.0]
    """
    x = np.asarray(x, dtype=np.float64)
    # exp(3) > 10 already, so capping the exponent keeps exp finite without changing min(exp(2x - 2), 10).
    far = np.minimum(np.exp(np.minimum(2.0 * x - 2.0, 3.0)), 10.0)
    return np.where(x < 0.9, 0.0, np.where(x < 1.0, (x - 0.9) * 10.0, far))


class SimpleTag(MPECore):
    """Batched MPE ``simple_tag`` core (see the module card)."""

    name = "simple_tag"
    _state_fields = ("pos", "vel")

    #: the prey's accel and max speed factor in each stage (mpe2's ``prey_speed_factor``).
    CURRICULUM_STAGES = ({"prey_speed_factor": 0.5}, {"prey_speed_factor": 0.75}, {"prey_speed_factor": 1.0})
    _state_fields = ("pos", "vel", "prey_speed_factor")

    def __init__(self, num_envs: int = 1, seed: int | None = None, *, num_good: int = 1, num_adversaries: int = 3,
                 num_obstacles: int = 2, max_cycles: int = 25, continuous_actions: bool = False,
                 dynamic_rescaling: bool = True, curriculum: bool = False, terminate_on_success: bool = False,
                 num_agent_neighbors: int | None = None, num_landmark_neighbors: int | None = None,
                 radius: float | None = None, knn_mode: str = "compact") -> None:
        super().__init__(num_envs, seed, check_positive_int("max_cycles", max_cycles), continuous_actions)
        self.num_good = ng = check_positive_int("num_good", num_good)
        self.num_adversaries = na = check_positive_int("num_adversaries", num_adversaries)
        self.num_obstacles = m = check_positive_int("num_obstacles", num_obstacles, minimum=0)
        self.n_agents = n = na + ng
        self._init_options(curriculum, terminate_on_success, dynamic_rescaling)
        self.visibility = vis = check_visibility(num_agent_neighbors, num_landmark_neighbors, radius, knn_mode,
                                                 n_other_agents=n - 1, n_landmarks=m, landmark_word="obstacles")
        self._init_world(ParticleWorld(
            agent_size=np.r_[np.full(na, ADVERSARY_SIZE), np.full(ng, GOOD_SIZE)],
            landmark_size=np.full(m, OBSTACLE_SIZE),
            agent_accel=np.r_[np.full(na, ADVERSARY_ACCEL), np.full(ng, GOOD_ACCEL)],
            agent_max_speed=np.r_[np.full(na, ADVERSARY_MAX_SPEED), np.full(ng, GOOD_MAX_SPEED)],
            agent_collide=True, landmark_collide=True))
        self._colors = np.r_[np.tile(ADVERSARY_COLOR, (na, 1)), np.tile(GOOD_COLOR, (ng, 1)),
                             np.tile(OBSTACLE_COLOR, (m, 1))]
        self.prey_speed_factor = np.ones(self.num_envs)  # [B]: the curriculum's factor, fixed at each row's reset
        self._is_prey = (np.arange(n) >= na)[:, None]  # [n, 1]
        self._group_ids = {"adversaries": np.arange(na), "agents": np.arange(na, n)}
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
        #: per group, the columns of the other-agent block that hold prey (the same for every agent of a group).
        self._prey_mask = {g: self._others[ids[0]] >= na for g, ids in self._group_ids.items()}  # [n-1] bool
        self._prey_cols = {g: np.flatnonzero(mask) for g, mask in self._prey_mask.items()}
        full_common = 4 + 2 * m + 2 * (n - 1)
        full_dims = {"adversaries": full_common + 2 * ng, "agents": full_common + 2 * (ng - 1)}
        agent_slots = vis.slots(vis.num_agent_neighbors, n - 1)
        common = 4 + 2 * vis.slots(vis.num_landmark_neighbors, m) + 2 * agent_slots
        if vis.agents_full or vis.knn_mode == "masked":
            self.obs_dims = {g: common + full_dims[g] - full_common for g in full_dims}
        else:  # compact: one velocity pair per other-agent slot
            self.obs_dims = dict.fromkeys(full_dims, common + 2 * agent_slots)
        names = {"adversaries": tuple(f"adversary_{i}" for i in range(na)),
                 "agents": tuple(f"agent_{i}" for i in range(ng))}
        infos = []
        for g in ("adversaries", "agents"):
            if self.continuous_actions:
                infos.append(GroupInfo(g, names[g], self.obs_dims[g], action_dim=ACTION_DIM, action_low=0.0,
                                       action_high=1.0))
            else:
                infos.append(GroupInfo(g, names[g], self.obs_dims[g], n_actions=N_ACTIONS))
        self._set_groups(*infos)
        self.state_dim = na * full_dims["adversaries"] + ng * full_dims["agents"]

        # full observation of agent i as 2-d pieces: vel, pos, obstacles - pos, other agents - pos, other prey's vel.
        def slots(i):
            out = [(("vel", i), None), (("pos", i), None)]
            out += [(("pos", n + j), ("pos", i)) for j in range(m)]
            out += [(("pos", j), ("pos", i)) for j in range(n) if j != i]
            out += [(("vel", j), None) for j in range(na, n) if j != i]
            return out

        self._obs_m = {"adversaries": self._obs_matrix([s for i in range(na) for s in slots(i)]),
                       "agents": self._obs_matrix([s for i in range(na, n) for s in slots(i)])}
        self._state_m = np.concatenate([self._obs_m["adversaries"], self._obs_m["agents"]], axis=1)
        self.reset()

    def _reset_rows(self, idx: np.ndarray) -> None:
        n = self.n_agents
        self.pos[idx, :n] = self.rng.uniform(-1.0, 1.0, size=(idx.size, n, 2))
        self.pos[idx, n:] = self.rng.uniform(-0.9, 0.9, size=(idx.size, self.num_obstacles, 2))
        self.vel[idx] = 0.0
        if self.curriculum:
            self.prey_speed_factor[idx] = self.CURRICULUM_STAGES[self.curriculum_stage]["prey_speed_factor"]

    def _advance(self, actions):
        na, n, p, w = self.num_adversaries, self.n_agents, self._p, self.world
        a = np.concatenate([actions["adversaries"], actions["agents"]], axis=1)  # [B, n] or [B, n, 5]
        if self.curriculum:  # mpe2 sets the prey's accel and max speed to base · factor at reset
            scale = np.where(self._is_prey, self.prey_speed_factor, 1.0)  # [n, B]
            w.step(p, self._v, a, self.continuous_actions, gain=w.accel[:, None] * scale,
                   max_speed=w.max_speed[:, None] * scale)
        else:
            w.step(p, self._v, a, self.continuous_actions)
        prey = p[:, na:n]  # [2, ng, B]
        caught = norm2(p[:, :na, None, :] - prey[:, None, :, :]) < ADVERSARY_SIZE + GOOD_SIZE  # [na, ng, B]
        per_prey = caught.sum(axis=0, dtype=np.float64)  # [ng, B]: adversaries touching each prey
        terminated = (per_prey > 0).all(axis=0) if self.terminate_on_success else np.zeros(self.num_envs, bool)
        per_prey *= CATCH_REWARD
        prey_reward = boundary_penalty(np.abs(prey)).sum(axis=0)  # [ng, B]
        prey_reward += per_prey
        np.negative(prey_reward, out=prey_reward)
        adv_reward = np.broadcast_to(per_prey.sum(axis=0)[:, None], (self.num_envs, na))  # [B, na]: shared
        return ({"adversaries": np.ascontiguousarray(adv_reward), "agents": np.ascontiguousarray(prey_reward.T)},
                terminated)

    def observe(self):
        B, vis = self.num_envs, self.visibility
        if vis.full:
            return {"adversaries": self._apply(self._obs_m["adversaries"]).reshape(B, self.num_adversaries, -1),
                    "agents": self._apply(self._obs_m["agents"]).reshape(B, self.num_good, -1)}
        n, p, v = self.n_agents, self._p, self._v  # batch-last [2, E, B], [2, n, B]
        out = {}
        for g, ids in self._group_ids.items():
            own = p[:, ids, None, :]  # [2, a, 1, B]
            others = self._others[ids]  # [a, n-1]
            rel, other_vel = p[:, others] - own, v[:, others]  # [2, a, n-1, B]: positions relative to the agent
            obstacles = p[:, None, n:, :] - own  # [2, a, m, B]
            w_obstacles = None if vis.landmarks_full else slot_weights(obstacles, vis.num_landmark_neighbors, vis)
            prey = self._prey_cols[g]
            if vis.agents_full:
                w_agents = w_vel = None
                vel_src = other_vel[:, :, prey]
            else:
                w_agents = slot_weights(rel, vis.num_agent_neighbors, vis)  # [a, S, n-1, B]
                if vis.knn_mode == "compact":  # a velocity pair per slot: a visible prey's, else zeros
                    w_vel, vel_src = w_agents & self._prey_mask[g][None, None, :, None], other_vel
                else:  # masked: a pair per other prey, zeros when hidden
                    w_vel, vel_src = w_agents[:, prey][:, :, prey], other_vel[:, :, prey]
            obs = np.zeros((self.obs_dims[g], ids.size, B), dtype=self.obs_dtype)  # [obs_dim, a, B]
            obs[0:2], obs[2:4] = v[:, ids], p[:, ids]
            start = 4
            for x, w in ((obstacles, w_obstacles), (rel, w_agents), (vel_src, w_vel)):
                width = 2 * slot_count(w, x)
                fill_slots(obs[start:start + width], x, w)
                start += width
            out[g] = np.ascontiguousarray(obs.transpose(2, 1, 0))
        return out

    def global_state(self):
        return self._apply(self._state_m)
