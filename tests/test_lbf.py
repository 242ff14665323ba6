"""The Level-Based Foraging core: argument checks, task ids, the TorchRL and PettingZoo faces, and lbforaging's rules on
hand-built states (each one checked against the expected values *and* against lbforaging 2.0.0 from the same state).
The random-episode parity and the reset distribution are in ``test_lbf_parity.py``."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from lbforaging.foraging import ForagingEnv
from marl_trl.envs.core.lbf import LevelBasedForaging, food_capacity, parse_task_id
from pettingzoo.test import parallel_api_test, parallel_seed_test
from torchrl.envs.utils import check_env_specs

from marl_trl import envs

NONE, NORTH, SOUTH, WEST, EAST, LOAD = range(6)


@pytest.mark.parametrize("kwargs, error, name", [
    ({"sight": 0}, ValueError, "sight"),
    ({"sight": -2}, ValueError, "sight"),
    ({"players": 0}, ValueError, "players"),
    ({"players": 64}, ValueError, "players"),  # 8x8 = 64 cells: lbforaging's reset needs one free
    ({"field_size": 2}, ValueError, "field_size"),
    ({"field_size": (3, 2)}, ValueError, "field_size"),
    ({"field_size": (8,)}, TypeError, "field_size"),
    ({"field_size": 8.0}, TypeError, "field_size"),
    ({"max_num_food": 0}, ValueError, "max_num_food"),
    ({"max_num_food": 37}, ValueError, "max_num_food"),  # an 8x8 field has 36 interior cells
    ({"min_player_level": 3}, ValueError, "min_player_level"),  # > max_player_level=2
    ({"min_player_level": 0}, ValueError, "min_player_level"),
    ({"min_player_level": [1, 2, 1]}, ValueError, "min_player_level"),  # 2 players
    ({"max_player_level": "2"}, TypeError, "max_player_level"),
    ({"min_food_level": 3, "max_food_level": 2}, ValueError, "min_food_level"),
    ({"max_food_level": [1]}, ValueError, "max_food_level"),  # 2 food items
    ({"min_food_level": 5}, ValueError, "min_food_level"),  # max_food_level=None: at most 1 + 1 for two level-1s
    ({"penalty": -0.1}, ValueError, "penalty"),
    ({"penalty": float("nan")}, ValueError, "penalty"),
    ({"penalty": "0.1"}, TypeError, "penalty"),
    ({"max_episode_steps": 0}, ValueError, "max_episode_steps"),
    ({"force_coop": "yes"}, TypeError, "force_coop"),
    ({"grid_observation": 1}, TypeError, "grid_observation"),
    ({"normalize_reward": None}, TypeError, "normalize_reward"),
    ({"observe_agent_levels": 0}, TypeError, "observe_agent_levels"),
    ({"observe_last_action": 1}, TypeError, "observe_last_action"),
])
def test_bad_arguments_name_the_argument(kwargs, error, name):
    with pytest.raises(error, match=name):
        LevelBasedForaging(**kwargs)
    with pytest.raises(error, match=name):
        envs.make_env("lbf", **kwargs)


def test_min_food_level_above_the_agents_is_fine_with_force_coop():
    core = LevelBasedForaging(num_envs=64, seed=0, min_food_level=5, force_coop=True)  # coop: the upper bound only
    live = core.food_level > 0
    assert live.any(1).all() and (core.food_level == np.where(live, core.agent_level.sum(1, keepdims=True), 0)).all()


def test_more_food_than_the_spacing_rule_fits_warns_and_spawns_what_fits():
    assert (food_capacity(5, 5), food_capacity(6, 6), food_capacity(3, 3)) == (2, 4, 1)
    with pytest.warns(UserWarning, match="fits at most 2 food in a 5x5 field"):
        core = envs.make_core("Foraging-5x5-2p-4f-v3", num_envs=500, seed=0)
    count = (core.food_level > 0).sum(1)
    assert core.groups["agents"].obs_dim == 3 * 4 + 3 * 2 and set(np.unique(count)) == {1, 2}


# ------------------------------------------------------------------------------------------------------- task ids
@pytest.mark.parametrize("task_id, expected", [
    ("Foraging-8x8-2p-2f-coop-v3", {"field_size": (8, 8), "players": 2, "max_num_food": 2, "sight": 8,
                                    "force_coop": True, "grid_observation": False, "penalty": 0.0}),
    ("Foraging-2s-10x10-3p-3f-v3", {"field_size": (10, 10), "players": 3, "max_num_food": 3, "sight": 2,
                                    "force_coop": False}),
    ("Foraging-grid-4s-15x15-4p-4f-coop-v3", {"sight": 4, "grid_observation": True, "force_coop": True}),
    ("Foraging-grid-8x8-2p-1f-v3", {"sight": 8, "grid_observation": True, "max_num_food": 1}),
    ("Foraging-8x8-2p-2f-ind-pen-v3", {"max_food_level": 1, "penalty": 0.1}),
    ("Foraging-30x20-12p-9f-v3", {"field_size": (30, 20), "sight": 30, "players": 12, "max_num_food": 9}),
])
def test_parse_task_id(task_id, expected):
    name, kwargs = parse_task_id(task_id)
    assert name == "lbf" and {k: kwargs[k] for k in expected} == expected
    assert kwargs["max_episode_steps"] == 50 and (kwargs["min_player_level"], kwargs["max_player_level"]) == (1, 2)
    assert envs.resolve_name(task_id) == (name, kwargs)
    core = envs.make_core(task_id, num_envs=2, seed=0)
    assert (core.field_size, core.sight, core.players) == (kwargs["field_size"], kwargs["sight"], kwargs["players"])


@pytest.mark.parametrize("task_id", [
    "Foraging-8x8-2p-2f-coop-v2", "Foraging-8x8-2p-coop-v3", "Foraging-8x8-2p-2f-v", "Foraging-8x8-2p-2f-grid-v3",
    "Foraging-coop-8x8-2p-2f-v3", "Foraging-8x8-2p-2f-v3 ", "Foraging-2s-8-2p-2f-v3"])
def test_malformed_task_ids_say_the_pattern_and_give_an_example(task_id):
    for call in (parse_task_id, envs.make_core):
        with pytest.raises(ValueError, match=r"expected 'Foraging\[-grid\]\[-<sight>s\]-.*-v3'.* e\.g\. "
                                             r"'Foraging-8x8-2p-2f-coop-v3'"):
            call(task_id)
    assert not envs.is_env_name(task_id)


def test_a_task_id_with_a_bad_setting_names_the_argument():
    with pytest.raises(ValueError, match="field_size"):
        envs.make_core("Foraging-2x2-2p-1f-v3")
    with pytest.raises(ValueError, match="sight"):
        envs.make_core("Foraging-0s-8x8-2p-1f-v3")
    core = envs.make_core("Foraging-8x8-2p-2f-coop-v3", max_episode_steps=10, penalty=0.5)  # keywords override
    assert (core.max_steps, core.penalty, core.force_coop) == (10, 0.5, True)


# ------------------------------------------------------------------------------------------------------ the faces
@pytest.mark.parametrize("task_id", ["Foraging-8x8-2p-2f-coop-v3", "Foraging-grid-2s-8x8-3p-2f-v3"])
def test_torchrl_face(task_id):
    env = envs.make_env(task_id, num_envs=8, seed=0)
    check_env_specs(env)
    td = env.rollout(60, break_when_any_done=False)
    assert td["agents", "observation"].shape[:3] == (8, 60, 3 if "3p" in task_id else 2)
    assert td["next", "agents", "reward"].shape == (8, 60, td["agents", "observation"].shape[2], 1)
    assert td["next", "done"].any(), "episodes end within 50 steps and the env resets them"
    assert env.core.max_steps == 50


def test_pettingzoo_face_on_a_task_id():
    name = "Foraging-2s-8x8-3p-3f-coop-v3"
    parallel_api_test(envs.parallel_env(name), num_cycles=60)
    parallel_seed_test(functools.partial(envs.parallel_env, name), num_cycles=60)
    env = envs.parallel_env(name, render_mode="rgb_array")
    obs, _ = env.reset(seed=3)
    assert sorted(obs) == ["agent_0", "agent_1", "agent_2"] and obs["agent_0"].shape == (3 * 3 + 3 * 3,)
    assert env.state().shape == (18,) and env.render().shape == (256, 256, 3)


def test_render_draws_agents_food_and_grid():
    core = LevelBasedForaging(num_envs=2, seed=0, field_size=(5, 7))
    frame = core.render(1, size=140)
    assert frame.shape == (140, 140, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert len(colours) >= 5  # background, grid lines, outside the field, food, two agents
    assert (frame[-5:, :] == 200).all(), "a 5x7 field leaves the bottom of a square frame outside"


# ------------------------------------------------------------------------------------------ the rules, by hand
def lbforaging_from(core: LevelBasedForaging, k: int = 0, **kw) -> ForagingEnv:
    """An lbforaging env holding row ``k`` of ``core`` (same settings, same state)."""
    env = ForagingEnv(players=core.players, min_player_level=core.min_player_level,
                      max_player_level=core.max_player_level, min_food_level=core.min_food_level,
                      max_food_level=core.max_food_level, field_size=core.field_size, max_num_food=core.max_num_food,
                      sight=core.sight, max_episode_steps=core.max_steps, force_coop=core.force_coop,
                      normalize_reward=core.normalize_reward, observe_agent_levels=core.observe_agent_levels,
                      penalty=core.penalty, **kw)
    env.reset(seed=0)
    for p, pos, lv in zip(env.players, core.agent_pos[k], core.agent_level[k]):
        p.position, p.level = tuple(int(v) for v in pos), int(lv)
    env.field[:] = 0
    for (r, c), lv in zip(core.food_pos[k], core.food_level[k]):
        if lv:
            env.field[r, c] = lv
    env._food_spawned, env.current_step = int(core.food_spawned[k]), int(core.t[k])
    env._gen_valid_moves()
    return env


def place(core: LevelBasedForaging, agents, levels, food, k: int = 0) -> None:
    """Row ``k`` := agents at ``agents`` with ``levels``; ``food`` a list of ``(row, col, level)``."""
    core.agent_pos[k], core.agent_level[k] = agents, levels
    core.food_level[k] = 0
    for j, (r, c, lv) in enumerate(food):
        core.food_pos[k, j], core.food_level[k, j] = (r, c), lv
    core.food_spawned[k] = sum(lv for *_, lv in food)
    core.t[k] = 0


def step_both(core: LevelBasedForaging, actions):
    """Step row 0 of ``core`` and lbforaging from the same state; assert they agree; return ours."""
    env = lbforaging_from(core)
    obs, rew, done, _, _ = env.step(list(actions))
    out = core.step({"agents": np.array([actions])})
    np.testing.assert_array_equal(core.agent_pos[0], [p.position for p in env.players])
    np.testing.assert_array_equal(out.rewards["agents"][0], rew)
    np.testing.assert_array_equal(out.obs["agents"][0], np.stack(obs))
    assert bool(out.terminated[0] or out.truncated[0]) == done
    return out


def test_a_move_into_a_cell_another_agent_keeps_fails_but_a_chain_can_stack_two_agents():
    core = LevelBasedForaging(players=3, field_size=5, max_num_food=1)
    place(core, [(0, 0), (0, 1), (1, 0)], [1, 1, 1], [(3, 3, 1)])
    step_both(core, [EAST, NONE, NORTH])  # 0 -> (0, 1) where 1 stays: fails; 2 -> (0, 0), which 0 keeps
    assert core.agent_pos[0].tolist() == [[0, 0], [0, 1], [0, 0]]


def test_two_agents_moving_into_one_cell_both_stay_and_neighbours_swap():
    core = LevelBasedForaging(players=4, field_size=6, max_num_food=1)
    place(core, [(0, 0), (0, 2), (3, 0), (3, 1)], [1, 1, 1, 1], [(4, 4, 1)])
    step_both(core, [EAST, WEST, EAST, WEST])
    assert core.agent_pos[0].tolist() == [[0, 0], [0, 2], [3, 1], [3, 0]]


def test_moves_off_the_field_or_onto_food_and_load_without_food_become_none():
    core = LevelBasedForaging(players=2, field_size=5, max_num_food=1)
    place(core, [(0, 0), (2, 1)], [1, 1], [(2, 2, 2)])
    step_both(core, [NORTH, EAST])
    assert core.agent_pos[0].tolist() == [[0, 0], [2, 1]]
    out = step_both(core, [LOAD, LOAD])  # agent 0 has no food beside it; agent 1 fails alone (1 < 2)
    assert out.rewards["agents"][0].tolist() == [0.0, 0.0] and core.food_level[0, 0] == 2


def test_loading_rewards_and_penalties():
    core = LevelBasedForaging(players=4, field_size=8, max_num_food=2, penalty=0.25)
    place(core, [(1, 3), (2, 2), (5, 4), (6, 6)], [1, 2, 1, 2], [(2, 3, 3), (5, 5, 2)])
    out = step_both(core, [LOAD, LOAD, LOAD, NONE])  # 1 + 2 >= 3 eats food 0; agent 2 alone (1 < 2) fails
    np.testing.assert_array_equal(out.rewards["agents"][0], [1 * 3 / (3 * 5), 2 * 3 / (3 * 5), -0.25, 0.0])
    assert core.food_level[0].tolist() == [0, 2] and not out.terminated[0]
    out = step_both(core, [NONE, NONE, LOAD, WEST])  # agent 3 arrives beside food 1 but does not load
    assert out.rewards["agents"][0].tolist() == [0.0, 0.0, -0.25, 0.0]
    out = step_both(core, [NONE, NONE, LOAD, LOAD])
    np.testing.assert_array_equal(out.rewards["agents"][0], [0.0, 0.0, 1 * 2 / (3 * 5), 2 * 2 / (3 * 5)])
    assert out.terminated[0] and not out.truncated[0]
    raw = LevelBasedForaging(players=2, field_size=5, max_num_food=1, normalize_reward=False)
    place(raw, [(1, 2), (2, 1)], [1, 2], [(2, 2, 3)])
    assert step_both(raw, [LOAD, LOAD]).rewards["agents"][0].tolist() == [3.0, 6.0]


def test_eating_the_last_food_on_the_last_step_terminates_else_the_time_limit_truncates():
    core = LevelBasedForaging(num_envs=2, players=2, field_size=5, max_num_food=1, max_episode_steps=1)
    for k in range(2):
        place(core, [(1, 2), (2, 1)], [1, 1], [(2, 2, 2)], k=k)
    out = core.step({"agents": np.array([[LOAD, LOAD], [LOAD, NONE]])})
    assert out.terminated.tolist() == [True, False] and out.truncated.tolist() == [False, True]


def test_partial_sight_near_the_top_left_sees_twice_as_far():
    core = LevelBasedForaging(players=2, field_size=6, max_num_food=1, sight=1)
    place(core, [(0, 0), (2, 2)], [1, 2], [(4, 4, 1)])
    env = lbforaging_from(core)
    obs = core.observe()["agents"][0]
    np.testing.assert_array_equal(obs, np.stack(env.test_make_gym_obs()))
    # agent 0 at the corner sees agent 1 two cells away on both axes; agent 1 does not see agent 0
    assert obs[0].tolist() == [-1, -1, 0, 0, 0, 1, 2, 2, 2]
    assert obs[1].tolist() == [-1, -1, 0, 1, 1, 2, -1, -1, 0]


def test_grid_observation_layers():
    core = LevelBasedForaging(players=2, field_size=5, max_num_food=1, sight=1, grid_observation=True)
    place(core, [(0, 0), (1, 1)], [2, 1], [(2, 2, 3)])
    view = core.observe()["agents"][0].reshape(2, 3, 3, 3)  # [agent, layer, row, col]
    assert view[0, 0].tolist() == [[0, 0, 0], [0, 2, 0], [0, 0, 1]]  # agent levels around agent 0 at the corner
    assert view[0, 2].tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 0]]  # access: off the field and agents are 0
    assert view[1, 1].tolist() == [[0, 0, 0], [0, 0, 0], [0, 0, 3]]  # food level below-right of agent 1
    env = lbforaging_from(core)  # built with the vector layout: lbforaging cannot build its grid space (see the card)
    env._grid_observation = True
    np.testing.assert_array_equal(core.observe()["agents"][0], grid_obs_of(env))


def grid_obs_of(env: ForagingEnv) -> np.ndarray:
    """lbforaging's grid observations of ``env`` (its space check skipped: its grid space cannot be built)."""
    env.observation_space = [type("Any", (), {"contains": staticmethod(lambda obs: True)})()] * len(env.players)
    return np.stack([o.ravel() for o in env._make_gym_obs()])


