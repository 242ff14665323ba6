"""Recurrent agents: the GRU network and its TorchRL module, sequence replay, the memory env, and the end-to-end test
that a hidden state is carried, reset and replayed (GRU agents solve ``memory``; the same runs with MLP agents stay
at chance)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import SerialEnv
from torchrl.envs.utils import step_mdp

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.checkpoint import load_checkpoint
from marl_trl.nn import MultiAgentGRU
from marl_trl.nn.recurrent import MultiAgentGRUModule, SequenceChunks, recurrent_env, set_recurrent_mode


def gru_policy(n_agents=2, d=2, hidden=8, seed=0, share_params=True):
    torch.manual_seed(seed)
    gru = MultiAgentGRUModule(MultiAgentGRU(d, d, n_agents, hidden_size=hidden, share_params=share_params),
                              "agents", out_key=("agents", "action_value"))
    argmax = TensorDictModule(lambda q: q.argmax(-1), [("agents", "action_value")], [("agents", "action")])
    return gru, TensorDictSequential(gru, argmax)


# ------------------------------------------------------------------------------------------------ memory env
def test_memory_cue_only_at_first_step_and_reward_only_for_all_correct():
    core = envs.make_core("memory", num_envs=64, seed=1, n_agents=3, n_cues=3, delay=4)
    obs = core.reset()["agents"]
    np.testing.assert_array_equal(obs.argmax(-1), core.cue)
    guess = core.cue.copy()
    guess[::2, 0] = (guess[::2, 0] + 1) % 3  # every other row: agent 0 wrong
    for _ in range(4):
        out = core.step({"agents": guess})
        assert not out.obs["agents"].any() and not out.rewards["agents"].any() and not out.terminated.any()
    out = core.step({"agents": guess})
    assert out.terminated.all() and not out.truncated.any()
    np.testing.assert_array_equal(out.rewards["agents"][:, 0], np.arange(64) % 2 == 1)


def test_memory_memoryless_policy_cannot_beat_chance():
    """At the judged step every observation is zeros: any fixed action succeeds exactly when the cues match it."""
    core = envs.make_core("memory", num_envs=20_000, seed=0)
    core.reset()
    for _ in range(5):
        core.step({"agents": np.zeros((20_000, 2), dtype=np.int64)})
    r = core.step({"agents": np.ones((20_000, 2), dtype=np.int64)}).rewards["agents"][:, 0]
    assert abs(r.mean() - 0.25) < 0.02  # n_cues ** -n_agents


@pytest.mark.parametrize("bad", [{"n_cues": 1}, {"delay": 0}, {"n_agents": 0}, {"delay": 2.5}])
def test_memory_rejects_bad_arguments(bad):
    with pytest.raises((ValueError, TypeError), match=next(iter(bad))):
        envs.make_core("memory", **bad)


# ---------------------------------------------------------------------------------------------- the network
def test_unroll_restarts_from_the_stored_state_where_asked():
    torch.manual_seed(0)
    net = MultiAgentGRU(3, 2, n_agents=2, hidden_size=5)
    x, h = torch.randn(4, 6, 2, 3), torch.randn(4, 6, 2, 5)
    restart = torch.zeros(4, 6, dtype=torch.bool)
    restart[:, 3] = True
    out, hs = net.unroll(x, h, restart)
    state = h[:, 0]
    for t in range(6):
        if t == 3:
            state = h[:, 3]
        o, state = net(x[:, t], state)
        torch.testing.assert_close(out[:, t], o)
        torch.testing.assert_close(hs[:, t], state)


@pytest.mark.parametrize("share_params", [True, False])
@pytest.mark.parametrize("rate", [0.0, 0.2, 1.0])
def test_unroll_equals_the_step_by_step_recurrence_at_random_restarts(share_params, rate):
    # the unroll (the input layer for every step at once, then the recurrence) must be forward() step by step
    torch.manual_seed(int(rate * 10) + share_params)
    net = MultiAgentGRU(3, 4, n_agents=3, hidden_size=6, share_params=share_params)
    x, h = torch.randn(2, 5, 7, 3, 3), torch.randn(2, 5, 7, 3, 6)  # two batch dims, 7 steps
    restart = torch.rand(2, 5, 7) < rate
    out, hs = net.unroll(x, h, restart)
    state = h[..., 0, :, :]
    for t in range(7):
        if t > 0:
            state = torch.where(restart[..., t, None, None], h[..., t, :, :], state)
        o, state = net(x[..., t, :, :], state)
        torch.testing.assert_close(out[..., t, :, :], o)
        torch.testing.assert_close(hs[..., t, :, :], state)


def test_shared_parameters_get_the_summed_gradients_of_per_agent_copies():
    torch.manual_seed(3)
    shared = MultiAgentGRU(3, 4, n_agents=2, hidden_size=6)
    looped = MultiAgentGRU(3, 4, n_agents=2, hidden_size=6, share_params=False)  # same weights for each agent
    with torch.no_grad():
        for name, p in shared.named_parameters():
            getattr(looped, name).copy_(p.expand_as(getattr(looped, name)))
    x, h, restart = torch.randn(8, 9, 2, 3), torch.randn(8, 9, 2, 6), torch.rand(8, 9) < 0.3
    grads = [torch.autograd.grad(net.unroll(x, h, restart)[0].square().sum(), list(net.parameters()))
             for net in (shared, looped)]
    for g_shared, g_loop in zip(*grads):
        torch.testing.assert_close(g_shared, g_loop.sum(0, keepdim=True), rtol=1e-4, atol=1e-5)


def test_per_agent_parameters_differ_and_shared_ones_do_not():
    x, h = torch.ones(1, 2, 3), torch.zeros(1, 2, 4)
    shared = MultiAgentGRU(3, 2, n_agents=2, hidden_size=4, agent_id=False)(x, h)[0]
    own = MultiAgentGRU(3, 2, n_agents=2, hidden_size=4, agent_id=False, share_params=False)(x, h)[0]
    torch.testing.assert_close(shared[0, 0], shared[0, 1])
    assert not torch.allclose(own[0, 0], own[0, 1])


# ------------------------------------------------------------------------------------ the TorchRL module
def test_module_needs_its_hidden_state_and_says_how_to_fix():
    _, policy = gru_policy()
    env = envs.make_env("memory", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="recurrent_env"):
        env.rollout(3, policy)
    assert recurrent_env(env, policy).rollout(3, policy)["agents", "rnn_hidden"].shape == (2, 3, 2, 8)
    assert recurrent_env(env, TensorDictModule(lambda o: o, ["x"], ["y"])) is env  # feed-forward: as is


def test_replay_in_recurrent_mode_reproduces_collection_across_episode_starts():
    """A 14-step rollout holds two episode starts (memory episodes last 6 steps): the hidden state is reset there
    during collection, and the recurrent-mode unroll of the stored data restarts there too."""
    gru, policy = gru_policy()
    env = recurrent_env(envs.make_env("memory", num_envs=3, seed=0), policy)
    data = env.rollout(14, policy, break_when_any_done=False)
    assert data["is_init"][:, [0, 6, 12]].all() and data["agents", "rnn_hidden"][:, 6].eq(0).all()
    with set_recurrent_mode(True):
        replay = gru(data.exclude(("agents", "action_value"), ("next", "agents", "rnn_hidden")).clone())
    torch.testing.assert_close(replay["agents", "action_value"], data["agents", "action_value"])
    torch.testing.assert_close(replay["next", "agents", "rnn_hidden"], data["next", "agents", "rnn_hidden"])
    # without restarts the unroll would carry the state over the episode start, and differ
    with set_recurrent_mode(True):
        carried = gru(data.exclude("is_init").clone())
    assert not torch.allclose(carried["agents", "action_value"][:, 6:], data["agents", "action_value"][:, 6:])


def test_next_values_of_a_sequence_holding_an_episode_start_are_the_step_by_step_ones():
    """What a TD target reads: the value of every next observation, computed from the state after the step, also
    after a new episode began inside the replayed sequence (SequenceChunks marks ("next", "is_init"))."""
    gru, policy = gru_policy(seed=1)
    env = recurrent_env(envs.make_env("memory", num_envs=2, seed=3), policy)
    data = env.rollout(10, policy, break_when_any_done=False)  # an episode start at t = 6
    chunk = SequenceChunks(10)(data.exclude(("agents", "action_value")).clone())
    with set_recurrent_mode(True):
        online = gru(chunk.clone())  # the loss's online pass writes the recomputed next states
        next_td = gru(step_mdp(online, keep_other=False))
    expected = torch.stack([gru.module(data["next", "agents", "observation"][:, t],
                                       data["next", "agents", "rnn_hidden"][:, t])[0] for t in range(10)], 1)
    torch.testing.assert_close(next_td["agents", "action_value"], expected)


def test_sequence_chunks_cover_every_step_and_refuse_short_batches():
    td = TensorDict({"is_init": torch.zeros(3, 7, 1, dtype=torch.bool), "x": torch.arange(21.).reshape(3, 7)},
                    batch_size=[3, 7])
    chunks = SequenceChunks(3)(td)
    assert chunks.shape == (9, 3)
    assert set(chunks["x"].flatten().tolist()) == set(range(21))
    assert ("next", "is_init") in chunks.keys(True)
    with pytest.raises(ValueError, match="seq_len=8"):
        SequenceChunks(8)(td)


# ------------------------------------------------------------------------------------------- configuration
@pytest.mark.parametrize("algorithm", ["vdn", "mappo"])
@pytest.mark.parametrize("field, value", [("agent_net", "lstm"), ("gru_hidden", 0), ("seq_len", 0),
                                          ("seq_len", 2.5)])
def test_bad_recurrent_fields_name_the_field(algorithm, field, value):
    with pytest.raises(ValueError, match=field):
        marl_trl.default_config(algorithm, **{field: value})


def test_gru_on_an_env_without_episode_limit_needs_seq_len():
    env = SerialEnv(2, lambda: envs.make_env("memory", num_envs=1))  # a SerialEnv declares no limit
    with pytest.raises(ValueError, match="seq_len"):
        build("vdn", env, agent_net="gru")
    assert build("vdn", env, agent_net="gru", seq_len=6).seq_len == 6


def test_batches_shorter_than_a_sequence_are_refused_before_training():
    with pytest.raises(ValueError, match="frames_per_batch=64 collects 2 steps per env row"):
        marl_trl.train("vdn", env="memory", agent_net="gru", num_envs=32, frames_per_batch=64, total_frames=128,
                       progress=False)


def test_gru_checkpoint_resumes_and_its_policy_is_recurrent(tmp_path):
    run = dict(env="memory", agent_net="gru", num_envs=8, frames_per_batch=96, batch_size=48, buffer_size=960,
               updates_per_batch=2, eval_episodes=8, heldout_episodes=16, progress=False)
    first = marl_trl.train("qmix", log_dir=tmp_path, total_frames=192, checkpoint_every=96, **run)
    assert load_checkpoint(first.checkpoint)["config"]["agent_net"] == "gru"
    assert first.parts.seq_len == 6 and len(first.parts.policy.in_keys) > 1
    resumed = marl_trl.train("qmix", total_frames=288, resume=first.checkpoint, progress=False, eval_episodes=8,
                             heldout_episodes=16)
    assert [h["frames"] for h in resumed.history] == [96, 192, 288]
    assert resumed.history[:2] == first.history
    out = marl_trl.evaluate(first.checkpoint, episodes=16)
    assert out["episodes"] == 16 and 0.0 <= out["mean"] <= 1.0


# ----------------------------------------------------------------------------- the end-to-end memory test
#: CI-sized runs on memory (2 agents, 2 cues, delay 5: chance 0.25): ten evaluations on 100 episodes, then the
#: held-out evaluation on 500 episodes the runs never saw
MEMORY_RUNS = {
    "iql": dict(total_frames=9_600, frames_per_batch=384, batch_size=192, buffer_size=30_000, updates_per_batch=8,
                eps_anneal_frames=4_800, lr=1e-3),
    "vdn": dict(total_frames=9_600, frames_per_batch=384, batch_size=192, buffer_size=30_000, updates_per_batch=8,
                eps_anneal_frames=4_800, lr=1e-3),
    "qmix": dict(total_frames=9_600, frames_per_batch=384, batch_size=192, buffer_size=30_000, updates_per_batch=8,
                 eps_anneal_frames=4_800, lr=1e-3),
    "mappo": dict(total_frames=15_360, frames_per_batch=768, minibatch_size=192, num_epochs=4, lr=1e-3),
}


def memory_success(algorithm: str, agent_net: str) -> float:
    torch.set_num_threads(1)
    result = marl_trl.train(algorithm, env="memory", agent_net=agent_net, num_envs=32, seed=0, eval_episodes=100,
                            heldout_episodes=500, progress=False, **MEMORY_RUNS[algorithm])
    return result.eval_return


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", sorted(MEMORY_RUNS))
def test_gru_agents_solve_memory_and_mlp_agents_stay_at_chance(algorithm):
    gru = memory_success(algorithm, "gru")
    mlp = memory_success(algorithm, "mlp")
    assert gru >= 0.95, f"{algorithm} with GRU agents: greedy success {gru:.3f} on held-out episodes"
    # chance is 0.25; 500 episodes give a standard error of 0.019, so 0.32 is 3.6 of them above it
    assert mlp <= 0.32, f"{algorithm} with MLP agents beat chance: {mlp:.3f} (a memoryless policy cannot)"
