"""The plain-TorchRL examples (no ``marl_trl.train``: marl-trl's networks and losses in a hand-written TorchRL loop)
run for a few iterations and learn: the loss on the first collected batch falls as the networks fit it."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_qplex_on_a_torchrl_vmas_env_fits_its_data():
    before, after = load("qplex_vmas").main(iterations=6, num_envs=16, seed=0)
    assert math.isfinite(before) and after < 0.5 * before  # measured 0.0029 -> 0.0008 (seeds 1-2: 0.18x, 0.29x)


def test_mappo_with_tarmac_actors_fits_its_critic():
    result = load("mappo_tarmac").main(iterations=6, num_envs=32, seed=0)
    before, after = result["critic_loss"]
    assert math.isfinite(before) and after < 0.7 * before  # measured 16.9 -> 7.7 (seeds 1-3: 0.47x, 0.45x, 0.58x)
    assert all(math.isfinite(r) for r in result["greedy_return"])


def test_every_example_is_short():
    long = {p.name: n for p in EXAMPLES.glob("*.py") if (n := len(p.read_text().splitlines())) > 90}
    assert not long, long