def test_global_state_is_agent_0s_full_sight_observation():
    core = LevelBasedForaging(num_envs=16, seed=4, players=3, field_size=7, max_num_food=3, sight=1)
    full = LevelBasedForaging(num_envs=16, seed=0, players=3, field_size=7, max_num_food=3)
    full.set_state(core.get_state())
    np.testing.assert_array_equal(core.global_state(), full.observe()["agents"][:, 0])
    assert core.state_dim == core.global_state().shape[1] == 18


def test_mask_invalid_actions_exposes_lbforagings_valid_actions():
    plain = envs.make_env("lbf", num_envs=4, seed=0)
    assert ("agents", "action_mask") not in plain.observation_spec.keys(True) and not plain.core.has_action_masks
    env = envs.make_env("Foraging-5x5-3p-1f-v3", num_envs=4, seed=0, mask_invalid_actions=True)
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)  # TorchRL's rand_action draws among the available actions
    mask, action = td["agents", "action_mask"], td["agents", "action"]
    assert mask.shape == (4, 30, 3, 6) and mask[..., 0].all()
    assert mask.gather(-1, action.unsqueeze(-1)).all(), "a random action outside the mask"
    core = env.core
    place(core, [(0, 0), (2, 1), (4, 4)], [1, 1, 1], [(2, 2, 1)])
    assert core.action_masks()["agents"][0].astype(int).tolist() == [[1, 0, 1, 0, 1, 0], [1, 1, 1, 1, 0, 1],
                                                                    [1, 1, 0, 1, 0, 0]]
    pz = envs.parallel_env("lbf", mask_invalid_actions=True)
    _, infos = pz.reset(seed=0)
    assert infos["agent_0"]["action_mask"].shape == (6,)


