"""The docs' extending examples (docs/extending.md includes them whole) run and do what they say."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

import marl_trl

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(autouse=True)
def _registries_restored():
    """What an example registers (an env, an algorithm) is gone after its test: other tests list the registries."""
    from marl_trl.envs import REGISTRY

    from marl_trl.algorithms import ALGORITHMS

    envs, algorithms = dict(REGISTRY), dict(ALGORITHMS)
    yield
    REGISTRY.clear(), REGISTRY.update(envs)
    ALGORITHMS.clear(), ALGORITHMS.update(algorithms)


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # the env registry imports a core by module name
    spec.loader.exec_module(module)
    return module


def test_a_new_env_registers_and_vdn_learns_to_meet():
    out = load("extend_env").main(seed=0)
    assert out["trained"] == pytest.approx(0.95, abs=1e-5)  # the fastest meeting: one -0.05 step, then +1
    assert out["random"] < 0.5
    assert "meet" in marl_trl.list_envs()


def test_a_new_algorithm_registers_and_trains_through_train():
    out = load("extend_algorithm").main(seed=0)
    assert out["mixer"] == "SumPlusStateValue" and "vdns" in marl_trl.list_algorithms()
    assert out["return"] >= 7.0  # VDN's greedy two-step return; uniform random actions average well below
    assert "bias_hidden" in marl_trl.describe("vdns")
