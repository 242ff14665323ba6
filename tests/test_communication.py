"""Learned communication: the CommNet and TarMAC layers (messages, masks, attention), CommAgentNet's decentralised
execution, that messages carry what observation does not (a task no silent agent can solve), and ``comm=`` in
MAPPO/IPPO and the value family (build, train, checkpoint, resume, bad input)."""

from __future__ import annotations

import pytest
import torch

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.checkpoint import load_checkpoint
from marl_trl.nn import AgentNet
from marl_trl.nn.communication import CommAgentNet, CommNet, TarMAC, neighbours


def trained(module):
    """The module with random update weights (they start at zero: an untrained layer passes its input through)."""
    torch.manual_seed(5)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if ".own." in f".{name}" or ".heard." in f".{name}":
                p.normal_(0.0, 0.5)
    return module


def test_commnet_message_is_the_mean_of_the_others():
    torch.manual_seed(0)
    layer = trained(CommNet(4, rounds=1))
    h = torch.randn(2, 3, 5, 4)  # two batch dims
    others_mean = (h.sum(-2, keepdim=True) - h) / 4
    expected = h + layer.activation(layer.own[0](h) + layer.heard[0](others_mean))
    torch.testing.assert_close(layer(h), expected)


def test_commnet_mask_restricts_the_mean():
    torch.manual_seed(0)
    layer = trained(CommNet(3, rounds=1))
    h = torch.randn(1, 3, 3)
    mask = torch.tensor([[[True, True, False], [True, True, True], [False, True, True]]])
    out = layer(h, mask)
    own = layer.own[0]
    expected0 = h[0, 0] + layer.activation(own(h[0, 0]) + layer.heard[0](h[0, 1]))  # agent 0 hears agent 1 only
    expected1 = h[0, 1] + layer.activation(own(h[0, 1]) + layer.heard[0]((h[0, 0] + h[0, 2]) / 2))
    torch.testing.assert_close(out[0, 0], expected0)
    torch.testing.assert_close(out[0, 1], expected1)


def test_tarmac_attention_is_a_masked_softmax_over_senders():
    torch.manual_seed(0)
    layer = TarMAC(6, key_dim=3, rounds=2)
    h = torch.randn(4, 2, 3, 6)
    a = layer.attention(h)
    assert a.shape == (2, 4, 2, 3, 3)
    torch.testing.assert_close(a.sum(-1), torch.ones(2, 4, 2, 3))
    q, k = layer.query[0](h), layer.key[0](h)
    torch.testing.assert_close(a[0], (q @ k.transpose(-1, -2) / 3 ** 0.5).softmax(-1))
    mask = torch.zeros(3, 3, dtype=torch.bool)
    mask[0, 1] = True  # agent 0 hears agent 1 (and itself); the others only themselves
    am = layer.attention(h, mask.expand(4, 2, 3, 3))
    assert (am[..., 0, 2] == 0).all() and (am[..., 0, :2] > 0).all()
    torch.testing.assert_close(am[..., 1, 1], torch.ones(2, 4, 2))
    torch.testing.assert_close(am[..., 2, 2], torch.ones(2, 4, 2))


def test_tarmac_qk_norm_scores_are_cosines_times_a_learnt_temperature():
    torch.manual_seed(0)
    layer = TarMAC(6, key_dim=4, rounds=1, qk_norm=True)
    h = torch.randn(5, 3, 6)
    q = torch.nn.functional.normalize(layer.query[0](h), dim=-1)
    k = torch.nn.functional.normalize(layer.key[0](h), dim=-1)
    torch.testing.assert_close(layer.attention(h)[0], (2.0 * q @ k.transpose(-1, -2)).softmax(-1))  # sqrt(4) at init
    # scaling every key by 100 leaves QK-norm's attention unchanged (the plain dot product's would saturate)
    with torch.no_grad():
        layer.key[0].weight.mul_(100.0)
    torch.testing.assert_close(layer.attention(h)[0], (2.0 * q @ k.transpose(-1, -2)).softmax(-1))
    assert layer.log_temperature.requires_grad and "qk_norm=True" in repr(layer)


