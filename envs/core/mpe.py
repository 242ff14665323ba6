"""Vectorised multi-particle-environment (MPE) physics shared by :mod:`~envs.core.simple_spread` and
:mod:`~envs.core.simple_tag`: a batched, pure-numpy reimplementation of mpe2 1.1.1's world step
(``_mpe_utils/core.py``) and action mapping (``simple_env._set_action``).

Card
----
- **Entities**: ``n_agents`` movable agents followed by ``n_landmarks`` immovable landmarks (mpe2's
  ``world.entities`` order). A core exposes every entity's position as ``pos [B, n_agents + n_landmarks, 2]``
  (agents first) and the agents' velocities as ``vel [B, n_agents, 2]``; landmarks never move.
- **Controls** (:meth:`ParticleWorld.controls`): discrete action ``0`` no-op, ``1`` ``-x``, ``2`` ``+x``,
  ``3`` ``-y``, ``4`` ``+y`` (a unit force); a continuous action ``a`` in mpe2's ``Box(0, 1, (5,))`` gives the force
  ``(a[2] − a[1], a[4] − a[3])`` (``a[0]`` is unused). Either is scaled by the agent's ``accel``
  (:data:`DEFAULT_SENSITIVITY` = 5 when it has none).
- **Contacts**: every pair of colliding entities ``(a, b)`` with at least one movable pushes with the soft force
  ``CONTACT_FORCE · (p_a − p_b)/‖p_a − p_b‖ · k·softplus((r_a + r_b − ‖p_a − p_b‖)/k)``, ``k = CONTACT_MARGIN``,
  applied ``+`` to ``a`` and ``−`` to ``b`` (immovable entities feel nothing). It acts at any distance (it only
  fades), exactly as in mpe2.
- **Integration** (:meth:`ParticleWorld.integrate`), in mpe2's order: ``pos += vel·dt`` with the *old* velocity,
  then ``vel = vel·(1 − damping) + force/mass·dt``, then the speed is clipped to ``max_speed`` (where an agent has
  one). No noise (mpe2's ``u_noise``/``c_noise`` are ``None`` in these tasks).

Layout. numpy is slow on arrays whose innermost axis is tiny (``[B, 3, 2]`` broadcasts run 2-element inner loops),
so :class:`MPECore` keeps its state *batch-last* in one buffer ``_s [S, B]`` whose rows are the x positions of all
entities, their y positions, then the agents' x and y velocities (``S = 2·n_entities + 2·n_agents``); the physics
works on the views ``_p [2, E, B]`` and ``_v [2, n, B]``. The public ``pos``/``vel`` are batch-first views of the
same memory, and observations are built batch-first by the matrix product ``_s.T @ M`` (every entry of ``M`` is
0 or ±1 with at most two non-zeros per column, so the product is exactly the differences mpe2 computes).

Every row's result is independent of the batch size (``B`` rows step exactly like ``B`` single-row cores): forces
are accumulated in a fixed order (:func:`ordered_sum`) rather than by a BLAS product, whose rounding depends on
the shapes; the BLAS products that remain (observations, continuous controls, collision counts) are exact.

All physics constants live in this module.

>>> world = ParticleWorld(agent_size=[0.15, 0.15], landmark_size=[0.05], landmark_collide=False)
>>> p = np.array([[[0.0], [0.2], [1.0]], [[0.0], [0.0], [1.0]]])  # [2, 2 agents + 1 landmark, B=1]
>>> v = np.zeros((2, 2, 1))  # [2, n, B]
>>> u = world.controls(np.array([[2, 0]]), continuous=False)  # agent 0 pushes +x with accel 5
>>> u[:, :, 0].T.tolist()
[[5.0, 0.0], [0.0, 0.0]]
>>> world.integrate(p, v, world.forces(p, u))
>>> bool(v[0, 1, 0] > 0), p[:, 2, 0].tolist()  # the overlapping agent 1 is pushed away; the landmark stays
(True, [1.0, 1.0])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .base import BatchedCore, check_bool, check_positive_float
from .render import draw_circles

# ------------------------------------------------------------------------------- physics constants (mpe2 World)
DIM_C = 2  #: communication channel size in simple_spread and simple_tag (all agents are silent there)
DT = 0.1  #: simulation timestep
DAMPING = 0.25  #: velocity damping per step
CONTACT_FORCE = 1e2  #: contact response stiffness
CONTACT_MARGIN = 1e-3  #: softness ``k`` of the contact (softplus) penetration
MASS = 1.0  #: every entity's mass (mpe2's ``initial_mass``)
DEFAULT_SENSITIVITY = 5.0  #: action-to-force gain of an agent whose ``accel`` is ``None``
N_ACTIONS = 5  #: discrete actions: no-op, -x, +x, -y, +y
ACTION_DIM = 5  #: continuous action length (mpe2's ``Box(0, 1, (5,))`` for a silent, movable agent)

#: unit force of each discrete action (mpe2 ``_set_action``): no-op, -x, +x, -y, +y.
DISCRETE_MOVES = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])

#: lower clip of the softplus argument. ``exp`` of a very negative number underflows through numpy's slow path
#: (and ``np.logaddexp`` is slow everywhere); clipping at -200 changes a force by < 1e-85, i.e. nothing.
_SOFTPLUS_FLOOR = -200.0
#: rows per block of the observation products (see :meth:`MPECore._apply`).
_OBS_BLOCK = 512
#: above this argument ``exp`` would overflow, so the stable (slower) softplus is used instead.
_SOFTPLUS_FAST_MAX = 700.0


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of all pairs ``i < j`` among ``n`` items, in mpe2's loop order.

    >>> [a.tolist() for a in pair_indices(3)]
    [[0, 0, 1], [1, 2, 2]]
    """
    i, j = np.triu_indices(n, k=1)
    return i.astype(np.int64), j.astype(np.int64)


