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


def test_a_policy_that_only_waits_stalls_on_every_step():
    env = marl_trl.make_env(TASK, num_envs=16, seed=3)
    none = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.long), [("agents", "observation")],
                            [("agents", "action")])
    out = greedy_stalls.play(env, none, "deterministic", episodes=16, seed=3)
    assert out["stalled"] == 1.0 and out["share_none"] == 1.0 and out["return"] == 0.0
