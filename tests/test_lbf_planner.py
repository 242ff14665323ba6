"""The scripted Level-Based Foraging team (``envs.core.lbf.planner_actions``, ``make_policy("planner", env)``) and
``benchmarks/lbf_planner.py``: it waits for its team and loads together, solves the held-out episodes of a
cooperative task that random does not, and exists only for Level-Based Foraging."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import lbf_planner  # noqa: E402
from marl_trl.envs.core.lbf import LOAD, LevelBasedForaging, planner_actions  # noqa: E402

import marl_trl  # noqa: E402
from marl_trl.evaluation.baselines import make_policy  # noqa: E402

NONE, NORTH, SOUTH, WEST, EAST = range(5)


def _state(food, agents):
    """The global state layout: food (row, col, level) triples, then agents' (row, col, level)."""
    return np.array([[v for item in (*food, *agents) for v in item]], dtype=np.float32)


def _plan(food, agents, field=6, seed=0):
    return planner_actions(_state(food, agents), players=len(agents), max_num_food=len(food), field_size=field,
                           rng=np.random.default_rng(seed))[0].tolist()


def test_an_agent_beside_food_it_cannot_load_alone_waits_for_its_partner():
    # food of level 2 at (2, 2); agent 0 (level 1) beside it at (2, 3); agent 1 (level 1) at (4, 2), two rows below
    assert _plan([(2, 2, 2)], [(2, 3, 1), (4, 2, 1)]) == [NONE, NORTH]
    # both beside it: both load
    assert _plan([(2, 2, 2)], [(2, 3, 1), (3, 2, 1)]) == [LOAD, LOAD]
    # a food its own level reaches: it loads at once, and the other heads for the other food
    assert _plan([(2, 2, 1), (4, 4, 2)], [(2, 3, 1), (0, 4, 2)]) == [LOAD, SOUTH]


def test_the_nearest_sufficient_team_is_sent_and_movers_keep_off_food_and_waiting_agents():
    # a level-3 food needs both (levels 1 and 2); each takes its own neighbouring cell
    assert _plan([(3, 3, 3)], [(3, 0, 1), (0, 3, 2)], field=7) == [EAST, SOUTH]
    # on either side of the food, each heads for its own side, never onto the food
    assert _plan([(3, 3, 2)], [(3, 5, 1), (3, 1, 1)], field=7) == [WEST, EAST]
    # agent 1 stands behind agent 0, who waits beside the food: it never walks into it (it waits or steps away)
    seen = set()
    for seed in range(16):
        first, second = _plan([(3, 3, 2)], [(2, 3, 1), (1, 3, 1)], field=7, seed=seed)
        assert first == NONE and second != SOUTH
        seen.add(second)
    assert len(seen) > 1  # the way out is drawn at random, so that two agents cannot block each other for ever


def test_the_planner_solves_what_random_does_not_on_the_heldout_episodes():
    task = "Foraging-8x8-2p-2f-coop-v3"
    rows = {r["policy"]: r for r in lbf_planner.measure(task, episodes=200)}
    assert set(rows) == {"planner", "random"}
    planner, rand = rows["planner"], rows["random"]
    assert planner["solved"] >= 0.95 > rand["solved"]  # every food needs both agents loading together
    assert planner["return"] >= planner["solved"] - 1e-6  # a solved episode returns 1 (normalised rewards)
    assert planner["episode_steps"] < rand["episode_steps"]
    assert planner["team_players"] == 2 and planner["episodes"] == 200


def test_the_planner_is_seeded_and_its_moves_are_valid():
    core = LevelBasedForaging(num_envs=64, seed=5, players=3, field_size=9, max_num_food=3)
    core.reset()
    kw = dict(players=3, max_num_food=3, field_size=(9, 9))
    for _ in range(20):
        a = planner_actions(core.global_state(), rng=np.random.default_rng(1), **kw)
        b = planner_actions(core.global_state(), rng=np.random.default_rng(1), **kw)
        np.testing.assert_array_equal(a, b)
        valid = core.valid_actions()  # lbforaging's: the planner never picks a move off the field or onto food
        assert np.take_along_axis(valid, a[..., None], -1).all()
        core.step({"agents": a})


def test_the_planner_exists_for_level_based_foraging_only():
    with pytest.raises(ValueError, match="Level-Based Foraging"):
        make_policy("planner", marl_trl.make_env("navigation"))
    with pytest.raises(ValueError, match="'planner'"):
        make_policy("nope", marl_trl.make_env("navigation"))
