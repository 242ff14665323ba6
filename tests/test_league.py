"""League self-play: Elo fits, PFSP weights, the opponent pool, the payoff report and its checks, and a tiny league
end to end (two generations, exploiters, resume as a whole, bad input)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict.nn import TensorDictModule

import marl_trl
from marl_trl import envs
from marl_trl.algorithms.groups import OpponentPool, make_fixed_policy
from marl_trl.algorithms.registry import group_policy_from_checkpoint
from marl_trl.selfplay.league_play import tag_outcome
from marl_trl.selfplay.payoff import forgetting_checks, payoff_matrix
from marl_trl.selfplay.ratings import ELO_BASE, elo_ratings, pfsp_weights


# ------------------------------------------------------------------------------------------------ ratings
def test_elo_recovers_the_strength_order_of_simulated_matches():
    rng = np.random.default_rng(0)
    true_rows, true_cols = np.array([0.0, 200.0, 400.0]), np.array([100.0, 300.0])
    p = 1 / (1 + 10 ** ((true_cols[None] - true_rows[:, None]) / 400))
    games = np.full(p.shape, 2000.0)
    wins = rng.binomial(2000, p).astype(float)
    rows, cols = elo_ratings(wins, games)
    assert np.all(np.diff(rows) > 0) and cols[1] > cols[0]
    np.testing.assert_allclose(rows - rows[0], true_rows, atol=30)
    np.testing.assert_allclose(cols - rows[0], true_cols, atol=30)
    assert abs(np.concatenate([rows, cols]).mean() - ELO_BASE) < 1e-6


def test_an_unbeaten_player_gets_a_finite_rating_and_bad_input_is_refused():
    rows, cols = elo_ratings(np.array([[10.0, 10.0]]), np.array([[10.0, 10.0]]))
    assert np.isfinite(rows).all() and rows[0] > cols.max()
    with pytest.raises(ValueError, match="0 <= wins <= games"):
        elo_ratings(np.array([[3.0]]), np.array([[2.0]]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_pfsp_weights_are_a_distribution_that_prefers_the_hard_opponents(p):
    w = pfsp_weights(p)
    assert w.sum() == pytest.approx(1.0) and (w > 0).all()
    order = np.argsort(p, kind="stable")
    assert np.all(np.diff(w[order]) <= 1e-12)  # the more often beaten, the less often drawn
    np.testing.assert_allclose(pfsp_weights(p, "uniform"), np.full(len(p), 1 / len(p)))


def test_pfsp_rejects_bad_input():
    with pytest.raises(ValueError, match="pfsp must be one of"):
        pfsp_weights([0.5], "greedy")
    with pytest.raises(ValueError, match="probabilities"):
        pfsp_weights([1.5])
    assert pfsp_weights([float("nan"), 0.5]).tolist() == pytest.approx([0.5, 0.5])


# ------------------------------------------------------------------------------------------------ opponent pool
def _constant(action: int):
    return TensorDictModule(lambda obs: torch.full(obs.shape[:-1], action, dtype=torch.int64),
                            in_keys=[("agents", "observation")], out_keys=[("agents", "action")])


def test_each_row_is_played_by_its_assigned_policy():
    env = envs.make_env("simple_tag", num_envs=64, seed=0)
    pool = OpponentPool([_constant(1), _constant(3)], "agents", weights=[0.25, 0.75], rows=64, seed=3)
    action = pool(env.reset())["agents", "action"][:, 0]
    assert torch.equal(action, torch.where(pool.assignment == 0, 1, 3))
    assert 0.1 < (pool.assignment == 0).float().mean() < 0.4
    assert (OpponentPool([_constant(1), _constant(3)], "agents", [1.0, 0.0], rows=8).assignment == 0).all()
    td = env.reset()[:5]  # fewer rows than assigned (an eval env): rows map onto the assignment in order
    assert torch.equal(pool(td)["agents", "action"][:, 0], torch.where(pool.assignment[:5] == 0, 1, 3))


def test_opponent_pool_rejects_bad_policies_and_weights():
    env = envs.make_env("simple_tag", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="at least one policy"):
        OpponentPool([], "agents")
    with pytest.raises(ValueError, match="writing \\('agents', 'action'\\)"):
        OpponentPool([make_fixed_policy(env, "adversaries")], "agents")
    with pytest.raises(ValueError, match="non-negative"):
        OpponentPool([_constant(0)], "agents", weights=[-1.0])


# ------------------------------------------------------------------------------------------------ report
def _state(values: dict) -> dict:
    """A league state with the given (row, col) -> catches, mains g0..g1 and random entries."""
    entries = {}
    for g in ("adversaries", "agents"):
        entries[f"{g}-random"] = {"group": g, "role": "random", "generation": -1, "checkpoint": None}
        for k in range(2):
            entries[f"{g}-main-g{k}"] = {"group": g, "role": "main", "generation": k, "checkpoint": "x"}
    payoff = [{"row": r, "col": c, "episodes": 10, "wins": 5.0, "returns": {"adversaries": 10 * v, "agents": -v}}
              for (r, c), v in values.items()]
    return {"entries": entries, "payoff": payoff, "ratings_history": [{n: 1000.0 for n in entries}],
            "args": {"groups": ["adversaries", "agents"], "env": "simple_tag", "eval_episodes": 10, "eval_seed": 1}}


def test_forgetting_checks_read_the_payoff():
    names_r = ["adversaries-random", "adversaries-main-g0", "adversaries-main-g1"]
    names_c = ["agents-random", "agents-main-g0", "agents-main-g1"]
    good = {(r, c): 1.0 for r in names_r for c in names_c}
    good[("adversaries-main-g1", "agents-random")] = 3.0  # final adversaries beat everything the first did
    good[("adversaries-main-g1", "agents-main-g0")] = 2.0
    for r in names_r:
        good[(r, "agents-main-g0")] = 2.0 if r != "adversaries-main-g1" else 2.5
        good[(r, "agents-main-g1")] = 0.5  # the final prey is caught less by everyone
    checks = forgetting_checks(_state(good))
    assert checks["final_main_keeps_up"] and checks["final_prey_improves"] and checks["final_vs_final"] == 0.5
    rows, cols, m = payoff_matrix(_state(good))
    assert rows == names_r and cols == names_c and m[2, 0] == 3.0
    worse = dict(good)
    worse[("adversaries-main-g1", "agents-random")] = 0.5  # forgot how to catch random prey
    assert not forgetting_checks(_state(worse))["final_main_keeps_up"]


# ------------------------------------------------------------------------------------------------ end to end
TINY = {"frames_per_batch": 200, "minibatch_size": 100, "num_epochs": 1, "hidden_sizes": (16, 16)}


def test_a_tiny_league_trains_rates_reports_and_resumes_as_a_whole(tmp_path, capsys):
    """Two generations from the command line, a third through the Python API (resume)."""
    from marl_trl.cli import main

    kw = dict(generations=2, frames_per_generation=400, exploiter_frames=200, eval_episodes=8, num_envs=8,
              log_dir=tmp_path, overrides=TINY)
    code = main(["league", "--generations", "2", "--frames-per-generation", "400", "--exploiter-frames", "200",
                 "--eval-episodes", "8", "--num-envs", "8", "--log-dir", str(tmp_path)]
                + [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")])
    printed = capsys.readouterr().out
    assert code == 0 and "| adversaries-main-g1 (" in printed and '"final_prey_improves"' in printed
    out = marl_trl.selfplay.league_play.LeagueResult(**json.loads((tmp_path / "league.json").read_text()))
    assert sorted(out.entries) == sorted(
        [f"{g}-{r}" for g in ("adversaries", "agents") for r in ("random", "main-g0", "main-g1", "exploiter-g1")])
    assert len(out.payoff) == 16 and len(out.ratings_history) == 3  # 4 x 4 match-ups; random, g0, g1
    assert all(r["episodes"] == 8 and 0 <= r["wins"] <= 8 for r in out.payoff)
    for f in ("league.json", "payoff.md", "payoff.png", "ratings.png", "pool/agents-exploiter-g1.pt"):
        assert (tmp_path / f).is_file(), f
    assert out.args["overrides"]["hidden_sizes"] == [16, 16]
    # the main's run was resumed, not restarted: its checkpoint holds both generations' frames
    main = torch.load(tmp_path / "runs" / "adversaries-main" / "checkpoint.pt", weights_only=True)
    assert main["frames"] == 800
    # a checkpoint whose other group was a pool (a policy object) still yields its own group's policy
    env = envs.make_env("simple_tag", num_envs=2, seed=0)
    module = group_policy_from_checkpoint(tmp_path / "pool" / "agents-main-g1.pt", env, "agents")
    assert module(env.reset())["agents", "action"].shape == (2, 1)
    with pytest.raises(ValueError, match="held to a policy object"):
        group_policy_from_checkpoint(tmp_path / "pool" / "agents-main-g1.pt", env, "adversaries")

    before = json.loads((tmp_path / "league.json").read_text())
    more = marl_trl.league(**{**kw, "generations": 3}, resume=True)
    assert "adversaries-main-g2" in more.entries and len(more.ratings_history) == 4
    assert set(more.checks) >= {"final_main_keeps_up", "final_prey_improves", "final_vs_final"}
    assert more.payoff[:16] == before["payoff"]  # earlier matches are kept, not replayed
    with pytest.raises(ValueError, match="other arguments"):
        marl_trl.league(**{**kw, "frames_per_generation": 800}, resume=True)


@pytest.mark.parametrize("kwargs, match", [
    ({"env": "navigation"}, "two agent groups"),
    ({"learners": {"adversaries": "qmix", "agents": "mappo"}}, "actor-critic"),
    ({"learners": {"adversaries": "mappo"}}, "one learner per group"),
    ({"pfsp": "greedy"}, "pfsp must be one of"),
    ({"generations": 0}, "generations"),
])
def test_league_refuses_bad_input_before_training(kwargs, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        marl_trl.league(log_dir=tmp_path, **kwargs)
    assert not (tmp_path / "league.json").exists()


def test_tag_outcome_counts_an_episode_with_a_catch_as_won():
    r = {"adversaries": torch.tensor([0.0, 10.0, 35.0]), "agents": torch.zeros(3)}
    assert tag_outcome(r).tolist() == [0.0, 1.0, 1.0]

