"""MASAC and ISAC: the critics each reads, the entropy targets, the discrete actor loss by hand on multi-agent
shapes, other groups' next actions for the TD target, bad fields, and training end-to-end (checkpoint and resume)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict.nn import TensorDictModule

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.objectives import JointDiscreteSACLoss, JointSACLoss
from marl_trl.trainer.training import TIMING_KEYS


def _batch(parts, env, steps=3):
    with torch.no_grad():
        return parts.process_batch(env.rollout(steps, parts.exploration_policy, break_when_any_done=False))


@pytest.mark.parametrize("name, continuous, in_keys, out_key", [
    ("masac", True, ["state", ("agents", "action")], ("agents", "state_action_value")),
    ("isac", True, [("agents", "observation"), ("agents", "action")], ("agents", "state_action_value")),
    ("masac", False, ["state"], ("agents", "action_value")),
    ("isac", False, [("agents", "observation")], ("agents", "action_value")),
])
def test_critics_read_state_or_observation_and_the_entropy_target_is_per_agent(name, continuous, in_keys, out_key):
    env = envs.make_env("navigation", num_envs=4, seed=0, continuous_actions=continuous)
    parts = build(name, env, hidden_sizes=(8,), discrete_target_entropy_weight=0.5)
    loss = parts.loss["agents"]
    assert loss.qvalue_network.in_keys == in_keys and loss.qvalue_network.out_keys == [out_key]
    want = -2.0 if continuous else 0.5 * math.log(5)  # 2-d continuous force, or 5 discrete actions, per agent
    assert float(loss.target_entropy) == pytest.approx(want)
    out = loss(_batch(parts, env).reshape(-1))
    assert all(torch.isfinite(out[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    assert out["loss_actor"].shape == ()


def test_a_given_target_entropy_replaces_the_continuous_heuristic():
    env = envs.make_env("navigation", num_envs=4, seed=0, continuous_actions=True)
    assert float(build("isac", env, hidden_sizes=(8,), target_entropy=-5.0).loss["agents"].target_entropy) == -5.0


def test_discrete_actor_loss_is_the_expected_soft_value_over_every_agent():
    """``E_i Σ_a π_i(a) (α log π_i(a) − min_k Q_k,i(s, a))`` over a batch with several batch dims and 3 agents."""
    torch.manual_seed(0)
    env = envs.make_env("navigation", num_envs=4, seed=0)
    parts = build("masac", env, hidden_sizes=(8,), alpha_init=0.3)
    loss = parts.loss["agents"]
    batch = _batch(parts, env)  # [4, 3]
    out = loss(batch.clone())
    with torch.no_grad():
        logits = loss.actor_network(batch.clone())["agents", "logits"]
        probs = torch.softmax(logits, -1)
        qs = []
        for k in range(loss.num_qvalue_nets):
            with loss.qvalue_network_params[k].to_module(loss.qvalue_network):
                qs.append(loss.qvalue_network(batch.clone())["agents", "action_value"])
        min_q = torch.stack(qs).min(0).values  # [4, 3, n_agents, A]
        want = (probs * (0.3 * torch.log_softmax(logits, -1) - min_q)).sum(-1).mean()
    torch.testing.assert_close(out["loss_actor"], want, rtol=1e-5, atol=1e-6)


def test_other_groups_next_actions_come_from_their_policies():
    """simple_tag: the adversaries' MASAC critic reads the prey's actions; for the TD target the prey's next action
    is its (fixed, here constant) policy's, not the stored one."""
    env = envs.make_env("simple_tag", num_envs=4, seed=0)
    prey = TensorDictModule(lambda obs: torch.full(obs.shape[:-1], 3, dtype=torch.long),
                            in_keys=[("agents", "observation")], out_keys=[("agents", "action")])
    parts = build("masac", env, hidden_sizes=(8,), group_algorithms={"agents": prey})
    loss = parts.loss["adversaries"]
    assert isinstance(loss, JointDiscreteSACLoss) and ("agents", "action") in loss.qvalue_network.in_keys
    batch = _batch(parts, env).reshape(-1)
    batch["next", "agents", "action"] = torch.zeros_like(batch["agents", "action"])
    loss(batch)
    assert (batch["next", "agents", "action"] == 3).all()


def test_continuous_masac_with_two_learning_groups_wires_each_others_actors():
    env = envs.make_env("simple_tag", num_envs=4, seed=0, continuous_actions=True)
    parts = build("masac", env, hidden_sizes=(8,))
    assert set(parts.loss) == {"adversaries", "agents"}
    for g, h in (("adversaries", "agents"), ("agents", "adversaries")):
        assert isinstance(parts.loss[g], JointSACLoss)
        assert list(parts.loss[g].next_actors) == [h]
        out = parts.loss[g](_batch(parts, env).reshape(-1))
        assert torch.isfinite(out["loss_qvalue"])


@pytest.mark.parametrize("field, value, message", [
    ("alpha_init", 0.0, "alpha_init must be a finite number > 0"),
    ("discrete_target_entropy_weight", 1.5, r"discrete_target_entropy_weight must be a number in \[0, 1\]"),
    ("num_qvalue_nets", 0, "num_qvalue_nets must be an int >= 1"),
    ("target_entropy", float("nan"), "target_entropy must be a finite number or None"),
    ("critic_actions", "some", "critic_actions must be one of"),
    ("group_algorithms", {"agents": "maddpg"}, "this config trains"),
])
def test_bad_fields_are_refused_with_the_field_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        marl_trl.default_config("masac", **{field: value})


@pytest.mark.parametrize("name, kwargs", [("masac", {"continuous_actions": True}), ("isac", {})])
def test_trains_checkpoints_and_resumes(name, kwargs, tmp_path):
    run = dict(env="navigation", env_kwargs=kwargs, num_envs=8, frames_per_batch=80, batch_size=32,
               buffer_size=400, updates_per_batch=2, hidden_sizes=(8,), eval_episodes=4, heldout_episodes=8,
               progress=False, logger=None, preset=None)
    first = marl_trl.train(name, total_frames=160, log_dir=tmp_path, **run)
    ckpt = torch.load(first.checkpoint, weights_only=False)
    resumed = marl_trl.train(name, total_frames=240, resume=first.checkpoint,
                             **{k: run[k] for k in ("eval_episodes", "heldout_episodes", "progress", "logger")})
    strip = lambda hs: [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in hs]  # noqa: E731
    assert [h["frames"] for h in resumed.history] == [80, 160, 240]
    assert strip(resumed.history[:2]) == strip(first.history)
    assert {"loss/loss_actor/agents", "loss/loss_qvalue/agents", "loss/loss_alpha/agents"} <= set(resumed.history[-1])
    # the entropy coefficient was learnt (it moved from alpha_init) and was checkpointed with the networks
    assert float(ckpt["losses"]["agents"]["log_alpha"]) != pytest.approx(math.log(0.2))
