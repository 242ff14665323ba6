"""The value family's targets: TD(lambda) over replayed sequences, double Q, reward standardisation."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import step_mdp

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.checkpoint import load_checkpoint
from marl_trl.nn.recurrent import recurrent_env


def collected(parts, name="two_step", num_envs=8, steps=4, seed=0):
    torch.manual_seed(seed)
    env = recurrent_env(envs.make_env(name, num_envs=num_envs, seed=seed), parts.exploration_policy)
    with torch.no_grad():
        return parts.process_batch(env.rollout(steps, parts.exploration_policy, break_when_any_done=False))


@pytest.mark.parametrize("agent_net", ["mlp", "gru"])
def test_td_lambda_near_zero_is_td0_on_the_same_sequences(agent_net):
    torch.manual_seed(0)
    lam = build("qmix", envs.make_env("two_step", num_envs=8), td_lambda=1e-6, agent_net=agent_net,
                hidden_sizes=(8,), gru_hidden=8)
    td0 = build("qmix", envs.make_env("two_step", num_envs=8), agent_net=agent_net, seq_len=2, hidden_sizes=(8,),
                gru_hidden=8)
    td0.loss.load_state_dict(lam.loss.state_dict(), strict=False)  # lambda is a buffer of the estimator
    batch = collected(lam)
    assert batch.shape == (16, 2) and lam.seq_len == 2
    torch.testing.assert_close(lam.loss(batch.clone())["loss"], td0.loss(batch.clone())["loss"], rtol=1e-4,
                               atol=1e-4)
    # lambda = 0 is TD(0) itself
    zero = build("qmix", envs.make_env("two_step", num_envs=8), td_lambda=0.0, hidden_sizes=(8,))
    assert type(zero.loss.value_estimator).__name__ == "TD0Estimator" and zero.seq_len == 2


def test_td_lambda_one_is_the_monte_carlo_return_of_a_finished_episode():
    parts = build("vdn", envs.make_env("two_step", num_envs=8), td_lambda=1.0, gamma=0.9, hidden_sizes=(8,))
    batch = collected(parts, steps=2)  # one whole episode per sequence: reward 0, then the payoff, terminated
    target = parts.loss.value_estimator.value_estimate(batch.clone(), target_params=parts.loss._cached_target_params)
    r = batch["next", "reward"]
    torch.testing.assert_close(target[:, 0], r[:, 0] + 0.9 * r[:, 1])
    torch.testing.assert_close(target[:, 1], r[:, 1])


def test_double_q_takes_the_action_of_the_online_agents_and_the_value_of_the_target_ones():
    parts = build("qmix", envs.make_env("navigation", num_envs=4), double_q=True, hidden_sizes=(8,))
    loss = parts.loss
    with torch.no_grad():  # make the target networks differ from the online ones
        for p in loss.target_local_value_network_params.values(True, True):
            p.add_(torch.randn_like(p))
    batch = collected(parts, "navigation", num_envs=4, steps=3).reshape(-1)
    nxt = step_mdp(batch, keep_other=False)
    with loss.local_value_network_params.to_module(loss.local_value_network):
        online_action = loss.local_value_network(nxt.clone())["agents", "action_value"].argmax(-1)
    with loss.target_local_value_network_params.to_module(loss.local_value_network):
        q_target = loss.local_value_network(nxt.clone())["agents", "action_value"]
    nxt.set(("agents", "chosen_action_value"), q_target.gather(-1, online_action.unsqueeze(-1)))
    with loss.target_mixer_network_params.to_module(loss.mixer_network):
        expected = loss.mixer_network(nxt)["chosen_action_value"]
    torch.testing.assert_close(loss.next_values(batch), expected)
    assert (q_target.argmax(-1) != online_action).any(), "the test needs online and target argmaxes that differ"
    assert torch.isfinite(loss(batch)["loss"])


def test_iql_double_q_is_torchrls_double_dqn():
    assert build("iql", envs.make_env("navigation", num_envs=2)).loss.double_dqn  # the default
    assert not build("iql", envs.make_env("navigation", num_envs=2), double_q=False).loss.double_dqn


def test_standardised_rewards_keep_their_statistics_through_a_checkpoint(tmp_path):
    run = dict(env="two_step", num_envs=16, frames_per_batch=64, batch_size=32, buffer_size=256, updates_per_batch=2,
               eval_episodes=8, heldout_episodes=16, progress=False, standardise_rewards=True)
    first = marl_trl.train("vdn", log_dir=tmp_path, total_frames=128, **run)
    stats = first.parts.loss.reward_standardiser
    assert stats.count.item() == 128 and stats.var.item() > 0
    state = load_checkpoint(first.checkpoint)["losses"][""]
    assert state["reward_standardiser.count"].item() == 128
    resumed = marl_trl.train("vdn", total_frames=192, resume=first.checkpoint, progress=False, eval_episodes=8,
                             heldout_episodes=16)
    assert resumed.parts.loss.reward_standardiser.count.item() == 192


@pytest.mark.parametrize("changes, field", [({"td_lambda": 1.5}, "td_lambda"), ({"td_lambda": -0.1}, "td_lambda"),
                                            ({"td_lambda": 0.6, "n_steps": 3}, "n_steps"),
                                            ({"gamma": 0.0, "n_steps": 3}, "n_steps"),
                                            ({"double_q": "yes"}, "double_q")])
def test_bad_target_fields_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        marl_trl.default_config("qmix", **changes)
