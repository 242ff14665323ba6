"""The PettingZoo face (PettingZoo's own API and seed tests) and TorchRL's PettingZooWrapper route."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from conftest import ENV_CONFIGS, PARTICLE_ENVS, config_id
from pettingzoo.test import parallel_api_test, parallel_seed_test
from torchrl.envs.utils import check_env_specs

import marl_trl
from marl_trl import envs


@pytest.mark.parametrize("cfg", ENV_CONFIGS, ids=[config_id(c) for c in ENV_CONFIGS])
def test_pettingzoo_api_and_seed_tests(cfg):
    name, kw = cfg
    parallel_api_test(envs.parallel_env(name, **kw), num_cycles=60)
    parallel_seed_test(functools.partial(envs.parallel_env, name, **kw), num_cycles=60)


@pytest.mark.parametrize("name", PARTICLE_ENVS)
def test_pettingzoo_rgb_array_render(name):
    env = envs.parallel_env(name, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8


def test_pettingzoo_state_matches_core_and_episode_end():
    env = envs.parallel_env("navigation", max_steps=3)
    env.reset(seed=1)
    np.testing.assert_array_equal(env.state(), env.core.global_state()[0].astype(np.float32))
    for _ in range(3):
        _, _, term, trunc, _ = env.step({a: 1 for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({})


def test_pettingzoo_step_rejects_missing_agents():
    env = envs.parallel_env("simple_tag")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing actions"):
        env.step({"agent_0": 0})


def test_our_pettingzoo_env_through_torchrl_wrapper_equals_make_env():
    pz = marl_trl.wrap_pettingzoo(envs.parallel_env("navigation"))
    assert pz.group_map == {"agents": ["agent_0", "agent_1", "agent_2"]}
    check_env_specs(pz)


def test_wrap_pettingzoo_mpe2_simple_spread_layout():
    simple_spread = marl_trl.mpe2_module("simple_spread")
    env = marl_trl.wrap_pettingzoo(simple_spread.parallel_env(N=3, max_cycles=25))
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    ours = marl_trl.make_env("simple_spread", num_envs=1).rollout(2)
    assert td["state"].shape[-1] == ours["state"].shape[-1] == 54
    assert td["agents", "observation"].shape[-2:] == ours["agents", "observation"].shape[-2:] == (3, 18)
    assert td["next", "agents", "reward"].shape[-2:] == (3, 1)
    assert td["next", "truncated"].sum() == 1 and td["next", "done"][24].all()
    assert td["agents", "action"].dtype == torch.int64


def test_wrap_pettingzoo_groups_simple_tag_by_plural_prefix():
    simple_tag = marl_trl.mpe2_module("simple_tag")
    env = marl_trl.wrap_pettingzoo(simple_tag.parallel_env())
    assert sorted(env.group_map) == ["adversaries", "agents"]
    assert sorted(env.group_map) == sorted(marl_trl.make_env("simple_tag").group_map)