def test_tarmac_without_hearing_itself_attends_over_the_others_only():
    torch.manual_seed(0)
    layer = trained(TarMAC(6, key_dim=3, rounds=1, hear_self=False))
    h = torch.randn(4, 2, 3, 6)
    a = layer.attention(h)[0]
    q, k = layer.query[0](h), layer.key[0](h)
    scores = (q @ k.transpose(-1, -2) / 3 ** 0.5).masked_fill(torch.eye(3, dtype=torch.bool), float("-inf"))
    torch.testing.assert_close(a, scores.softmax(-1))  # the diagonal is zero, each row sums to one over the others
    expected = h + layer.activation(layer.own[0](h) + layer.heard[0](a @ layer.value[0](h)))
    torch.testing.assert_close(layer(h), expected)
    # agent 2 hears no one within range: a zero message, finite outputs and gradients
    mask = torch.ones(3, 3, dtype=torch.bool)
    mask[2] = False
    x = h.clone().requires_grad_(True)
    out = layer(x, mask.expand(4, 2, 3, 3))
    torch.testing.assert_close(layer.attention(h, mask)[0][..., 2, :], torch.zeros(4, 2, 3))
    torch.testing.assert_close(out[..., 2, :], h[..., 2, :] + layer.activation(layer.own[0](h[..., 2, :])))
    out.sum().backward()
    assert torch.isfinite(x.grad).all() and "hear_self=False" in repr(layer)


@pytest.mark.parametrize("layer", [CommNet(4), TarMAC(4, key_dim=2), TarMAC(4, key_dim=2, qk_norm=True),
                                   TarMAC(4, key_dim=2, hear_self=False)],
                         ids=["commnet", "tarmac", "tarmac-qk_norm", "tarmac-others"])
def test_comm_layers_are_permutation_equivariant_and_check_shapes(layer):
    layer = trained(layer)
    torch.manual_seed(1)
    h = torch.randn(7, 3, 4)
    perm = torch.tensor([2, 0, 1])
    torch.testing.assert_close(layer(h)[:, perm], layer(h[:, perm]))
    with pytest.raises(ValueError, match="bool mask"):
        layer(h, torch.ones(7, 2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="n_agents, d"):
        layer(torch.zeros(4))


@pytest.mark.parametrize("comm", ["commnet", "tarmac"])
def test_an_agent_hears_the_others_only_within_range(comm):
    """Decentralised execution: with a range no one else is within, agent 0's output ignores the others'
    observations; with no range it depends on them (through the messages alone)."""
    torch.manual_seed(0)
    x = torch.randn(5, 3, 6)
    x[..., :2] = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])  # positions 3 apart
    y = x.clone()
    y[:, 1:, 2:] += 1.0  # the other agents' non-position inputs change
    near = trained(CommAgentNet(6, 4, n_agents=3, comm=comm, hidden_sizes=(8, 8), comm_range=1.0))
    torch.testing.assert_close(near(x)[:, 0], near(y)[:, 0])
    everyone = CommAgentNet(6, 4, n_agents=3, comm=comm, hidden_sizes=(8, 8))
    torch.testing.assert_close(everyone(x)[:, 0], everyone(y)[:, 0])  # untrained: the messages start silent
    assert not torch.allclose(trained(everyone)(x)[:, 0], everyone(y)[:, 0])


def test_neighbours_and_bad_position_index():
    mask = neighbours(torch.tensor([[[0.0, 0.0], [0.0, 0.9], [0.0, 1.8]]]), 1.0)
    assert mask.tolist() == [[[True, True, False], [True, True, True], [False, True, True]]]
    with pytest.raises(ValueError, match="position_index"):
        CommAgentNet(3, 2, n_agents=2, comm_range=1.0, position_index=2)
    with pytest.raises(ValueError, match="comm must be one of"):
        CommAgentNet(3, 2, n_agents=2, comm="smoke")


