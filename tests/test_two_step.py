"""The QMIX paper's two-step game (Rashid et al. 2018, Table 2), reproduced with our builders.

Trained offline on uniformly random data, greedy QMIX plays the optimum (agent 0 goes to state 2B, both then pick
action 1: return 8), while VDN's additive ``Q_1 + Q_2`` cannot represent 2B's payoff ``[[0, 1], [1, 8]]`` (its best
additive fit peaks at 6.5 < 7) and settles for 2A (return 7).

Recipe: 1,000 uniformly random episodes (the exploration policy at epsilon 1), a shared 64-unit agent network with a
one-hot agent id, ``QMixer(mixing_embed_dim=8)``, TD(0) with gamma 0.99, RMSprop, hard target updates. The notes'
recipe (batch 64, lr 5e-4, target copy every 100 updates, 3,000 updates) gives the same result but takes ~15 s a run
on 2 CPU cores, where each update costs ~5 ms of TorchRL loss machinery whatever the batch; larger batches (256) and a
larger step (lr 3e-3, target copy every 25 updates) reach it in 200 updates (~1 s a run). Measured: 30 of 30 seeds
for QMIX at 150 and at 200 updates, 28 of 30 at 100.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from marl_trl import envs
from marl_trl.algorithms import build, config_fields
from marl_trl.trainer.offline import fit_offline, uniform_data

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from matrix_games import EPISODES, RECIPE  # noqa: E402  # the recipe the benchmark runs, one copy

UPDATES = 200
SEEDS = range(10)


def two_step_greedy_return(name: str, seed: int, updates: int = UPDATES) -> float:
    """Train ``name`` offline on uniform two-step data, then return its greedy episode return."""
    torch.manual_seed(seed)
    env = envs.make_env("two_step", num_envs=EPISODES, seed=seed)
    parts = build(name, env, **{k: v for k, v in RECIPE.items() if k in config_fields(name)})
    fit_offline(parts, uniform_data(parts, env, steps=2), updates)  # 2 steps per episode
    with torch.no_grad():
        episode = envs.make_env("two_step", num_envs=1, seed=seed).rollout(2, parts.policy)
    return episode["next", "agents", "reward"][0, :, 0, 0].sum().item()  # agent 0's (= the team's) return


@pytest.mark.slow
@pytest.mark.parametrize("name,expected", [("qmix", 8.0), ("vdn", 7.0)])
def test_two_step_greedy_return_matches_the_paper(name, expected):
    returns = [two_step_greedy_return(name, seed) for seed in SEEDS]
    print(f"two-step {name}: greedy returns per seed {returns}")
    hits = sum(r == expected for r in returns)
    assert hits >= 9, f"{name} should earn {expected} in >= 9 of 10 seeds; got {returns}"
