"""Shared fixtures: the registry's env configurations, tiny and fast."""

from __future__ import annotations

import importlib.util
import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)

#: the test extra of pyproject.toml: the suite needs all of it, so a missing package fails the run (never a skip).
TEST_EXTRA = ("hypothesis", "importlinter", "mpe2", "pytest_timeout", "tensorboard")


def pytest_configure(config):
    missing = [m for m in TEST_EXTRA if importlib.util.find_spec(m) is None]
    if missing:
        raise pytest.UsageError(f"the test suite needs the test extra, but {missing} is not installed; install it with "
                                f"`pip install -c requirements.lock -e '.[test]'` (what `make test` does).")

#: (name, kwargs) covering every registered env and both action types where an env has them.
ENV_CONFIGS = [
    ("navigation", {}),
    ("navigation", {"continuous_actions": True}),
    ("navigation", {"observe_agents": True, "n_agents": 2, "n_landmarks": 4}),
    ("simple_spread", {}),
    ("simple_spread", {"continuous_actions": True}),
    ("simple_tag", {}),
    ("simple_tag", {"continuous_actions": True}),
    ("simple_spread", {"N": 4, "num_agent_neighbors": 2, "radius": 0.8, "knn_mode": "masked",
                       "terminate_on_success": True}),
    ("simple_tag", {"num_good": 2, "num_agent_neighbors": 2, "num_landmark_neighbors": 1, "curriculum": True}),
    ("two_step", {}),
    ("matrix", {"preset": "climbing"}),
    ("matrix", {"preset": "prisoners_dilemma"}),
]
PARTICLE_ENVS = ["navigation", "simple_spread", "simple_tag"]


def config_id(cfg) -> str:
    name, kw = cfg
    return name + "".join(f"-{k}={v}" for k, v in kw.items())


@pytest.fixture(params=ENV_CONFIGS, ids=[config_id(c) for c in ENV_CONFIGS])
def env_config(request):
    return request.param
