"""Scripted baselines and the normalized score."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

import marl_trl
from marl_trl.evaluation.baselines import assign, baseline_returns, make_policy, normalized_score
from marl_trl.evaluation.protocol import episode_returns


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), extra=st.integers(0, 2))
def test_assignment_minimises_total_distance_like_scipy(seed, n, extra):
    rng = np.random.default_rng(seed)
    agents, landmarks = rng.uniform(-1, 1, (5, n, 2)), rng.uniform(-1, 1, (5, n + extra, 2))
    got = assign(agents, landmarks)
    for b in range(5):
        dist = np.linalg.norm(agents[b][:, None] - landmarks[b][None], axis=-1)
        rows, cols = linear_sum_assignment(dist)
        assert len(set(got[b])) == n
        np.testing.assert_allclose(dist[np.arange(n), got[b]].sum(), dist[rows, cols].sum(), atol=1e-12)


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
