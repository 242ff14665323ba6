"""Level-Based Foraging, step for step as lbforaging 2.0.0's ``ForagingEnv``: agents with levels collect food together.

Card
----
- **Agents**: one group ``"agents"`` of ``players`` agents named ``agent_0 .. agent_{n-1}`` (lbforaging's player order).
- **World**: a ``field_size`` grid (``rows × cols``; an int means a square), positions ``(row, col)`` with row 0 at the
  top. Each agent has a level; each food item a level and a cell. Agents never stand on food.
- **Reset** (the distribution of lbforaging's ``spawn_players`` / ``spawn_food``; our own random stream):
  agents on distinct cells drawn uniformly over the whole field; agent ``i`` draws its level uniformly from
  ``[min_player_level[π(i)], max_player_level[π(i)]]`` for a random permutation ``π`` (a scalar bound applies to all).
  Food ``k = 0, 1, ...`` is placed uniformly on an *interior* cell (not on the border rows or columns) that is free of
  agents and at L1 distance ≥ 3 from every food already placed (lbforaging: no food in the 3×3 neighbourhood nor two
  cells away in the same row or column). lbforaging places food by rejection sampling with 1,000 proposals shared by all
  food items; we draw the same number of proposals (geometric) so that, exactly as there, *fewer than*
  ``max_num_food`` items appear when the field is crowded (e.g. a 5×5 field holds at most 2, and a first food in its
  centre blocks all others). Food ``k`` draws its level from ``[min_food_level[σ(k)], max_food_level[σ(k)]]`` (``σ`` a
  random permutation); ``max_food_level=None`` means the sum of the three lowest agent levels of this episode (with
  ≤ 3 agents: all their levels); ``force_coop=True`` sets every food to its upper bound, so by default every food needs
  every agent (up to three) loading together.
- **Actions** (6, discrete): ``0`` NONE, ``1`` NORTH (row − 1), ``2`` SOUTH (row + 1), ``3`` WEST (col − 1), ``4`` EAST
  (col + 1), ``5`` LOAD. An invalid action (a move off the field or onto food; LOAD with no food in the 4-neighbourhood)
  becomes NONE. Moves are resolved at once: every agent claims its target cell (an agent that stays or loads claims its
  own cell) and a move happens only if its target has exactly one claimant. Nothing else is checked, as in lbforaging:
  two agents swapping cells pass through each other, and in a chain (A moves into B, who stays; C moves into A's cell)
  C lands on A, who stayed, so **two agents can share a cell**.
- **Action mask** (only with ``mask_invalid_actions=True``; TorchRL ``("agents", "action_mask")``, PettingZoo
  ``infos[agent]["action_mask"]``): lbforaging's valid actions (its ``_valid_actions``), :meth:`valid_actions`:
  NONE always, a move that stays on the field and off food, LOAD beside food. The rules do not change: an invalid
  action is still NONE. Off by default, as in EPyMARL and TorchRL's ``LBForagingEnv`` (neither exposes a mask).
  It matters to greedy learners: an invalid action changes nothing, so a greedy feed-forward policy that picks one
  sees the same observation again and repeats it; masked, it cannot stall on a LOAD with no food beside it or a move
  off the field or onto food (it can still wait beside food, do NONE, or walk into another agent).
- **Loading**: the loading agents adjacent (4-neighbourhood) to a food item form its group; the food is collected when
  the sum of the group's levels is ≥ its level, and removed.
- **Reward** (per agent, lbforaging's): an agent of a group that collects food of level ``F`` gets ``level · F``,
  divided by ``(sum of the group's levels) · (sum of all food levels spawned this episode)`` when
  ``normalize_reward=True`` (an episode's rewards then sum to 1 when all food is eaten); each agent of a group that
  fails gets ``−penalty`` (unnormalised); every other agent 0. Each agent's reward entry is its own reward. EPyMARL
  sums them into its team reward (an episode's return is then 1 when all food is eaten); marl-trl's team-value
  algorithms train on their agent *mean* (:class:`marl_trl.transforms.TeamReward`), ``1 / players`` of that: multiply
  by ``players`` to compare with EPyMARL's returns.
- **Observation** of agent ``i`` (float; lbforaging's layout), with ``sight`` ``s``:

  * ``grid_observation=False`` (``obs_dim = 3·max_num_food + 3·players``, or ``+ 2·players`` without levels): first
    ``max_num_food`` triples ``(row, col, level)`` of the food in sight, in row-major order, then one entry per agent
    in sight, **itself first**, then the others in index order: ``(row, col, level)`` or ``(row, col)`` with
    ``observe_agent_levels=False``. Unused slots are ``(-1, -1, 0)`` / ``(-1, -1)``, so slots are packed: an
    agent's slot index says nothing about who it is. Coordinates are relative to the top-left corner of the agent's
    view, clipped to the field: ``x − r + min(s, r)`` for an agent at row ``r`` (the same for columns). Food is in
    sight within ``s`` rows and columns. lbforaging's agent test is ``0 ≤ x − r + min(s, r) ≤ 2s`` on both axes,
    which near the top and left edges **sees agents up to 2s cells away** (an agent at row 0 sees rows 0..2s); we
    reproduce it. With ``sight ≥ field size − 1`` everything is in sight at absolute coordinates.
  * ``grid_observation=True`` (``obs_dim = 3·(2s+1)²``): three ``(2s+1) × (2s+1)`` layers centred on the agent,
    flattened layer-major then row-major: agent levels (or 1 without levels; when agents share a cell the higher index
    is drawn), food levels, and access (1 on free in-field cells, 0 off the field and on agents and food).
- **Observation bounds**: lbforaging's observation space (``-1`` for an empty slot, coordinates up to the field's
  last row and column, levels up to the highest an agent or food can hold; on a non-square field each coordinate by
  its own axis, where lbforaging swaps them), as a TorchRL ``Bounded`` spec and a PettingZoo ``Box``; the state's
  bounds are those of the full-sight vector layout.
- **Global state** (``state_dim = 3·max_num_food + 3·players``): what lbforaging would give agent 0 with full sight,
  vector layout and levels: the food triples ``(row, col, level)`` in row-major order, padded with ``(-1, -1, 0)``,
  then ``(row, col, level)`` of every agent in index order. It holds the whole state whatever ``sight`` and layout.
- **Episode end**: terminated when no food is left (including a reset that could place none: the next step terminates);
  truncated after ``max_episode_steps`` (50) steps. lbforaging reports both as ``done`` with ``truncated=False``; a
  last step that eats the last food is a termination.
- **Arguments** (lbforaging's names; the defaults are ``Foraging-8x8-2p-2f-v3``): ``num_envs=1``, ``seed=None``,
  ``players=2``, ``field_size=8`` (int or ``(rows, cols)``, each ≥ 3), ``max_num_food=2``, ``sight=None`` (the field
  size: full sight), ``min_player_level=1``, ``max_player_level=2`` (ints or one per agent), ``min_food_level=1``,
  ``max_food_level=None`` (ints or one per food), ``force_coop=False``, ``normalize_reward=True``,
  ``grid_observation=False``, ``observe_agent_levels=True``, ``penalty=0.0``, ``max_episode_steps=50``,
  ``mask_invalid_actions=False`` (ours: expose the action mask above), ``observe_last_action=False`` (ours, EPyMARL's
  ``obs_last_action``: append to every agent's observation the one-hot of the action it took last, valid or not,
  all zero after a reset; ``obs_dim`` grows by 6, the state does not). It too matters to greedy feed-forward
  learners: after an action that changed nothing, the observation is no longer the same, so the policy can choose
  otherwise (both arguments together are the inputs of the ``qmix-Foraging-10x10-3p-3f-masked-last-action`` preset).
  :func:`parse_task_id` turns lbforaging's task ids into these (``make_env("Foraging-8x8-2p-2f-coop-v3")``).
- **Scripted reference** (ours, not lbforaging's): :func:`planner_actions`, a centralised team read from the global
  state (each food gets the nearest agents whose levels suffice; they load once all stand beside it), is
  ``marl_trl.evaluation.baselines.make_policy("planner", env)``: what a task allows within its steps, measured on the
  held-out episodes by ``benchmarks/lbf_planner.py``.
- **Where lbforaging 2.0.0 itself falls short** (the dynamics are identical): its ``grid_observation=True`` cannot
  be built under gymnasium ≥ 1.0 (its ``Box`` is given ``shape=(3,)`` for ``(3, 2s+1, 2s+1)`` bounds); its vector
  observation space swaps the row and column bounds, so its own check fails on non-square fields; at a reset it keeps
  the previous episode's positions while placing agents, which changes nothing in distribution (every cell labelling
  is alike) but needs one free cell, so we require ``players < rows·cols``. Food cannot spawn in a field without
  interior cells, so ``field_size`` must be at least 3×3; ``max_num_food`` above what the spacing rule can ever fit
  (5×5: 2) is accepted, as lbforaging's ids ``Foraging-5x5-*-3f/4f`` are, with a warning.

>>> core = LevelBasedForaging(num_envs=4, seed=0, force_coop=True)
>>> obs = core.reset()
>>> obs["agents"].shape, core.global_state().shape
((4, 2, 12), (4, 12))
>>> out = core.step({"agents": np.full((4, 2), 5)})
>>> out.rewards["agents"].shape, bool(out.terminated.any())
((4, 2), False)
"""

