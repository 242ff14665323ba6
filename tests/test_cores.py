"""Property tests on the numpy cores (no torch): batching, seeding, partial resets, reward formulas, bounds."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ENV_CONFIGS, config_id
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_trl import envs


def row(actions, i):
    return {g: a[i: i + 1] for g, a in actions.items()}


def assert_outputs_equal(a, b, msg=""):
    for g in a.obs:
        np.testing.assert_array_equal(a.obs[g], b.obs[g], err_msg=f"obs {g} {msg}")
        np.testing.assert_array_equal(a.rewards[g], b.rewards[g], err_msg=f"reward {g} {msg}")
    np.testing.assert_array_equal(a.terminated, b.terminated, err_msg=msg)
    np.testing.assert_array_equal(a.truncated, b.truncated, err_msg=msg)


def slice_state(state, i):
    return {k: v[i: i + 1] for k, v in state.items()}


@pytest.mark.parametrize("cfg", ENV_CONFIGS, ids=[config_id(c) for c in ENV_CONFIGS])
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), batch=st.integers(1, 6))
def test_batch_of_B_equals_B_single_envs(cfg, seed, batch):
    name, kw = cfg
    big = envs.make_core(name, num_envs=batch, seed=seed, **kw)
    singles = [envs.make_core(name, num_envs=1, seed=0, **kw) for _ in range(batch)]
    state = big.get_state()
    for i, s in enumerate(singles):
        s.set_state(slice_state(state, i))
    rng = np.random.default_rng(seed)
    for t in range(big.max_steps):
        acts = big.random_actions(rng)
        out = big.step(acts)
        for i, s in enumerate(singles):
            one = s.step(row(acts, i))
            sliced = type(out)({g: o[i: i + 1] for g, o in out.obs.items()},
                               {g: r[i: i + 1] for g, r in out.rewards.items()},
                               out.terminated[i: i + 1], out.truncated[i: i + 1])
            assert_outputs_equal(sliced, one, f"row {i} step {t}")
        np.testing.assert_array_equal(big.global_state()[0], singles[0].global_state()[0])


@pytest.mark.parametrize("cfg", ENV_CONFIGS, ids=[config_id(c) for c in ENV_CONFIGS])
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_trajectory_and_rows_differ(cfg, seed):
    name, kw = cfg
    a, b = (envs.make_core(name, num_envs=4, seed=seed, **kw) for _ in range(2))
    ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(a.max_steps):
        assert_outputs_equal(a.step(a.random_actions(ra)), b.step(b.random_actions(rb)))
    if name in ("navigation", "simple_spread", "simple_tag"):
        obs = envs.make_core(name, num_envs=4, seed=seed, **kw).observe()
        first = next(iter(obs.values()))
        assert not np.allclose(first[0], first[1]), "batch rows must start from different states"


@pytest.mark.parametrize("cfg", ENV_CONFIGS, ids=[config_id(c) for c in ENV_CONFIGS])
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), mask=st.lists(st.booleans(), min_size=5, max_size=5))
def test_partial_reset_touches_only_masked_rows(cfg, seed, mask):
    name, kw = cfg
    core = envs.make_core(name, num_envs=5, seed=seed, **kw)
    rng = np.random.default_rng(seed)
    for _ in range(min(3, core.max_steps)):
        core.step(core.random_actions(rng))
    before = core.get_state()
    mask = np.array(mask)
    core.reset(mask)
    after = core.get_state()
    for k in before:
        np.testing.assert_array_equal(before[k][~mask], after[k][~mask], err_msg=f"{k} changed in an unmasked row")
    assert (after["t"][mask] == 0).all() and not after["terminated"][mask].any()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), m=st.integers(1, 5), cont=st.booleans())
def test_navigation_reward_formula_and_world_bounds(seed, n, m, cont):
    core = envs.make_core("navigation", num_envs=3, seed=seed, n_agents=n, n_landmarks=m, continuous_actions=cont,
                          world_size=0.3)
    rng = np.random.default_rng(seed)
    for _ in range(core.max_steps):
        acts = core.random_actions(rng)
        prev = core.agent_pos.copy()
        out = core.step(acts)
        assert (np.abs(core.agent_pos) <= 0.3 + 1e-12).all()
        step = np.abs(core.agent_pos - prev)
        assert (step <= core.max_speed + 1e-12).all()
        dist = np.linalg.norm(core.landmark_pos[:, :, None] - core.agent_pos[:, None], axis=-1)
        expected = -dist.min(axis=2).sum(axis=1)
        np.testing.assert_allclose(out.rewards["agents"], np.repeat(expected[:, None], n, 1), rtol=0, atol=1e-12)


def test_navigation_observation_layout():
    core = envs.make_core("navigation", num_envs=2, seed=3, observe_agents=True)
    obs = core.observe()["agents"]
    for i in range(3):
        np.testing.assert_array_equal(obs[:, i, :2], core.agent_pos[:, i])
        np.testing.assert_allclose(obs[:, i, 2:8].reshape(2, 3, 2), core.landmark_pos - core.agent_pos[:, i:i + 1])
        others = [j for j in range(3) if j != i]
        rel = core.agent_pos[:, others] - core.agent_pos[:, i:i + 1]
        np.testing.assert_allclose(obs[:, i, 8:].reshape(2, 2, 2), rel)
    np.testing.assert_array_equal(core.global_state(), np.concatenate([core.agent_pos.reshape(2, -1),
                                                                       core.landmark_pos.reshape(2, -1)], 1))


def test_navigation_discrete_moves():
    core = envs.make_core("navigation", num_envs=1, seed=0, world_size=5.0)
    start = core.agent_pos.copy()
    core.step({"agents": np.array([[1, 2, 3]])})
    np.testing.assert_allclose(core.agent_pos - start, [[[0, 0.1], [0, -0.1], [-0.1, 0]]], atol=1e-12)
    core.step({"agents": np.array([[4, 0, 0]])})
    np.testing.assert_allclose(core.agent_pos[0, 0] - start[0, 0], [0.1, 0.1], atol=1e-12)


def test_continuous_actions_are_clipped_to_bounds():
    core = envs.make_core("navigation", num_envs=1, seed=0, continuous_actions=True, world_size=5.0)
    start = core.agent_pos.copy()
    core.step({"agents": np.array([[[10.0, -10.0], [0.05, 0.0], [0.0, 0.0]]])})
    np.testing.assert_allclose(core.agent_pos - start, [[[0.1, -0.1], [0.05, 0.0], [0.0, 0.0]]], atol=1e-12)


@pytest.mark.parametrize("preset,table", [
    ("climbing", [[11, -30, 0], [-30, 7, 6], [0, 0, 5]]),
    ("penalty", [[10, 0, -100], [0, 2, 0], [-100, 0, 10]]),
    ("qtran", [[8, -12, -12], [-12, 0, 0], [-12, 0, 0]]),
    ("coordination", [[10, 0], [0, 8]]),
])
def test_matrix_presets_pay_the_table_row_agent0(preset, table):
    n = len(table)
    a0, a1 = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    core = envs.make_core("matrix", num_envs=n * n, preset=preset)
    out = core.step({"agents": np.stack([a0.ravel(), a1.ravel()], 1)})
    np.testing.assert_array_equal(out.rewards["agents"][:, 0], np.asarray(table, float).ravel())
    np.testing.assert_array_equal(out.rewards["agents"][:, 0], out.rewards["agents"][:, 1])
    assert out.terminated.all()


def test_penalty_k_and_prisoners_dilemma_general_sum():
    core = envs.make_core("matrix", num_envs=2, preset="penalty", k=-7)
    assert core.step({"agents": np.array([[0, 2], [2, 0]])}).rewards["agents"][:, 0].tolist() == [-7, -7]
    pd = envs.make_core("matrix", num_envs=4, preset="prisoners_dilemma")
    r = pd.step({"agents": np.array([[0, 0], [0, 1], [1, 0], [1, 1]])}).rewards["agents"]
    assert r.tolist() == [[3, 3], [0, 5], [5, 0], [1, 1]]


def test_two_step_game_payoffs():
    core = envs.make_core("two_step", num_envs=8)
    a = np.array([[i >> 2 & 1, 0] for i in range(8)])
    out1 = core.step({"agents": a})
    assert (out1.rewards["agents"] == 0).all() and not out1.terminated.any()
    np.testing.assert_array_equal(core.global_state()[:, 1:], np.eye(2)[a[:, 0]])
    second = np.array([[i >> 1 & 1, i & 1] for i in range(8)])
    out2 = core.step({"agents": second})
    expected = [7, 7, 7, 7, 0, 1, 1, 8]
    assert out2.rewards["agents"][:, 0].tolist() == expected and out2.terminated.all()
