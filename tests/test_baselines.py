"""Scripted baselines and the normalized score."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from marl_trl.envs.core import navigation, simple_spread
from marl_trl.envs.core.navigation import assign_landmarks
from scipy.optimize import linear_sum_assignment

import marl_trl
from marl_trl.evaluation.baselines import baseline_returns, make_policy, normalized_score
from marl_trl.evaluation.protocol import episode_returns


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), extra=st.integers(0, 2))
def test_assignment_minimises_total_distance_like_scipy(seed, n, extra):
    rng = np.random.default_rng(seed)
    agents, landmarks = rng.uniform(-1, 1, (5, n, 2)), rng.uniform(-1, 1, (5, n + extra, 2))
    got = assign_landmarks(agents, landmarks)
    for b in range(5):
        dist = np.linalg.norm(agents[b][:, None] - landmarks[b][None], axis=-1)
        rows, cols = linear_sum_assignment(dist)
        assert len(set(got[b])) == n
        np.testing.assert_allclose(dist[np.arange(n), got[b]].sum(), dist[rows, cols].sum(), atol=1e-12)


@pytest.mark.parametrize("cont", [False, True])
def test_navigation_oracle_and_convention_actions_on_a_small_batch(cont):
    core = navigation.Navigation(num_envs=2, seed=0, n_agents=2, n_landmarks=2, continuous_actions=cont)
    core.agent_pos = np.array([[[0.0, 0.0], [1.0, 1.0]], [[-1.0, 0.0], [0.5, 0.5]]])
    core.landmark_pos = np.array([[[1.0, 1.07], [0.0, -0.5]], [[0.5, 0.5], [-1.0, 0.03]]])
    got = core.oracle_actions()  # both rows: agent 0 takes landmark 1, agent 1 landmark 0
    np.testing.assert_array_equal(got, navigation.oracle_actions(core.global_state()[None], n_agents=2,
                                                                 n_landmarks=2, continuous_actions=cont)[0])
    conv = core.convention_actions()  # agent i heads for landmark i, the farther one here
    if cont:  # the displacement to the landmark, clipped to max_speed
        assert got.dtype == conv.dtype == np.float32
        np.testing.assert_allclose(got, [[[0.0, -0.1], [0.0, 0.07]], [[0.0, 0.03], [0.0, 0.0]]], atol=1e-7)
        np.testing.assert_allclose(conv, [[[0.1, 0.1], [-0.1, -0.1]]] * 2, atol=1e-7)
    else:  # 0 stay, 1 up, 2 down, 3 left, 4 right; a landmark 0.03 away is best stayed on
        np.testing.assert_array_equal(got, [[2, 1], [0, 0]])
        np.testing.assert_array_equal(conv, [[1, 2], [4, 3]])


@pytest.mark.parametrize("cont", [False, True])
def test_simple_spread_oracle_actions_on_a_small_batch(cont):
    core = simple_spread.SimpleSpread(num_envs=3, seed=0, N=2, continuous_actions=cont)
    core.pos[...] = [[[0.0, 0.0], [0.5, 0.5], [0.8, 0.0], [0.5, 0.9]]] * 3  # agents, then landmarks
    core.vel[...] = [[[0.0, 0.0], [0.0, 0.0]], [[3.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]]
    got = core.oracle_actions()  # every row: agent 0 takes landmark 0 (+x of it), agent 1 landmark 1 (+y)
    np.testing.assert_array_equal(got, simple_spread.oracle_actions(core.global_state(), n_agents=2,
                                                                    continuous_actions=cont))
    if cont:  # mpe2's 5-vector (unused, -x, +x, -y, +y)
        assert got.shape == (3, 2, 5) and got.dtype == np.float32
        np.testing.assert_array_equal(got[0], [[0, 0, 1, 0, 0], [0, 0, 0, 0, 1]])
        np.testing.assert_array_equal(got[1, 0], [0, 1, 0, 0, 0])  # coasting past the landmark: full brake
    else:  # row 1: agent 0 would coast past its landmark, so it brakes (-x); row 2: agent 1 coasts onto its own
        np.testing.assert_array_equal(got, [[2, 4], [1, 4], [2, 0]])
    # a partially observing core's state is still the full world, so its oracle acts the same
    po = simple_spread.SimpleSpread(num_envs=3, seed=0, N=2, continuous_actions=cont, num_landmark_neighbors=1)
    po.set_state(core.get_state())
    np.testing.assert_array_equal(po.oracle_actions(), got)


@pytest.mark.parametrize("kw", [{}, {"continuous_actions": True}])
def test_navigation_oracle_beats_convention_beats_random(kw):
    b = baseline_returns("navigation", **kw)
    env = marl_trl.make_env("navigation", num_envs=500, seed=11, **kw)
    conv = float(episode_returns(env, make_policy("convention", env), 500)["agents"].mean())
    assert b["random"] < conv < b["oracle"]
    if not kw:  # the reference: a fixed convention reaches about 0.70
        assert 0.65 < normalized_score("navigation", conv) < 0.75


@pytest.mark.parametrize("kw", [{}, {"continuous_actions": True}])
def test_simple_spread_oracle_far_above_random(kw):
    b = baseline_returns("simple_spread", **kw)
    assert b["oracle"] > b["random"] + 10


def test_normalized_score_endpoints_and_unsupported_envs():
    b = baseline_returns("navigation")
    assert normalized_score("navigation", b["random"]) == pytest.approx(0.0)
    assert normalized_score("navigation", b["oracle"]) == pytest.approx(1.0)
    assert normalized_score("navigation", b["oracle"], observe_agents=True) == pytest.approx(1.0)
    assert normalized_score("two_step", 8.0) is None
    with pytest.raises(ValueError, match="oracle"):
        make_policy("oracle", marl_trl.make_env("simple_tag"))
    with pytest.raises(ValueError, match="unknown baseline"):
        make_policy("greedy", marl_trl.make_env("navigation"))


def test_random_policy_covers_every_action_and_group():
    env = marl_trl.make_env("simple_tag", num_envs=50, seed=0)
    td = env.rollout(10, make_policy("random", env))
    for g in env.group_map:
        assert set(td[g, "action"].unique().tolist()) == set(range(5))
    cont = marl_trl.make_env("simple_spread", num_envs=50, seed=0, continuous_actions=True)
    a = cont.rollout(3, make_policy("random", cont))["agents", "action"]
    assert a.min() >= 0 and a.max() <= 1 and a.std() > 0.2


def test_oracle_episode_returns_are_reproducible():
    runs = [episode_returns(marl_trl.make_env("simple_spread", num_envs=20, seed=3),
                            make_policy("oracle", marl_trl.make_env("simple_spread")), 20)["agents"] for _ in range(2)]
    np.testing.assert_array_equal(runs[0].numpy(), runs[1].numpy())