from __future__ import annotations

import functools
import re
import warnings

import numpy as np

from .base import BatchedCore, GroupInfo, batch_first_view, check_bool, check_positive_int

#: ``(d_row, d_col)`` of the six actions NONE, NORTH, SOUTH, WEST, EAST, LOAD.
MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1], [0, 0]], dtype=np.int64)
LOAD = 5
#: proposals lbforaging's ``spawn_food`` makes, for all food items together.
FOOD_ATTEMPTS = 1000
#: offsets of the cells a food item keeps free of other food (L1 distance <= 2).
_SPACING = np.array([(dr, dc) for dr in range(-2, 3) for dc in range(-2, 3) if abs(dr) + abs(dc) <= 2])

_TASK_ID = re.compile(r"Foraging(?P<grid>-grid)?(?:-(?P<sight>\d+)s)?-(?P<rows>\d+)x(?P<cols>\d+)-(?P<players>\d+)p-"
                      r"(?P<food>\d+)f(?P<coop>-coop)?(?P<ind>-ind)?(?P<pen>-pen)?-v3")
_TASK_ID_PATTERN = "'Foraging[-grid][-<sight>s]-<size>x<size>-<players>p-<food>f[-coop][-ind][-pen]-v3'"


def parse_task_id(task_id: str) -> tuple[str, dict]:
    """``("lbf", kwargs)`` for one of lbforaging 2.0.0's task ids, with the keyword arguments it registers for it.

    lbforaging registers ``Foraging[-2s]-{5..19}x{5..19}-{2..9}p-{1..4}f[-coop]-v3`` (sight 2 or the field size,
    levels 1-2, 50 steps) and, after ``lbforaging.register_grid_envs()``, ``Foraging-grid[-{sight}s]-...-v3``. The same
    pattern is accepted beyond those ranges, with any ``-<sight>s``, a non-square ``<rows>x<cols>`` and the suffixes
    its id format reserves: ``-ind`` (``max_food_level=1``) and ``-pen`` (``penalty=0.1``).

    >>> parse_task_id("Foraging-2s-8x8-2p-2f-coop-v3")[1]["sight"]
    2

    Raises:
        ValueError: the id does not follow the pattern (the message gives it and an example).
    """
    m = _TASK_ID.fullmatch(task_id) if isinstance(task_id, str) else None
    if m is None:
        raise ValueError(f"unknown Level-Based Foraging task id {task_id!r}; expected {_TASK_ID_PATTERN} as "
                         f"lbforaging 2.0.0 registers them, e.g. 'Foraging-8x8-2p-2f-coop-v3' or "
                         f"'Foraging-2s-10x10-3p-3f-v3'.")
    rows, cols = int(m["rows"]), int(m["cols"])
    kwargs = {"players": int(m["players"]), "min_player_level": 1, "max_player_level": 2, "field_size": (rows, cols),
              "min_food_level": 1, "max_food_level": 1 if m["ind"] else None, "max_num_food": int(m["food"]),
              "sight": int(m["sight"]) if m["sight"] else max(rows, cols), "max_episode_steps": 50,
              "force_coop": bool(m["coop"]), "grid_observation": bool(m["grid"])}
    if not m["grid"] or m["pen"]:  # lbforaging's grid ids leave penalty at its default
        kwargs["penalty"] = 0.1 if m["pen"] else 0.0
    return "lbf", kwargs


