"""``benchmarks/greedy_stalls.py`` replays a run's policy on the held-out Level-Based Foraging episodes: its greedy
team return is the one the held-out protocol reports for the same policy and episodes, a sampled row comes only for
a stochastic actor, and a policy that never acts is seen stalling on every step."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import greedy_stalls  # noqa: E402

import marl_trl  # noqa: E402

TASK = "Foraging-5x5-2p-1f-v3"


@pytest.mark.parametrize("algorithm", ["vdn", "mappo"])
def test_the_greedy_return_is_the_heldout_protocols_and_shares_add_up(tmp_path, algorithm):
    result = marl_trl.train(algorithm, env=TASK, seed=0, total_frames=640, num_envs=8, frames_per_batch=320,
                            log_dir=tmp_path / "run", progress=False, logger=None, heldout_episodes=64)
    rows = greedy_stalls.stalls(tmp_path / "run", episodes=64)
    assert [r["mode"] for r in rows] == (["deterministic", "random"] if algorithm == "mappo" else ["deterministic"])
    assert rows[0]["return"] == pytest.approx(result.heldout["mean"] * 2, abs=1e-5)  # agent mean -> team sum
    for r in rows:
        assert sum(r[f"share_{a}"] for a in greedy_stalls.ACTIONS) == pytest.approx(1.0)
        assert 0.0 <= r["stalled"] <= 1.0


def test_a_run_on_another_env_is_refused(tmp_path):
    marl_trl.train("vdn", env="navigation", seed=0, total_frames=320, num_envs=4, frames_per_batch=320,
                   log_dir=tmp_path / "nav", progress=False, logger=None, heldout_episodes=4)
    with pytest.raises(ValueError, match="Level-Based Foraging"):
        greedy_stalls.stalls(tmp_path / "nav", episodes=4)


def test_a_policy_that_only_waits_stalls_on_every_step():
    env = marl_trl.make_env(TASK, num_envs=16, seed=3)
    none = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.long), [("agents", "observation")],
                            [("agents", "action")])
    out = greedy_stalls.play(env, none, "deterministic", episodes=16, seed=3)
    assert out["stalled"] == 1.0 and out["share_none"] == 1.0 and out["return"] == 0.0
    assert out["stay_none"] == 1.0 and out["stay_wait_load"] == out["stay_idle_load"] == out["stay_blocked"] == 0.0


def test_idle_kinds_of_one_step():
    # one food at (1, 1) level 2; agent 0 at (1, 2) beside it, agent 1 at (0, 0) beside none, agent 2 at (2, 2)
    state = torch.tensor([[1.0, 1, 2, 1, 2, 1, 0, 0, 1, 2, 2, 1]])
    after = state.clone()
    after[0, 9:11] = torch.tensor([2.0, 3])  # agent 2 moved east: it did not stay
    action = torch.tensor([[5, 5, 4]])  # agent 0 waits at the food, agent 1 loads nothing, agent 2 moves
    counts = greedy_stalls.idle_counts(state, after, action, food=1, live=torch.tensor([True]))
    assert counts.tolist() == [1.0, 1.0, 0.0, 0.0]
    blocked = greedy_stalls.idle_counts(state, state, torch.tensor([[0, 1, 4]]), food=1, live=torch.tensor([True]))
    assert blocked.tolist() == [0.0, 0.0, 2.0, 1.0]  # agents 1 and 2 moved nowhere, agent 0 did NONE