@pytest.mark.parametrize("grid", [False, True])
def test_observe_last_action_appends_the_one_hot_of_the_action_taken_and_changes_nothing_else(grid):
    kw = dict(num_envs=6, seed=3, players=3, field_size=6, max_num_food=2, grid_observation=grid, sight=2)
    plain, core = LevelBasedForaging(**kw), LevelBasedForaging(**kw, observe_last_action=True)
    assert core.groups["agents"].obs_dim == plain.groups["agents"].obs_dim + 6
    low, high = core.groups["agents"].obs_bounds()
    assert (low[-6:] == 0).all() and (high[-6:] == 1).all()
    obs, base = core.reset()["agents"], plain.reset()["agents"]
    np.testing.assert_array_equal(obs[..., :-6], base)
    assert (obs[..., -6:] == 0).all()  # nothing taken yet
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.integers(0, 6, (6, 3))  # invalid ones too: the action taken is observed, not its effect
        out, ref = core.step({"agents": a}), plain.step({"agents": a})
        np.testing.assert_array_equal(out.rewards["agents"], ref.rewards["agents"])
        np.testing.assert_array_equal(core.global_state(), plain.global_state())
        obs, base = out.obs["agents"], ref.obs["agents"]
        np.testing.assert_array_equal(obs[..., :-6], base)
        np.testing.assert_array_equal(obs[..., -6:].argmax(-1), a)
        assert (obs[..., -6:].sum(-1) == 1).all()
        done = core.done()
        if done.any():
            reset = core.reset(done)["agents"]
            plain.reset(done)
            assert (reset[done][..., -6:] == 0).all()  # a new episode has no last action
    state = core.get_state()
    assert state["last_action"].shape == (6, 3)
    env = envs.make_env("Foraging-5x5-2p-1f-v3", num_envs=4, seed=0, observe_last_action=True)
    check_env_specs(env)
    parallel_api_test(envs.parallel_env("Foraging-5x5-2p-1f-v3", observe_last_action=True), num_cycles=30)
