"""QPLEX, QTRAN and Weighted QMIX: the structure each loss promises, checked on hand-built inputs, and training
end-to-end with MLP and GRU agents (checkpoint and resume)."""

from __future__ import annotations

import itertools
import re
import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.checkpoint import load_checkpoint
from marl_trl.nn.mixers import QPLEXMixer
from marl_trl.nn.recurrent import recurrent_env

SUCCESSORS = ("cw_qmix", "ow_qmix", "qplex", "qtran")


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_agents=st.integers(2, 3), n_actions=st.integers(2, 4))
def test_qplex_joint_greedy_action_is_the_agents_greedy_actions(seed, n_agents, n_actions):
    """IGM: with every advantage <= 0 and every lambda > 0, no joint action beats the agents' own greedy ones."""
    torch.manual_seed(seed)
    mixer = QPLEXMixer(state_dim=3, n_agents=n_agents, n_actions=n_actions, embed_dim=8)
    q = torch.randn(n_agents, n_actions) * 5
    state = torch.randn(1, 3)
    joint = torch.tensor(list(itertools.product(range(n_actions), repeat=n_agents)))  # [A^n, n]
    chosen = q.gather(-1, joint.T).T  # [A^n, n]
    q_tot = mixer(chosen, q.max(-1).values.expand_as(chosen), torch.eye(n_actions)[joint],
                  state.expand(len(joint), 3)).squeeze(-1)
    best = joint[q_tot.argmax()]
    assert torch.equal(best, q.argmax(-1)), (q, q_tot)


def test_qplex_stop_gradient_keeps_the_value_and_routes_the_agents_gradient_through_w():
    """QPLEX's code detaches the advantages: the same Q_tot, dQ_tot/dq_i = w_i and no gradient to v_i; without the
    detach dQ_tot/dq_i = lambda_i w_i and dQ_tot/dv_i = (1 - lambda_i) w_i."""
    torch.manual_seed(0)
    n, a, batch = 3, 4, 6
    actions = torch.eye(a)[torch.randint(0, a, (batch, n))]
    state = torch.randn(batch, 5)
    values, grads = {}, {}
    for stop in (True, False):
        torch.manual_seed(1)
        mixer = QPLEXMixer(state_dim=5, n_agents=n, n_actions=a, embed_dim=8, stop_gradient=stop)
        q = (-torch.rand(batch, n)).requires_grad_()
        v = torch.zeros(batch, n, requires_grad=True)
        values[stop] = mixer(q, v, actions, state)
        values[stop].sum().backward()
        grads[stop] = q.grad, v.grad
        w = mixer.weights(state).detach()
        lam = mixer.lambdas(actions, state).detach()
    torch.testing.assert_close(values[True], values[False])
    torch.testing.assert_close(grads[True][0], w)
    assert grads[True][1] is None  # no path from v to Q_tot but through the detached advantage
    torch.testing.assert_close(grads[False][0], lam * w)
    torch.testing.assert_close(grads[False][1], (1 - lam) * w)
    assert not torch.allclose(grads[True][0], grads[False][0])


def test_qtran_losses_follow_the_definitions_on_a_hand_built_batch():
    env = envs.make_env("matrix", preset="qtran", num_envs=32, seed=0)
    parts = build("qtran", env, hidden_sizes=(8,), eps_init=1.0, eps_end=1.0, lambda_opt=1.0, lambda_nopt=1.0)
    batch = parts.process_batch(env.rollout(1, parts.exploration_policy)).reshape(-1)
    loss = parts.loss
    out = loss(batch.clone())
    q = loss.agent_q(batch.clone())
    state = loss.state(batch)
    greedy, taken = q.argmax(-1), batch["agents", "action"]
    v = loss.run("state_value", state)
    q_jt = lambda a: loss.run("joint_value", loss.one_hot(a), state)  # noqa: E731
    opt = (loss.gather(q, greedy).sum(-1, keepdim=True) - q_jt(greedy) + v).pow(2).mean()
    nopt = (loss.gather(q, taken).sum(-1, keepdim=True) - q_jt(taken) + v).clamp(max=0).pow(2).mean()
    td = (q_jt(taken) - batch["next", "reward"]).pow(2).mean()  # one-step episodes: y = r
    torch.testing.assert_close(out["loss_opt"], opt)
    torch.testing.assert_close(out["loss_nopt"], nopt)
    torch.testing.assert_close(out["loss_td"], td)


@pytest.mark.parametrize("name, weighting", [("ow_qmix", "optimistic"), ("cw_qmix", "central")])
def test_weighted_qmix_weights_are_one_or_alpha_by_its_rule(name, weighting):
    torch.manual_seed(0)  # the networks' init: unseeded, whatever ran before in the worker decided the batch
    env = envs.make_env("matrix", preset="qtran", num_envs=64, seed=0)
    parts = build(name, env, hidden_sizes=(8,), eps_init=1.0, eps_end=1.0, wqmix_alpha=0.25)
    loss = parts.loss
    assert loss.weighting == weighting
    batch = parts.process_batch(env.rollout(1, parts.exploration_policy)).reshape(-1)
    out = loss(batch.clone())
    y = batch["next", "reward"]
    action = batch["agents", "action"]
    q_tot = loss.joint_q(batch, action)
    if weighting == "optimistic":
        full = q_tot < y
    else:
        greedy = loss.agent_q(batch.clone()).argmax(-1)
        full = (action == greedy).all(-1, keepdim=True) | (y > loss.central(batch.clone(), greedy))
    w = torch.where(full, 1.0, 0.25)
    assert 0 < full.sum() < full.numel(), "the batch should hold both weights"
    torch.testing.assert_close(out["loss_qmix"], (w * (q_tot - y).pow(2)).mean())
    torch.testing.assert_close(out["loss_central"], (loss.central(batch.clone(), action) - y).pow(2).mean())