def _levels(name: str, value, length: int, what: str, allow_none: bool = False) -> np.ndarray | None:
    """``value`` (an int, or one int per agent / food) as an int64 ``[length]`` array of levels >= 1."""
    if value is None and allow_none:
        return None
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return np.full(length, check_positive_int(name, value), dtype=np.int64)
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise TypeError(f"{name} must be an int >= 1 or a sequence of {length} of them (one per {what})"
                        f"{', or None' if allow_none else ''}, got {value!r}.")
    items = np.asarray(value).ravel().tolist() if isinstance(value, np.ndarray) else list(value)
    if len(items) != length:
        raise ValueError(f"{name} must have one level per {what} ({length}), got {len(items)}: {items}.")
    return np.array([check_positive_int(f"{name}[{i}]", v) for i, v in enumerate(items)], dtype=np.int64)


def _field(value) -> tuple[int, int]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = (value, value)
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(f"field_size must be an int or a (rows, cols) pair, got {value!r}.")
    rows, cols = (check_positive_int("field_size", v) for v in value)
    if min(rows, cols) < 3:
        raise ValueError(f"field_size must be at least 3x3 (food spawns on interior cells, off the border), "
                         f"got {rows}x{cols}.")
    return rows, cols


@functools.lru_cache(maxsize=64)
def food_capacity(rows: int, cols: int) -> int | None:
    """The most food lbforaging's spawn rule fits in an empty ``rows × cols`` field (interior cells, L1 distance >= 3),
    or ``None`` when that is costly to compute (an interior over 8 cells both ways or over 40 cells one way).

    >>> food_capacity(5, 5), food_capacity(6, 6)
    (2, 4)
    """
    h, w = rows - 2, cols - 2
    if min(h, w) > 8 or max(h, w) > 40:
        return None
    if w > h:
        h, w = w, h
    patterns = [m for m in range(1 << w) if not (m & (m << 1) or m & (m << 2))]  # row spacing >= 3
    best = {(0, 0): 0}  # (row before last, last row) -> most food so far
    for _ in range(h):
        nxt: dict[tuple[int, int], int] = {}
        for (p2, p1), count in best.items():
            near = p1 | (p1 << 1) | (p1 >> 1) | p2  # L1 <= 2 from the two rows above
            for m in patterns:
                if not m & near:
                    key, val = (p1, m), count + bin(m).count("1")
                    if nxt.get(key, -1) < val:
                        nxt[key] = val
        best = nxt
    return max(best.values())