def _swap_task(net, steps=300, seed=0):
    """Two agents, each sees a private random bit; each must output the *other's* bit. Accuracy on fresh bits."""
    torch.manual_seed(seed)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(steps):
        bits = torch.randint(0, 2, (256, 2))
        logits = net(bits.float().unsqueeze(-1))
        loss = torch.nn.functional.cross_entropy(logits.reshape(-1, 2), bits.flip(-1).reshape(-1))
        opt.zero_grad()
        loss.backward()
        opt.step()
    bits = torch.randint(0, 2, (4096, 2))
    with torch.no_grad():
        return (net(bits.float().unsqueeze(-1)).argmax(-1) == bits.flip(-1)).float().mean().item()


@pytest.mark.parametrize("comm", ["commnet", "tarmac"])
def test_messages_carry_what_observation_does_not(comm):
    torch.manual_seed(0)
    talking = _swap_task(CommAgentNet(1, 2, n_agents=2, comm=comm, hidden_sizes=(16, 16)))
    torch.manual_seed(0)
    silent = _swap_task(AgentNet(1, 2, n_agents=2, hidden_sizes=(16, 16)))
    assert talking > 0.99, talking
    assert abs(silent - 0.5) < 0.05, silent  # no silent agent can beat chance


@pytest.mark.parametrize("algorithm", ["mappo", "ippo", "iql", "vdn", "qmix", "qplex"])
def test_every_talking_algorithm_builds_a_comm_net(algorithm):
    env = envs.make_env("navigation", num_envs=4, seed=0)
    parts = build(algorithm, env, comm="tarmac", comm_rounds=2, hidden_sizes=(8, 8))
    nets = [m for m in parts.policy.modules() if isinstance(m, CommAgentNet)]
    assert len(nets) == 1 and nets[0].comm.rounds == 2
    with torch.no_grad():
        td = env.rollout(3, parts.exploration_policy, break_when_any_done=False)
    assert td["agents", "action"].shape == (4, 3, 3)


@pytest.mark.parametrize("bad, match", [
    ({"comm": "smoke"}, "comm must be one of"),
    ({"comm": "tarmac", "agent_net": "gru"}, "feed-forward"),
    ({"comm": "tarmac", "comm_rounds": 0}, "comm_rounds"),
    ({"comm": "commnet", "comm_range": -1.0}, "comm_range"),
    ({"comm": "commnet", "comm_position": -1}, "comm_position"),
    ({"comm": "commnet", "comm_qk_norm": True}, "comm_qk_norm"),
    ({"comm": "tarmac", "comm_qk_norm": 1}, "comm_qk_norm"),
    ({"comm": "commnet", "comm_hear_self": False}, "comm_hear_self"),
    ({"comm": "tarmac", "comm_hear_self": "no"}, "comm_hear_self"),
])
def test_bad_comm_settings_are_refused(bad, match):
    env = envs.make_env("navigation", num_envs=2, seed=0)
    with pytest.raises(ValueError, match=match):
        build("mappo", env, **bad)


def test_comm_position_that_does_not_fit_the_observation_is_refused():
    env = envs.make_env("navigation", num_envs=2, seed=0)  # obs_dim 8
    with pytest.raises(ValueError, match="position_index=7"):
        build("qmix", env, comm="commnet", comm_range=1.0, comm_position=7)


def test_mappo_with_tarmac_trains_checkpoints_and_resumes(tmp_path):
    kw = dict(eval_episodes=4, heldout_episodes=20, progress=False, logger=None)
    first = marl_trl.train("mappo", env="navigation", seed=0, num_envs=8, total_frames=400, log_dir=tmp_path,
                           frames_per_batch=200, minibatch_size=100, num_epochs=2, hidden_sizes=(16, 16),
                           comm="tarmac", comm_rounds=2, comm_range=1.5, preset=None, **kw)
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ckpt["config"]["comm"] == "tarmac" and ckpt["config"]["comm_range"] == 1.5
    again = marl_trl.train("mappo", total_frames=800, resume=tmp_path / "checkpoint.pt", **kw)
    assert first.history[-1]["frames"] == 400 and again.history[-1]["frames"] == 800
    nets = [m for m in again.policy.modules() if isinstance(m, CommAgentNet)]
    assert len(nets) == 1 and isinstance(nets[0].comm, TarMAC)
    out = marl_trl.evaluate(tmp_path / "checkpoint.pt", episodes=8)
    assert out["episodes"] == 8