def norm2(d: np.ndarray) -> np.ndarray:
    """Euclidean length over the *first* axis (of size 2) of a batch-last ``[2, ..., B]`` array."""
    out = d[0] * d[0]
    out += d[1] * d[1]
    return np.sqrt(out, out=out)


def pair_dist(p: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``delta = p[:, i] − p[:, j]`` ``[2, P, B]`` and its length ``[P, B]`` for positions ``p [2, E, B]``."""
    delta = np.take(p, i, axis=1)  # [2, P, B]
    delta -= np.take(p, j, axis=1)
    return delta, norm2(delta)


def ordered_sum(terms: np.ndarray, axis: int) -> np.ndarray:
    """Sum ``terms`` (batch-last, ``[..., B]``) over ``axis`` strictly in order, so a row never depends on ``B``.

    numpy adds along a non-innermost axis slice by slice; only when that axis becomes the innermost (``B == 1``)
    does it switch to pairwise summation, and then only for 8 terms or more, so terms past the 7th are added one
    at a time.

    >>> t = np.arange(24.0).reshape(2, 3, 4)
    >>> np.array_equal(ordered_sum(t, axis=1), t.sum(axis=1))
    True
    """
    terms = np.moveaxis(terms, axis, 0)
    out = terms[:7].sum(axis=0)
    for k in range(7, terms.shape[0]):
        out += terms[k]
    return out


class ParticleWorld:
    """Static layout and batched physics of one MPE world: ``n_agents`` movable agents, then ``n_landmarks``
    immovable landmarks. Arrays are batch-last: positions ``p [2, E, B]``, velocities and forces ``[2, n, B]``.

    Args:
        agent_size: ``[n_agents]`` radii.
        landmark_size: ``[n_landmarks]`` radii.
        agent_accel: ``[n_agents]`` action-to-force gains, or ``None`` for :data:`DEFAULT_SENSITIVITY`.
        agent_max_speed: ``[n_agents]`` speed limits, or ``None`` for none.
        agent_collide: whether agents collide (with each other and with colliding landmarks).
        landmark_collide: whether landmarks collide with agents (landmark pairs never move, so never matter).
    """

    def __init__(self, agent_size: Sequence[float], landmark_size: Sequence[float] = (),
                 agent_accel: Sequence[float] | None = None, agent_max_speed: Sequence[float] | None = None,
                 agent_collide: bool = True, landmark_collide: bool = True) -> None:
        self.agent_size = np.asarray(agent_size, dtype=np.float64).reshape(-1)  # [n]
        self.landmark_size = np.asarray(landmark_size, dtype=np.float64).reshape(-1)  # [m]
        self.n_agents = n = self.agent_size.size
        self.n_landmarks = m = self.landmark_size.size
        self.n_entities = n + m
        self.size = np.concatenate([self.agent_size, self.landmark_size])  # [E]
        accel = np.full(n, DEFAULT_SENSITIVITY) if agent_accel is None else np.asarray(agent_accel, np.float64)
        self.accel = accel.reshape(n)  # [n]
        self.max_speed = None if agent_max_speed is None else np.asarray(agent_max_speed, np.float64).reshape(n)
        self._max_speed_col = None if self.max_speed is None else self.max_speed[:, None]  # [n, 1]

        # discrete controls: a [2, n * 5] table of accel-scaled unit forces, looked up with np.take.
        self._uniform_accel = bool(n == 0 or np.all(self.accel == self.accel[0]))
        if self._uniform_accel:
            self._table = DISCRETE_MOVES.T * (self.accel[0] if n else DEFAULT_SENSITIVITY)  # [2, 5]
        else:
            table = DISCRETE_MOVES.T[:, None, :] * self.accel[None, :, None]  # [2, n, 5]
            self._table = table.reshape(2, n * N_ACTIONS)
        self._table_offset = (np.arange(n, dtype=np.int64) * N_ACTIONS)[:, None]  # [n, 1]
        # continuous controls: u_t [2n, B] = W.T @ a.reshape(B, 5n).T picks (a2 - a1, a4 - a3) of every agent.
        w = np.zeros((n, ACTION_DIM, 2, n))
        for k in range(n):
            w[k, 2, 0, k], w[k, 1, 0, k], w[k, 4, 1, k], w[k, 3, 1, k] = 1.0, -1.0, 1.0, -1.0
        self._cont_w_t = {np.dtype(np.float64): w.reshape(n * ACTION_DIM, 2 * n).T.copy()}  # [2n, 5n]
        self._cont_w_t[np.dtype(np.float32)] = self._cont_w_t[np.dtype(np.float64)].astype(np.float32)
        self._gain_col = self.accel[:, None]  # [n, 1] float64

        # contact pairs (i < j, both collide, at least one movable = i is an agent since agents come first).
        collide = np.r_[np.full(n, bool(agent_collide)), np.full(m, bool(landmark_collide))]
        pi, pj = pair_indices(self.n_entities)
        keep = collide[pi] & collide[pj] & (pi < n)
        self.pair_i, self.pair_j = pi[keep], pj[keep]  # [P]
        self.n_pairs = self.pair_i.size
        self.pair_dist_min = self.size[self.pair_i] + self.size[self.pair_j]  # [P]
        self._pair_dist_min_col = self.pair_dist_min[:, None]  # [P, 1]
        # sign[a, p]: +1 if agent a is pair p's first entity, -1 if its second (landmarks are immovable).
        P = self.n_pairs
        sign = np.zeros((n, P))
        sign[self.pair_i, np.arange(P)] = 1.0
        movable_j = self.pair_j < n
        sign[self.pair_j[movable_j], np.flatnonzero(movable_j)] = -1.0
        self.pair_sign = sign  # [n, P]
        # force accumulation independent of the batch size (a BLAS product is not): agent a sums sign * f over the
        # pairs it is in, in pair order (padding slots have sign 0, which adds an exact 0), then adds its control.
        partners = [np.flatnonzero(sign[a]) for a in range(n)]
        width = max((q.size for q in partners), default=0)
        self._acc_pair = np.zeros((n, width), dtype=np.int64)  # [n, max partners]: pair indices, in order
        acc_sign = np.zeros((n, width))
        for a, q in enumerate(partners):
            self._acc_pair[a, : q.size] = q
            acc_sign[a, : q.size] = sign[a, q]
        self._acc_sign = acc_sign[:, :, None]  # [n, max partners, 1]
        self._fast_softplus = bool(self.n_pairs == 0
                                   or self.pair_dist_min.max() / CONTACT_MARGIN < _SOFTPLUS_FAST_MAX)

    # ------------------------------------------------------------------------------------------------ controls
    def controls(self, action: np.ndarray, continuous: bool, gain: np.ndarray | None = None) -> np.ndarray:
        """Force ``[2, n, B]`` from discrete ``[B, n]`` indices or continuous ``[B, n, 5]`` actions in ``[0, 1]``.

        ``gain`` (``[n, B]``) replaces the agents' accels row by row (a curriculum that slows some agents down).
        """
        n = self.n_agents
        if continuous:
            a = np.asarray(action)
            B = a.shape[0]
            w_t = self._cont_w_t.get(a.dtype)
            if w_t is None:
                a, w_t = a.astype(np.float64), self._cont_w_t[np.dtype(np.float64)]
            # the difference is taken in the action's dtype, as mpe2 does, then scaled in float64.
            u = (w_t @ a.reshape(B, n * ACTION_DIM).T).reshape(2, n, B)  # [2, n, B]
            return u * (self._gain_col if gain is None else gain)
        if gain is not None:  # unit moves times the per-row gain: exactly mpe2's ``u *= sensitivity``
            return np.take(DISCRETE_MOVES.T, action.T, axis=1) * gain  # [2, n, B]
        if self._uniform_accel:
            return np.take(self._table, action.T, axis=1)  # [2, n, B]
        return np.take(self._table, action.T + self._table_offset, axis=1)  # [2, n, B]

    # -------------------------------------------------------------------------------------------------- physics
    def forces(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Total force ``[2, n, B]`` on the agents: controls ``u [2, n, B]`` plus all contact forces at ``p``."""
        if self.n_pairs == 0:
            return u
        delta, dist = pair_dist(p, self.pair_i, self.pair_j)  # [2, P, B], [P, B]
        x = self._pair_dist_min_col - dist  # [P, B]  = -(dist - dist_min)
        x /= CONTACT_MARGIN
        if self._fast_softplus:
            np.maximum(x, _SOFTPLUS_FLOOR, out=x)
            np.exp(x, out=x)
            np.log1p(x, out=x)  # softplus(x) = log(1 + e^x)
        else:  # pragma: no cover - only for entities far larger than mpe2's
            x = np.logaddexp(0.0, x)
        x *= CONTACT_FORCE * CONTACT_MARGIN
        x /= dist  # [P, B]: contact_force * penetration / dist
        delta *= x  # [2, P, B]: force on each pair's first entity
        terms = np.take(delta, self._acc_pair, axis=1)  # [2, n, max partners, B]
        terms *= self._acc_sign  # +f where the agent leads the pair, -f where it trails
        force = ordered_sum(terms, axis=2)  # [2, n, B]
        force += u
        return force

    def integrate(self, p: np.ndarray, v: np.ndarray, force: np.ndarray, max_speed: np.ndarray | None = None) -> None:
        """Advance ``p [2, E, B]`` and ``v [2, n, B]`` in place by one step under ``force [2, n, B]``.

        ``max_speed`` (``[n, B]``) replaces the agents' speed limits row by row.
        """
        p[:, : self.n_agents] += v * DT  # position first, with the old velocity (mpe2's order)
        v *= 1.0 - DAMPING
        if MASS != 1.0:
            force /= MASS
        force *= DT
        v += force
        limit = self._max_speed_col if max_speed is None else max_speed
        if limit is not None:
            speed = norm2(v)  # [n, B]
            # factor is exactly 1 where speed <= max_speed, else max_speed / speed.
            np.maximum(speed, limit, out=speed)
            np.divide(limit, speed, out=speed)
            v *= speed

    def step(self, p: np.ndarray, v: np.ndarray, action: np.ndarray, continuous: bool,
             gain: np.ndarray | None = None, max_speed: np.ndarray | None = None) -> None:
        """One mpe2 world step in place: controls, contact forces, integration (``gain``/``max_speed``: ``[n, B]``
        per-row overrides of the agents' accels and speed limits)."""
        self.integrate(p, v, self.forces(p, self.controls(action, continuous, gain)), max_speed)


# ------------------------------------------------------------------------- partial observability (mpe2 1.2)
KNN_MODES = ("compact", "masked")  #: how the visible entities fill an observation block (mpe2's ``knn_mode``)


@dataclass(frozen=True)
class Visibility:
    """What each agent of an MPE core sees of the others (mpe2 1.2's partial-observability arguments).

    An entity (another agent, or a landmark) is *visible* to an agent when it lies within ``radius`` (inclusive; no
    limit when ``None``) and is among the ``k`` nearest of its kind that do (``num_agent_neighbors`` /
    ``num_landmark_neighbors``; no cap when ``None``). With ``knn_mode="compact"`` a block has ``k`` slots (all
    entities when ``k`` is ``None``) holding the visible entities nearest first, then zeros; with ``"masked"`` it
    keeps the full observation's slots in index order and zeroes the hidden entities.
    """

    num_agent_neighbors: int | None = None
    num_landmark_neighbors: int | None = None
    radius: float | None = None
    knn_mode: str = "compact"

    @property
    def agents_full(self) -> bool:
        """Whether the other-agent block is the full observation's (no cap, no radius)."""
        return self.num_agent_neighbors is None and self.radius is None

    @property
    def landmarks_full(self) -> bool:
        return self.num_landmark_neighbors is None and self.radius is None

    @property
    def full(self) -> bool:
        """Whether nothing is hidden (mpe2's default observation)."""
        return self.agents_full and self.landmarks_full

    def slots(self, k: int | None, n_entities: int) -> int:
        """Number of slots of a block over ``n_entities`` entities capped at ``k``."""
        return n_entities if (k is None or self.knn_mode == "masked") else k


def check_visibility(num_agent_neighbors, num_landmark_neighbors, radius, knn_mode, *, n_other_agents: int,
                     n_landmarks: int, landmark_word: str = "landmarks") -> Visibility:
    """Validate mpe2 1.2's partial-observability arguments, raising a ``TypeError``/``ValueError`` naming the one
    that does not fit and its valid range.

    >>> check_visibility(1, None, 0.8, "masked", n_other_agents=2, n_landmarks=3).num_agent_neighbors
    1
    >>> check_visibility(3, None, None, "compact", n_other_agents=2, n_landmarks=3)
    Traceback (most recent call last):
    ...
    ValueError: num_agent_neighbors must be None or an int in [0, 2] (the number of other agents), got 3.
    """
    ks = {}
    for name, k, top, what in (("num_agent_neighbors", num_agent_neighbors, n_other_agents, "other agents"),
                               ("num_landmark_neighbors", num_landmark_neighbors, n_landmarks, landmark_word)):
        if k is None:
            ks[name] = None
            continue
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise TypeError(f"{name} must be None or an int in [0, {top}] (the number of {what}), got {k!r} of type "
                            f"{type(k).__name__}.")
        if not 0 <= k <= top:
            raise ValueError(f"{name} must be None or an int in [0, {top}] (the number of {what}), got {k}.")
        ks[name] = int(k)
    if radius is not None:
        radius = check_positive_float("radius", radius)
    if knn_mode not in KNN_MODES:
        raise ValueError(f"knn_mode must be one of {list(KNN_MODES)}, got {knn_mode!r}.")
    return Visibility(ks["num_agent_neighbors"], ks["num_landmark_neighbors"], radius, knn_mode)


def slot_weights(rel: np.ndarray, k: int | None, vis: Visibility) -> np.ndarray:
    """Which entity each slot of an observation block shows, from batch-last relative positions ``rel [2, a, M, B]``
    (``a`` observers, ``M`` entities each): ``w [a, S, M, B]`` bool, ``w[i, s, j]`` when slot ``s`` of observer ``i``
    holds entity ``j`` (no ``j`` for an empty slot).

    Distances are Euclidean, as mpe2's ``np.linalg.norm``; an entity's rank is the number of entities strictly
    nearer, or as near with a lower index (a stable sort), computed by comparing all pairs over the batch at once.

    >>> rel = np.array([[2.0, 0.5, 0.0], [0.0, 0.0, 1.0]])[:, None, :, None]  # one observer, three entities, B=1
    >>> slot_weights(rel, 2, Visibility(radius=1.5))[0, :, :, 0].astype(int).tolist()  # nearest first, far hidden
    [[0, 1, 0], [0, 0, 1]]
    >>> slot_weights(rel, 1, Visibility(radius=1.5, knn_mode="masked"))[0, :, :, 0].astype(int).tolist()
    [[0, 0, 0], [0, 1, 0], [0, 0, 0]]
    """
    M = rel.shape[2]
    dist = norm2(rel)  # [a, M, B]
    dj, dl = dist[:, :, None, :], dist[:, None, :, :]  # entity j against every other entity l
    before = (dl < dj) | ((dl == dj) & _lower_triangle(M))  # [a, j, l, B]: l sorts before j
    rank = before.sum(axis=2)  # [a, M, B]
    visible = np.ones(dist.shape, dtype=bool) if k is None else rank < k
    if vis.radius is not None:
        visible &= dist <= vis.radius
    if vis.knn_mode == "compact":
        w = rank[:, None, :, :] == np.arange(vis.slots(k, M))[None, :, None, None]  # [a, S, M, B]
    else:
        w = np.broadcast_to(np.eye(M, dtype=bool)[None, :, :, None], (rel.shape[1], M, M, rel.shape[3]))
    return w & visible[:, None]


def _lower_triangle(m: int) -> np.ndarray:
    """``[1, m, m, 1]`` bool, true where the column index is below the row index."""
    return np.tri(m, k=-1, dtype=bool)[None, :, :, None]


def fill_slots(out: np.ndarray, x: np.ndarray, w: np.ndarray | None = None) -> None:
    """Write the slots ``w`` (see :func:`slot_weights`; ``None``: every entity in index order) pick from
    ``x [2, a, M, B]`` into ``out [2·S, a, B]`` (rows ``x0, y0, x1, y1, ...``), zeros where a slot is empty. A slot
    sums one value and exact zeros, so nothing is rounded."""
    if w is not None:
        x = (x[:, :, None, :, :] * w[None]).sum(axis=3)  # [2, a, S, B]
    out.reshape(x.shape[2], 2, *out.shape[1:])[...] = x.transpose(2, 0, 1, 3)


def slot_count(w: np.ndarray | None, x: np.ndarray) -> int:
    """Number of slots :func:`fill_slots` writes for ``w`` over ``x [2, a, M, B]``."""
    return x.shape[2] if w is None else w.shape[1]


class MPECore(BatchedCore):
    """Shared state layout, observation matrices and renderer of the MPE cores (not registered on its own).

    A subclass calls :meth:`_init_world` once its :class:`ParticleWorld` exists, fills :attr:`_colors`, and builds
    its observations with :meth:`_obs_matrix` / :meth:`_apply`.
    """

    _state_fields = ("pos", "vel")
    def _init_options(self, curriculum, terminate_on_success, dynamic_rescaling) -> None:
        """Validate and store mpe2 1.2's episode options (see the subclasses' cards)."""
        self.curriculum = check_bool("curriculum", curriculum)
        self.terminate_on_success = check_bool("terminate_on_success", terminate_on_success)
        #: accepted for mpe2 1.2's signature: it only scales the radii mpe2's pygame renderer draws; nothing the
        #: env computes depends on it, and our renderer always draws true radii.
        self.dynamic_rescaling = check_bool("dynamic_rescaling", dynamic_rescaling)

    def _init_world(self, world: ParticleWorld) -> None:
        self.world = world
        E, n, B = world.n_entities, world.n_agents, self.num_envs
        self._s = np.zeros((2 * E + 2 * n, B))  # [S, B]: x of all entities, y of all entities, vx, vy of agents
        self._p = self._s[: 2 * E].reshape(2, E, B)  # [2, E, B] view
        self._v = self._s[2 * E:].reshape(2, n, B)  # [2, n, B] view
        self._colors = np.full((E, 3), 0.25)

    # batch-first views of the batch-last buffers; assigning to them copies into the buffers.
    @property
    def pos(self) -> np.ndarray:
        """``[B, n_entities, 2]`` positions (agents, then landmarks); a writable view."""
        return self._p.transpose(2, 1, 0)

    @pos.setter
    def pos(self, value) -> None:
        self.pos[...] = value

    @property
    def vel(self) -> np.ndarray:
        """``[B, n_agents, 2]`` agent velocities; a writable view."""
        return self._v.transpose(2, 1, 0)

    @vel.setter
    def vel(self, value) -> None:
        self.vel[...] = value

    def _obs_matrix(self, slots: list[tuple]) -> np.ndarray:
        """``[S, 2·len(slots)]`` matrix ``M`` with ``_s.T @ M`` = the observation pieces listed in ``slots``.

        Each slot is a 2-d piece ``(plus, minus)``; each of the two is ``None``, ``("pos", entity)`` or
        ``("vel", agent)``, and the piece is ``plus − minus`` (``None`` counts as zero).
        """
        E, n = self.world.n_entities, self.world.n_agents
        M = np.zeros((self._s.shape[0], 2 * len(slots)))

        def rows(ref):
            kind, i = ref
            return (i, E + i) if kind == "pos" else (2 * E + i, 2 * E + n + i)

        for c, (plus, minus) in enumerate(slots):
            for ref, sgn in ((plus, 1.0), (minus, -1.0)):
                if ref is not None:
                    rx, ry = rows(ref)
                    M[rx, 2 * c] += sgn
                    M[ry, 2 * c + 1] += sgn
        return M

    def _apply(self, M: np.ndarray) -> np.ndarray:
        """``[B, M.shape[1]]`` batch-first product ``_s.T @ M`` (C-contiguous), in blocks of :data:`_OBS_BLOCK`
        rows: blocks stay in cache and below BLAS's threading threshold (2x faster at 8192 envs, and immune to
        thread contention); every entry is exact, so blocking changes no bit."""
        B = self.num_envs
        if B <= _OBS_BLOCK:
            return (self._s.T @ M).astype(self.obs_dtype, copy=False)
        out = np.empty((B, M.shape[1]), dtype=self.obs_dtype)  # float64 products, rounded once on write
        for start in range(0, B, _OBS_BLOCK):
            np.matmul(self._s[:, start:start + _OBS_BLOCK].T, M, out=out[start:start + _OBS_BLOCK])
        return out

    def render(self, index: int = 0, size: int = 256) -> np.ndarray:
        """``[size, size, 3] uint8`` frame of row ``index``: agents, then landmarks on top (mpe2's drawing order),
        in mpe2's colours, at their true radii, on a square of half-width ``max(1, max |coordinate| + radius)``."""
        pos = np.ascontiguousarray(self.pos[index])
        radii = self.world.size
        extent = max(1.0, float(np.abs(pos).max()) + float(radii.max()))
        return draw_circles(pos, radii, self._colors * (200 / 255), extent=extent, size=size)