class LevelBasedForaging(BatchedCore):
    """Batched Level-Based Foraging core (see the module card).

    State per row: ``agent_pos [B, n, 2]`` and ``agent_level [B, n]``; ``food_pos [B, F, 2]`` and ``food_level [B, F]``
    (level 0: eaten or never spawned; slots in spawn order); ``food_spawned [B]``, the sum of the levels spawned at the
    reset (the reward normaliser). The first four are writable views of batch-innermost storage (``_pos [2, n, B]``,
    ``_level [n, B]``, ``_food [2, F, B]``, ``_food_level [F, B]``), so that every numpy loop runs over the batch.
    """

    name = "lbf"
    _state_fields = ("agent_pos", "agent_level", "food_pos", "food_level", "food_spawned", "last_action")

    def __init__(self, num_envs: int = 1, seed: int | None = None, *, players: int = 2, field_size=8,
                 max_num_food: int = 2, sight: int | None = None, min_player_level=1, max_player_level=2,
                 min_food_level=1, max_food_level=None, force_coop: bool = False, normalize_reward: bool = True,
                 grid_observation: bool = False, observe_agent_levels: bool = True, penalty: float = 0.0,
                 max_episode_steps: int = 50, mask_invalid_actions: bool = False,
                 observe_last_action: bool = False) -> None:
        super().__init__(num_envs, seed, check_positive_int("max_episode_steps", max_episode_steps))
        self.players = n = check_positive_int("players", players)
        self.field_size = (R, C) = _field(field_size)
        self.max_num_food = F = check_positive_int("max_num_food", max_num_food)
        self.sight = max(R, C) if sight is None else check_positive_int("sight", sight)
        self.max_episode_steps = self.max_steps
        self.min_player_level = _levels("min_player_level", min_player_level, n, "agent")
        self.max_player_level = _levels("max_player_level", max_player_level, n, "agent")
        self.min_food_level = _levels("min_food_level", min_food_level, F, "food item")
        self.max_food_level = _levels("max_food_level", max_food_level, F, "food item", allow_none=True)
        self.force_coop = check_bool("force_coop", force_coop)
        self.normalize_reward = check_bool("normalize_reward", normalize_reward)
        self.grid_observation = check_bool("grid_observation", grid_observation)
        self.observe_agent_levels = check_bool("observe_agent_levels", observe_agent_levels)
        self.mask_invalid_actions = check_bool("mask_invalid_actions", mask_invalid_actions)
        self.has_action_masks = self.mask_invalid_actions  # the faces expose valid_actions() as the action mask
        self.observe_last_action = check_bool("observe_last_action", observe_last_action)
        if isinstance(penalty, bool) or not isinstance(penalty, (int, float, np.integer, np.floating)):
            raise TypeError(f"penalty must be a number >= 0, got {penalty!r} of type {type(penalty).__name__}.")
        if not np.isfinite(penalty) or penalty < 0:
            raise ValueError(f"penalty must be a finite number >= 0 (the reward of a failed load is -penalty), "
                             f"got {penalty!r}.")
        self.penalty = float(penalty)
        self._check_levels_and_room()

        g = 2 * self.sight + 1
        obs_dim = 3 * g * g if self.grid_observation else 3 * F + (3 if self.observe_agent_levels else 2) * n
        low, high = self._obs_box()
        if self.observe_last_action:  # then one-hot the action each agent took last (all zero after a reset)
            obs_dim, low, high = obs_dim + len(MOVES), low + (0.0,) * len(MOVES), high + (1.0,) * len(MOVES)
        self._set_groups(GroupInfo("agents", tuple(f"agent_{i}" for i in range(n)), obs_dim, n_actions=len(MOVES),
                                   obs_low=low, obs_high=high))
        self.state_dim = 3 * F + 3 * n
        self.state_low, self.state_high = self._vector_box(True)
        B = self.num_envs
        self._pos = np.zeros((2, n, B), dtype=np.int64)  # (row, col) of every agent, batch innermost
        self._level = np.ones((n, B), dtype=np.int64)
        self._food = np.zeros((2, F, B), dtype=np.int64)
        self._food_level = np.zeros((F, B), dtype=np.int64)
        self.food_spawned = np.zeros(B, dtype=np.int64)
        self._last_action = np.full((n, B), -1, dtype=np.int64)  # -1: none yet this episode
        interior = np.zeros((R, C), dtype=bool)
        interior[1:-1, 1:-1] = True
        self._interior = interior
        # observer i's agent order: itself, then the others in index order
        self._self_first = np.array([[i] + [j for j in range(n) if j != i] for i in range(n)], dtype=np.int64)
        self.reset()

    # [B, ...] views of the batch-innermost storage (get_state/set_state and tests use these)
    agent_pos = batch_first_view("_pos")
    agent_level = batch_first_view("_level")
    food_pos = batch_first_view("_food")
    food_level = batch_first_view("_food_level")
    last_action = batch_first_view("_last_action")

    def _check_levels_and_room(self) -> None:
        R, C = self.field_size
        for kind, lo, hi in (("player", self.min_player_level, self.max_player_level),
                             ("food", self.min_food_level, self.max_food_level)):
            if hi is not None and (lo > hi).any():
                i = int(np.argmax(lo > hi))
                raise ValueError(f"min_{kind}_level must be <= max_{kind}_level for every {kind}, got "
                                 f"{lo.tolist()} > {hi.tolist()} at index {i}.")
        if self.max_food_level is None and not self.force_coop:
            least = int(np.sort(self.min_player_level)[:3].sum())  # lowest possible sum of the three lowest levels
            if (self.min_food_level > least).any():
                raise ValueError(f"min_food_level {self.min_food_level.tolist()} must be <= {least}: with "
                                 f"max_food_level=None a food's level is at most the sum of the three lowest agent "
                                 f"levels, which can be {least} (min_player_level {self.min_player_level.tolist()}).")
        if self.players >= R * C:
            raise ValueError(f"players={self.players} cannot fit: a {R}x{C} field has {R * C} cells and lbforaging's "
                             f"reset needs one left free, so players must be <= {R * C - 1}.")
        interior = (R - 2) * (C - 2)
        if self.max_num_food > interior:
            raise ValueError(f"max_num_food={self.max_num_food} cannot fit: food spawns on the {interior} interior "
                             f"cells of a {R}x{C} field (no food on the border).")
        lattice = -(-(R - 2) // 3) * -(-(C - 2) // 3)  # food on every third row and column always fits
        cap = food_capacity(R, C) if self.max_num_food > lattice else None
        if cap is not None and self.max_num_food > cap:
            warnings.warn(f"max_num_food={self.max_num_food}: lbforaging's spawn rule (food at L1 distance >= 3, off "
                          f"the border) fits at most {cap} food in a {R}x{C} field, so at most {cap} ever spawn (as "
                          f"in lbforaging); the observation keeps {self.max_num_food} food slots.", stacklevel=3)

    # ------------------------------------------------------------------------------------------------------- reset
    def _reset_rows(self, idx: np.ndarray) -> None:
        rng, m, n, F = self.rng, idx.size, self.players, self.max_num_food
        R, C = self.field_size
        # agents: a uniformly random injective placement over all cells (the n smallest of iid keys, in key order)
        keys = rng.random((m, R * C))
        first = np.argpartition(keys, n - 1, axis=1)[:, :n]
        cells = np.take_along_axis(first, np.argsort(np.take_along_axis(keys, first, 1), axis=1), 1)  # [m, n]
        pos = np.stack([cells // C, cells % C], axis=-1)
        perm = np.argsort(rng.random((m, n)), axis=1)  # agent i gets the level bounds of agent perm[i]
        level = rng.integers(self.min_player_level[perm], self.max_player_level[perm] + 1)
        # food bounds, permuted over the food items
        if self.max_food_level is None:
            hi = np.repeat(np.sort(level, axis=1)[:, :3].sum(1, keepdims=True), F, axis=1)  # [m, F]
        else:
            hi = np.broadcast_to(self.max_food_level, (m, F))
        lo = hi if self.force_coop else np.broadcast_to(self.min_food_level, (m, F))
        fperm = np.argsort(rng.random((m, F)), axis=1)
        lo, hi = np.take_along_axis(lo, fperm, 1), np.take_along_axis(hi, fperm, 1)
        # food: each item uniform over the free interior cells while lbforaging's proposals last
        blocked = np.broadcast_to(~self._interior, (m, R, C)).copy()
        rows = np.arange(m)
        blocked[rows[:, None], pos[..., 0], pos[..., 1]] = True
        food_pos = np.zeros((m, F, 2), dtype=np.int64)
        food_level = np.zeros((m, F), dtype=np.int64)
        used = np.zeros(m, dtype=np.int64)
        alive = np.ones(m, dtype=bool)
        n_interior = (R - 2) * (C - 2)
        for k in range(F):
            free = ~blocked.reshape(m, -1)
            count = free.sum(1)
            alive &= count > 0
            p = np.where(alive, count, 1) / n_interior
            used += np.where(alive, rng.geometric(p), 0)
            alive &= used <= FOOD_ATTEMPTS
            pick = rng.random(m)
            choice = np.argmax(np.cumsum(free, 1) > np.floor(pick * count)[:, None], axis=1)
            r, c = choice // C, choice % C
            food_pos[:, k, 0], food_pos[:, k, 1] = r, c
            food_level[:, k] = np.where(alive, rng.integers(lo[:, k], hi[:, k] + 1), 0)
            placed = rows[alive]
            for dr, dc in _SPACING:
                rr, cc = r[placed] + dr, c[placed] + dc
                ok = (rr >= 0) & (rr < R) & (cc >= 0) & (cc < C)
                blocked[placed[ok], rr[ok], cc[ok]] = True
        self.agent_pos[idx], self.agent_level[idx] = pos, level
        self.food_pos[idx], self.food_level[idx] = food_pos, food_level
        self.food_spawned[idx] = food_level.sum(1)
        self.last_action[idx] = -1

    # -------------------------------------------------------------------------------------------------------- step
    def _advance(self, actions):
        a = np.ascontiguousarray(actions["agents"].T)  # [n, B]
        self._last_action[:] = a  # the action taken, valid or not (EPyMARL's obs_last_action)
        R, C = self.field_size
        r, c = self._pos  # [n, B] each
        fr, fc = self._food  # [F, B] each
        level, food_level = self._level, self._food_level
        live = food_level > 0
        tr, tc = r + MOVES[a, 0], c + MOVES[a, 1]
        on_food = (live & (tr[:, None] == fr) & (tc[:, None] == fc)).any(1)  # [n, B]
        moving = (a >= 1) & (a <= 4) & (tr >= 0) & (tr < R) & (tc >= 0) & (tc < C) & ~on_food
        tr, tc = np.where(moving, tr, r), np.where(moving, tc, c)
        claims = ((tr[:, None] == tr) & (tc[:, None] == tc)).sum(1)  # [n, B] claimants of each agent's target
        alone = claims == 1
        # loading: agents that load stand still; each is adjacent to at most one food item (the spacing rule)
        adjacent = live & (np.abs(r[:, None] - fr) + np.abs(c[:, None] - fc) == 1)  # [n, F, B]
        loaders = adjacent & (a == LOAD)[:, None]
        group = (loaders * level[:, None]).sum(0)  # [F, B] sum of the loading levels at each food
        eaten = live & (group > 0) & (group >= food_level)
        share = (level[:, None] * food_level).astype(np.float64)  # [n, F, B]
        if self.normalize_reward:
            share /= np.maximum(group * self.food_spawned, 1).astype(np.float64)
        reward = np.where(loaders & eaten, share, 0.0).sum(1) - self.penalty * (loaders & ~eaten).any(1)  # [n, B]
        self._pos[0], self._pos[1] = np.where(alone, tr, r), np.where(alone, tc, c)
        self._food_level[eaten] = 0
        return {"agents": reward.T}, ~(self._food_level > 0).any(0)

    def valid_actions(self) -> np.ndarray:
        """``[B, n, 6] bool``: lbforaging's valid actions now (NONE; moves on the field and off food; LOAD beside
        food). :meth:`action_masks` returns them when the core was built with ``mask_invalid_actions=True``."""
        R, C = self.field_size
        r, c = self._pos
        fr, fc = self._food
        live = self._food_level > 0
        tr, tc = r + MOVES[:, 0, None, None], c + MOVES[:, 1, None, None]  # [6, n, B]
        on_food = (live & (tr[:, :, None] == fr) & (tc[:, :, None] == fc)).any(2)
        valid = (tr >= 0) & (tr < R) & (tc >= 0) & (tc < C) & ~on_food
        valid[0] = True
        valid[LOAD] = (live & (np.abs(r[:, None] - fr) + np.abs(c[:, None] - fc) == 1)).any(1)
        return valid.transpose(2, 1, 0)

    def action_masks(self) -> dict[str, np.ndarray]:
        return {"agents": self.valid_actions()} if self.mask_invalid_actions else super().action_masks()

    # ------------------------------------------------------------------------------------------------ observations
    def _max_levels(self) -> tuple[int, int]:
        """The highest agent and food level an observation can hold (lbforaging's observation space: without
        ``max_food_level``, a food's level is at most the sum of the three highest-bounded lowest agent levels)."""
        top_player = int(self.max_player_level.max())
        top_food = (int(self.max_food_level.max()) if self.max_food_level is not None
                    else int(np.sort(self.max_player_level)[:3].sum()))
        return top_player, top_food

    def _vector_box(self, levels: bool) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Bounds of the vector layout: lbforaging's ``Box`` (``-1`` for an empty slot, coordinates up to the
        field's last row and column; lbforaging puts the column count on the row entry, the same on its square
        fields)."""
        (R, C), F, n = self.field_size, self.max_num_food, self.players
        top_player, top_food = self._max_levels()
        player_low, player_high = ((-1, -1, 0), (R - 1, C - 1, top_player)) if levels else ((-1, -1), (R - 1, C - 1))
        low = (-1, -1, 0) * F + player_low * n
        high = (R - 1, C - 1, top_food) * F + player_high * n
        return tuple(map(float, low)), tuple(map(float, high))

    def _obs_box(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Bounds of an agent's observation, lbforaging's observation space for either layout."""
        if not self.grid_observation:
            return self._vector_box(self.observe_agent_levels)
        cells = (2 * self.sight + 1) ** 2
        top_player, top_food = self._max_levels()
        high = (top_player if self.observe_agent_levels else 1,) * cells + (top_food,) * cells + (1,) * cells
        return (0.0,) * (3 * cells), tuple(map(float, high))

    def observe(self):
        obs = self._grid_obs() if self.grid_observation else self._vector_obs()
        if self.observe_last_action:
            last = self.last_action
            onehot = (last[..., None] == np.arange(len(MOVES))).astype(self.obs_dtype)  # -1 -> all zero
            obs = np.concatenate([obs, onehot], axis=-1)
        return {"agents": obs}

    def _food_rank(self) -> tuple[np.ndarray, np.ndarray]:
        """``(live [F, B], earlier [F, F, B])``: which food is left, and ``earlier[g, f]``: food ``g`` is left and comes
        before ``f`` in row-major order (so a food's slot among a set of foods is its count of earlier ones there)."""
        live = self._food_level > 0
        key = self._food[0] * self.field_size[1] + self._food[1]
        return live, live[:, None] & (key[:, None] < key)

    def _vector_obs(self) -> np.ndarray:
        B, n, F, s = self.num_envs, self.players, self.max_num_food, self.sight
        r, c = self._pos  # [n, B]
        fr, fc = self._food  # [F, B]
        top, left = r - np.minimum(s, r), c - np.minimum(s, c)  # the view's corner, clipped to the field
        live, earlier = self._food_rank()
        seen = live & (np.abs(fr - r[:, None]) <= s) & (np.abs(fc - c[:, None]) <= s)  # [n, F, B]
        slot = (seen[:, :, None] & earlier).sum(1)  # [n, F, B]: the packed slot of each food in sight
        levels = np.broadcast_to(self._food_level, (n, F, B))
        food = _scatter(seen, slot, F, (fr - top[:, None], fc - left[:, None], levels), (-1, -1, 0))
        ar, ac = r - top[:, None], c - left[:, None]  # [n (observer), n (seen), B]
        seen = (ar >= 0) & (ar <= 2 * s) & (ac >= 0) & (ac <= 2 * s)
        eye = np.eye(n, dtype=bool)[:, :, None]
        others = seen & ~eye
        before = np.tri(n, k=-1, dtype=bool)[None, :, :, None]  # [1, j, k, 1]: k < j (cumsum is slow along axis 1)
        slot = np.where(eye, 0, (others[:, None] & before).sum(2) + 1)  # itself first, then the others in order
        fields, pad = ((ar, ac, np.broadcast_to(self._level, (n, n, B))), (-1, -1, 0)) if self.observe_agent_levels \
            else ((ar, ac), (-1, -1))
        agents = _scatter(seen, slot, n, fields, pad)
        obs = np.empty((n, 3 * F + len(agents) * n, B), dtype=self.obs_dtype)  # [n, obs_dim, B], no last action
        for k, v in enumerate(food):
            obs[:, k: 3 * F: 3] = v
        for k, v in enumerate(agents):
            obs[:, 3 * F + k:: len(agents)] = v
        return np.ascontiguousarray(obs.transpose(2, 0, 1))

    def _grid_obs(self) -> np.ndarray:
        B, n, s = self.num_envs, self.players, self.sight
        R, C = self.field_size
        g = 2 * s + 1
        layers = np.zeros((B, R + 2 * s, C + 2 * s, 3), dtype=self.obs_dtype)
        layers[:, s:s + R, s:s + C, 2] = 1
        b = np.arange(B)
        pos, level = self.agent_pos, self.agent_level
        pr, pc = pos[..., 0] + s, pos[..., 1] + s  # [B, n]
        for i in range(n):  # in index order, so that the last of agents sharing a cell is drawn
            layers[b, pr[:, i], pc[:, i], 0] = level[:, i] if self.observe_agent_levels else 1
        layers[b[:, None], pr, pc, 2] = 0
        fb, fk = np.nonzero(self.food_level > 0)
        fr, fc = self.food_pos[fb, fk, 0] + s, self.food_pos[fb, fk, 1] + s
        layers[fb, fr, fc, 1] = self.food_level[fb, fk]
        layers[fb, fr, fc, 2] = 0
        span = np.arange(g)
        rows = pos[..., 0][..., None, None] + span[:, None]  # [B, n, g, 1]: padded rows r .. r + 2s
        cols = pos[..., 1][..., None, None] + span[None, :]
        view = layers[b[:, None, None, None], rows, cols]  # [B, n, g, g, 3]
        return np.ascontiguousarray(view.transpose(0, 1, 4, 2, 3)).reshape(B, n, -1)

    def global_state(self):
        B, F = self.num_envs, self.max_num_food
        live, earlier = self._food_rank()
        slot = earlier.sum(0)  # [F, B]
        food = _scatter(live[None], slot[None], F, (self._food[0][None], self._food[1][None], self._food_level[None]),
                        (-1, -1, 0))  # 3 x [1, F, B]
        out = np.empty((3 * F + 3 * self.players, B), dtype=self.obs_dtype)
        for k, v in enumerate(food):
            out[k: 3 * F: 3] = v[0]
        out[3 * F::3], out[3 * F + 1::3], out[3 * F + 2::3] = self._pos[0], self._pos[1], self._level
        return np.ascontiguousarray(out.T)

    # ------------------------------------------------------------------------------------------------------ render
    def render(self, index: int = 0, size: int = 256) -> np.ndarray:
        """An ``[size, size, 3] uint8`` picture of row ``index``: grey grid lines, food as green squares (darker for
        higher levels), agents as coloured discs (darker for higher levels), row 0 at the top."""
        R, C = self.field_size
        cell = size / max(R, C)
        centres = (np.arange(size) + 0.5) / cell  # pixel centres in cell units
        y, x = centres[:, None], centres[None, :]
        frame = np.full((size, size, 3), 255, dtype=np.uint8)
        frame[(y >= R) | (x >= C)] = 200  # outside a non-square field
        line = max(1.0, cell / 16) / cell
        frame[((y % 1 < line) | (x % 1 < line)) & (y < R) & (x < C)] = 180
        top = max(int(self.max_player_level.max()), int(self.food_level[index].max()), 1)
        for (r, c), lv in zip(self.food_pos[index], self.food_level[index]):
            if lv > 0:
                shade = 0.35 + 0.4 * (1 - lv / (top + 1))
                frame[(np.abs(y - r - 0.5) < 0.32) & (np.abs(x - c - 0.5) < 0.32)] = np.round(
                    np.array([0.15, shade + 0.2, 0.15]) * 255)
        palette = np.array([[0.2, 0.3, 0.85], [0.85, 0.3, 0.2], [0.6, 0.2, 0.7], [0.9, 0.6, 0.1], [0.1, 0.6, 0.7]])
        for i, ((r, c), lv) in enumerate(zip(self.agent_pos[index], self.agent_level[index])):
            colour = palette[i % len(palette)] * (1.1 - 0.4 * lv / (top + 1))
            frame[(y - r - 0.5) ** 2 + (x - c - 0.5) ** 2 <= 0.36 ** 2] = np.round(np.clip(colour, 0, 1) * 255)
        return frame


# ------------------------------------------------------------------------------------------------------- planner
_BIG = 1 << 20


def planner_actions(state: np.ndarray, *, players: int, max_num_food: int, field_size,
                    rng: np.random.Generator) -> np.ndarray:
    """A centralised scripted team, from global states ``state [..., 3·max_num_food + 3·players]`` (the layout of
    :meth:`LevelBasedForaging.global_state`: it reads every food and agent, so it is an upper reference for learners,
    which see less, and a heuristic, not a proven optimum). ``[..., players]`` int64 actions.

    Each call plans afresh: distances are Manhattan distances to a food's nearest neighbouring cell.

    1. **Teams**: the food whose cheapest team is nearest is served first, then the next with the agents left, and
       so on; a food's cheapest team is the shortest prefix of the free agents, ordered by their distance to it,
       whose levels sum to at least its level (the prefix minimises the team's largest distance). An agent left
       over heads for its nearest food as a helper.
    2. **Cells**: the agents heading for a food, nearest first, each take the nearest of its four neighbouring cells
       no one of them took yet.
    3. **Actions**: an agent beside its food LOADs when the levels of the agents beside that food that head for it
       reach the food's level, else it waits (NONE); an agent on its way moves, in index order, to a cell no food,
       no agent that stays and no earlier mover's target holds (nor a later mover's current cell), preferring the
       axis with more to go; with no move that brings it closer, it steps aside at random (``rng``) or waits, so that
       two agents cannot block each other forever.
    """
    n, F = players, max_num_food
    R, C = _field(field_size)
    s = np.asarray(state)
    lead = s.shape[:-1]
    s = np.rint(s.reshape(-1, s.shape[-1])).astype(np.int64)
    B = s.shape[0]
    b = np.arange(B)
    food = s[:, :3 * F].reshape(B, F, 3)
    fpos, flev = food[..., :2], food[..., 2]
    agents = s[:, 3 * F:].reshape(B, n, 3)
    apos, alev = agents[..., :2], agents[..., 2]
    live = flev > 0  # [B, F]
    dist = np.abs(apos[:, :, None] - fpos[:, None]).sum(-1) - 1  # [B, n, F]: to the food's nearest neighbour
    dist = np.where(live[:, None], dist, _BIG)
    # 1. teams
    target = np.full((B, n), -1)
    free, open_ = np.ones((B, n), dtype=bool), live.copy()
    for _ in range(min(n, F)):
        d = np.where(free[:, :, None], dist, _BIG)  # [B, n, F]
        order = np.argsort(d, axis=1, kind="stable")
        sorted_d = np.take_along_axis(d, order, 1)
        cum = np.cumsum(np.where(sorted_d < _BIG, alev[b[:, None, None], order], 0), axis=1)
        enough = cum >= flev[:, None]
        k = enough.argmax(1)  # [B, F]: the last member's rank
        cost = np.take_along_axis(sorted_d, k[:, None], 1)[:, 0]
        cost = np.where(enough.any(1) & open_, cost, _BIG)
        best = cost.argmin(1)
        ok = cost[b, best] < _BIG
        rank = np.argsort(order[b, :, best], axis=1)  # [B, n]: each agent's rank for the chosen food
        member = ok[:, None] & (rank <= k[b, best][:, None])
        target = np.where(member, best[:, None], target)
        free &= ~member
        open_[b[ok], best[ok]] = False
    helper = free & live.any(1)[:, None]
    target = np.where(helper, dist.argmin(2), target)
    # 2. cells: the four neighbours of the target food (food is interior, so all on the field)
    has = target >= 0
    tf = np.where(has, target, 0)
    own = np.take_along_axis(dist, tf[..., None], 2)[..., 0]  # [B, n]
    cell = apos.copy()
    taken = np.zeros((B, F, 4), dtype=bool)
    for i in np.argsort(np.where(has, own, _BIG), axis=1, kind="stable").T:  # agents, nearest first
        f = tf[b, i]
        cells = fpos[b, f][:, None] + MOVES[1:5]  # [B, 4, 2]
        gap = np.abs(cells - apos[b, i][:, None]).sum(-1) + np.where(taken[b, f], _BIG, 0)
        j = gap.argmin(1)
        go = has[b, i] & (gap[b, j] < _BIG)
        taken[b[go], f[go], j[go]] = True
        cell[b[go], i[go]] = cells[b, j][go]
    # 3. actions
    beside = has & (own == 0)
    heading = (target[:, :, None] == np.arange(F)) & beside[:, :, None]  # [B, n, F]
    ready = ((heading * alev[:, :, None]).sum(1) >= flev) & live  # [B, F]
    action = np.where(beside & ready[b[:, None], tf], LOAD, 0)
    moving = has & ~beside & (cell != apos).any(-1)
    grid = np.zeros((B, R, C), dtype=np.int64)  # claims: live food, agents staying or not yet moved
    fb, fk = np.nonzero(live)
    grid[fb, fpos[fb, fk, 0], fpos[fb, fk, 1]] = _BIG
    np.add.at(grid, (np.repeat(b, n), apos[..., 0].ravel(), apos[..., 1].ravel()), 1)
    for i in range(n):
        pos = apos[:, i]
        nxt = pos[:, None] + MOVES[1:5]  # [B, 4, 2]
        inside = (nxt[..., 0] >= 0) & (nxt[..., 0] < R) & (nxt[..., 1] >= 0) & (nxt[..., 1] < C)
        rr, cc = np.clip(nxt[..., 0], 0, R - 1), np.clip(nxt[..., 1], 0, C - 1)
        free_cell = inside & (grid[b[:, None], rr, cc] == 0)
        gap = np.abs(cell[:, i] - pos)  # [B, 2]: rows and columns to go
        closer = (np.abs(nxt - cell[:, i][:, None]).sum(-1) < gap.sum(-1)[:, None])
        axis_gap = gap[:, [0, 0, 1, 1]]  # NORTH, SOUTH move rows; WEST, EAST columns
        score = np.where(free_cell & closer, 2.0 + axis_gap, np.where(free_cell, rng.random((B, 4)), -np.inf))
        wait = np.where((free_cell & closer).any(1), -np.inf, rng.random(B))  # no way closer: wait or step aside
        pick = np.concatenate([wait[:, None], score], 1).argmax(1)  # 0: wait, 1..4: a move
        go = moving[:, i] & (pick > 0)
        action[go, i] = pick[go]
        dest = np.where(go[:, None], nxt[b, np.maximum(pick - 1, 0)], pos)
        grid[b, pos[:, 0], pos[:, 1]] -= 1  # one agent per row here: plain indexing adds once per row
        grid[b, dest[:, 0], dest[:, 1]] += 1 + _BIG * go  # a mover's target: no one else may claim it
    return action.reshape(*lead, n)


def _scatter(seen: np.ndarray, slot: np.ndarray, slots: int, values, pad) -> list[np.ndarray]:
    """Pack entries into slots: ``seen``, ``slot`` ``[m, k, B]`` (``slot`` distinct among the seen entries of a row) and
    each of ``values`` ``[m, k, B]`` -> one ``[m, slots, B]`` array per value, entry ``(i, slot[i, j])`` holding
    ``value[i, j]`` for the seen ``j`` and ``pad`` where nothing lands."""
    hit = seen[:, :, None] & (slot[:, :, None] == np.arange(slots)[:, None])  # [m, k, slots, B]
    filled = hit.any(1)
    return [np.where(filled, (hit * v[:, :, None]).sum(1), p) for v, p in zip(values, pad)]