def test_qplex_target_is_double_q():
    env = envs.make_env("two_step", num_envs=16, seed=0)
    parts = build("qplex", env, hidden_sizes=(8,), eps_init=1.0, eps_end=1.0, gamma=0.5, n_steps=1)
    loss = parts.loss
    with torch.no_grad():
        for p in loss.target_local_value_network_params.values(True, True):
            p.add_(torch.randn_like(p))
    batch = parts.process_batch(env.rollout(2, parts.exploration_policy, break_when_any_done=False)).reshape(-1)
    first = batch[batch["agents", "observation"][:, 0, 0] == 1]  # the first step: the target bootstraps
    nxt = first["next"].clone()
    greedy = loss.agent_q(nxt.clone()).argmax(-1)
    q_target = loss.agent_q(nxt.clone(), target=True)
    expected = first["next", "reward"] + 0.5 * loss.q_tot(q_target, greedy, loss.state(nxt), target=True)
    td = loss.value_estimator.value_estimate(first.clone(), next_value=loss.q_tot(
        q_target, greedy, loss.state(nxt), target=True))
    torch.testing.assert_close(td, expected)


@pytest.mark.parametrize("agent_net", ["mlp", "gru"])
@pytest.mark.parametrize("name", SUCCESSORS)
def test_successors_train_checkpoint_and_resume(name, agent_net, tmp_path):
    run = dict(env="memory", agent_net=agent_net, num_envs=8, frames_per_batch=96, batch_size=48, buffer_size=960,
               updates_per_batch=2, eval_episodes=8, heldout_episodes=16, progress=False, hidden_sizes=(16,),
               gru_hidden=16, td_lambda=0.6 if agent_net == "gru" else None)
    first = marl_trl.train(name, log_dir=tmp_path, total_frames=192, checkpoint_every=96, **run)
    assert load_checkpoint(first.checkpoint)["algorithm"] == name
    resumed = marl_trl.train(name, total_frames=288, resume=first.checkpoint, progress=False, eval_episodes=8,
                             heldout_episodes=16)
    assert [h["frames"] for h in resumed.history] == [96, 192, 288]
    assert resumed.history[:2] == first.history
    assert all(torch.isfinite(torch.tensor(v)) for h in resumed.history for k, v in h.items() if k.startswith("loss"))
    env = recurrent_env(envs.make_env("memory", num_envs=4, seed=1), resumed.policy)
    assert env.rollout(6, resumed.policy)["agents", "action"].shape == (4, 6, 2)


@pytest.mark.parametrize("name, changes, field", [
    ("ow_qmix", {"wqmix_alpha": 0.0}, "wqmix_alpha"), ("cw_qmix", {"wqmix_alpha": 1.5}, "wqmix_alpha"),
    ("qplex", {"qplex_heads": 0}, "qplex_heads"), ("qtran", {"lambda_opt": -1.0}, "lambda_opt")])
def test_bad_successor_fields_name_the_field(name, changes, field):
    with pytest.raises(ValueError, match=field):
        marl_trl.default_config(name, **changes)


@pytest.mark.parametrize("name, field, users", [("qplex", "wqmix_alpha", "['cw_qmix', 'ow_qmix']"),
                                                ("qmix", "lambda_opt", "['qtran']"),
                                                ("iql", "mixing_embed_dim", "['cw_qmix', 'ow_qmix', 'qmix', 'qplex']")])
def test_a_field_of_another_algorithm_is_a_type_error_naming_the_algorithms_that_use_it(name, field, users):
    with pytest.raises(TypeError, match=re.escape(f"{field!r} is a field of {users}, not of {name!r}")):
        marl_trl.default_config(name, **{field: 1})


def test_cli_trains_a_successor_with_gru_agents(capsys):
    from marl_trl.cli import main as cli_main

    assert cli_main(["train", "qtran", "--env", "memory", "--frames", "192", "--num-envs", "16", "--set",
                     "agent_net=gru", "--set", "frames_per_batch=96", "--set", "batch_size=48", "--set",
                     "updates_per_batch=2", "--eval-episodes", "4", "--no-progress", "--logger", "none"]) == 0
    assert '"frames": 192' in capsys.readouterr().out


@pytest.mark.parametrize("name", marl_trl.list_algorithms())
def test_building_a_loss_warns_about_nothing(name):
    """TorchRL warns for every functional network a loss class does not declare; a user should see none."""
    env = envs.make_env("navigation", num_envs=4, seed=0, **({"continuous_actions": True} if name in (
        "maddpg", "iddpg") else {}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build(name, env, hidden_sizes=(8,))
    assert [str(w.message) for w in caught if "annotations" in str(w.message)] == []
