"""COMA: the counterfactual advantage and the TD(λ) targets against their definitions on hand-built batches with
several batch dims, the critic's invariance to an agent's own action, bad fields, and training end-to-end."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build


def _batch(env, shape, seed=0):
    """A random batch of ``shape`` (time last) with navigation's keys: observations, state, actions, team flags."""
    g = torch.Generator().manual_seed(seed)
    obs_dim = env.full_observation_spec_unbatched["agents", "observation"].shape[-1]
    state_dim = env.full_observation_spec_unbatched["state"].shape[-1]
    n, a = 3, 5

    def step():
        return {"agents": TensorDict({"observation": torch.randn(*shape, n, obs_dim, generator=g)}, [*shape, n]),
                "state": torch.randn(*shape, state_dim, generator=g)}

    td = TensorDict(step(), shape)
    td["agents", "action"] = torch.randint(0, a, (*shape, n), generator=g)
    nxt = TensorDict(step(), shape)
    nxt["reward"] = torch.randn(*shape, 1, generator=g)
    nxt["done"] = torch.zeros(*shape, 1, dtype=torch.bool)
    nxt["terminated"] = torch.zeros(*shape, 1, dtype=torch.bool)
    td["next"] = nxt
    return td


def test_the_advantage_is_the_taken_value_minus_the_policy_average_over_own_actions():
    """``A_a = Q(s, u)[u_a] − Σ_u' π_a(u') Q(s, (u_−a, u'))[u']``, each counterfactual built and evaluated apart,
    for every agent and element of a [2, 3, 4] batch (two batch dims and time)."""
    torch.manual_seed(0)
    env = envs.make_env("navigation", num_envs=2, seed=0)
    parts = build("coma", env, hidden_sizes=(16,), frames_per_batch=8)
    loss = parts.loss
    td = _batch(env, (2, 3, 4))
    loss(td)
    got = td["agents", "advantage"]  # [2, 3, 4, n]
    with torch.no_grad():
        u = td["agents", "action"]
        probs = torch.softmax(loss.actor_network(td.clone())["agents", "logits"], -1)  # [2, 3, 4, n, A]
        want = torch.zeros_like(got)
        for agent in range(3):
            taken = loss.q_values(td, u)[..., agent, :].gather(-1, u[..., agent, None]).squeeze(-1)
            baseline = 0.0
            for alt in range(5):
                v = u.clone()
                v[..., agent] = alt
                baseline = baseline + probs[..., agent, alt] * loss.q_values(td, v)[..., agent, alt]
            want[..., agent] = taken - baseline
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_the_td_lambda_advantage_is_the_return_minus_the_same_counterfactual_baseline():
    """``advantage_value="td_lambda"``: ``A_a = G^λ_a − Σ_u' π_a(u') Q(s, (u_−a, u'))[u']``, the critic's TD(λ)
    targets in place of its ``Q(s, u)``; the baseline, the targets and the critic's loss are those of the paper's
    advantage (the same networks), on a [2, 3, 4] batch."""
    env = envs.make_env("navigation", num_envs=2, seed=0)
    td = _batch(env, (2, 3, 4), seed=3)
    out = {}
    for value in ("q", "td_lambda"):
        torch.manual_seed(0)
        loss = build("coma", env, hidden_sizes=(16,), frames_per_batch=8, advantage_value=value).loss
        batch = td.clone()
        torch.manual_seed(1)  # the same sampled next actions where the sequence ends
        out[value] = (loss(batch), batch["agents", "advantage"], loss)
    (l_q, adv_q, loss_q), (l_r, adv_r, _) = out["q"], out["td_lambda"]
    with torch.no_grad():
        u = td["agents", "action"]
        q_taken = loss_q.gather(loss_q.q_values(td, u), u)
        torch.manual_seed(1)
        targets = loss_q.value_targets(td.clone())
    torch.testing.assert_close(adv_r, adv_q - q_taken + targets, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(l_r["loss_critic"], l_q["loss_critic"])
    assert not torch.allclose(adv_r, adv_q)


def test_td_lambda_targets_follow_the_recursion_with_an_episode_end_inside_the_sequence():
    """``G_t = r_t + γ V_{t+1}`` where the episode ends (0 when terminated) or the sequence does, else
    ``r_t + γ [(1 − λ) V_{t+1} + λ G_{t+1}]``, with ``V_{t+1} = Q'(s_{t+1}, u_{t+1})[u_{t+1,a}]`` from the target
    critic at the next step's taken action; [2, 6] sequences with an episode terminated at t = 2 and at t = 5 (the
    steps whose next action would be sampled), gamma 0.9, lambda 0.7."""
    env = envs.make_env("navigation", num_envs=2, seed=0)
    parts = build("coma", env, hidden_sizes=(16,), frames_per_batch=12, gamma=0.9, td_lambda=0.7)
    loss = parts.loss
    td = _batch(env, (2, 6), seed=1)
    for t in (2, 5):
        td["next", "done"][:, t] = True
        td["next", "terminated"][:, t] = True
    got = loss.value_targets(td)  # [2, 6, n]
    with torch.no_grad():
        u = td["agents", "action"]
        r = td["next", "reward"]  # [2, 6, 1]
        want = torch.zeros_like(got)
        for b in range(2):
            g_next = None
            for t in reversed(range(6)):
                if t in (2, 5):  # terminated: no bootstrap
                    g = r[b, t].expand(3)
                else:
                    v = loss.q_values(td["next"][b, t], u[b, t + 1], target=True).gather(
                        -1, u[b, t + 1, :, None]).squeeze(-1)
                    g = r[b, t] + 0.9 * ((1 - 0.7) * v + 0.7 * g_next)
                want[b, t] = g
                g_next = g
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_the_clipped_objective_and_advantage_standardisation_follow_their_formulas():
    """``clip_epsilon``: ``−mean(min(ρ Â, clip(ρ, 1 ± ε) Â))`` with ``ρ = π(u) / π_old(u)`` from the stored
    log-probabilities; ``normalize_advantage``: ``Â = (A − mean A) / std A`` over the batch; the plain COMA loss is
    ``−mean(A log π(u))``. Checked on a [2, 3] batch whose old log-probabilities are off by known amounts."""
    torch.manual_seed(0)
    env = envs.make_env("navigation", num_envs=2, seed=0)
    td = _batch(env, (2, 3), seed=2)
    losses = {}
    for clip, norm in ((None, False), (0.2, True)):
        torch.manual_seed(0)  # the same networks
        loss = build("coma", env, hidden_sizes=(16,), frames_per_batch=6, clip_epsilon=clip,
                     normalize_advantage=norm).loss
        with torch.no_grad():
            logits = loss.actor_network(td.clone())["agents", "logits"]
        log_prob = torch.log_softmax(logits, -1).gather(-1, td["agents", "action"][..., None]).squeeze(-1)
        shift = torch.linspace(-0.5, 0.5, log_prob.numel()).reshape(log_prob.shape)  # ρ = exp(-shift): some clip
        td["agents", "action_log_prob"] = log_prob + shift
        out = loss(td)
        adv = td["agents", "advantage"]
        if clip is None:
            want = -(adv * log_prob).mean()
        else:
            a_hat = (adv - adv.mean()) / (adv.std() + 1e-8)
            rho = torch.exp(-shift)
            want = -torch.minimum(rho * a_hat, rho.clamp(0.8, 1.2) * a_hat).mean()
        torch.testing.assert_close(out["loss_actor"], want, rtol=1e-5, atol=1e-6)
        losses[clip] = out["loss_actor"]
    assert not torch.isclose(losses[None], losses[0.2])


def test_standardised_rewards_feed_the_critic_and_live_in_the_losss_state_dict():
    """``standardise_rewards``: the team reward of a processed batch has mean 0 and std 1 (its first batch), and the
    running statistics are in the loss's ``state_dict`` (so checkpoints keep them)."""
    env = envs.make_env("navigation", num_envs=4, seed=0)
    parts = build("coma", env, hidden_sizes=(8,), frames_per_batch=100, standardise_rewards=True)
    with torch.no_grad():
        batch = parts.process_batch(env.rollout(25, parts.exploration_policy))
    r = batch["next", "reward"]
    assert abs(r.mean().item()) < 1e-4 and abs(r.std(unbiased=False).item() - 1.0) < 1e-3
    state = parts.loss.state_dict()
    assert state["reward_standardiser.mean"].item() < -0.5  # navigation's rewards are negative distances
    assert state["reward_standardiser.count"].item() == 100


def test_the_critic_ignores_an_agents_own_action_in_its_own_row():
    torch.manual_seed(0)
    env = envs.make_env("navigation", num_envs=2, seed=0)
    loss = build("coma", env, hidden_sizes=(16,), frames_per_batch=8).loss
    td = _batch(env, (5,))
    u = td["agents", "action"]
    v = u.clone()
    v[:, 1] = (v[:, 1] + 1) % 5
    q_u, q_v = loss.q_values(td, u), loss.q_values(td, v)
    torch.testing.assert_close(q_u[:, 1], q_v[:, 1])
    assert not torch.allclose(q_u[:, 0], q_v[:, 0])  # the others' rows see agent 1's action


def test_the_agent_specific_critic_reads_each_agents_own_observation_in_its_own_row():
    """``critic_input="agent_specific"``: changing agent 0's observation changes agent 0's row of Q(s, u_−a, ·) and
    no other (the state and actions held fixed); the state-only critic ignores observations."""
    torch.manual_seed(0)
    env = envs.make_env("navigation", num_envs=2, seed=0)
    td = _batch(env, (5,))
    other = td.clone()
    other["agents", "observation"][:, 0] += 1.0
    for critic_input, rows_that_change in (("agent_specific", [0]), ("state", [])):
        loss = build("coma", env, hidden_sizes=(16,), frames_per_batch=8, critic_input=critic_input).loss
        q, q2 = loss.q_values(td, td["agents", "action"]), loss.q_values(other, td["agents", "action"])
        changed = [a for a in range(3) if not torch.allclose(q[:, a], q2[:, a])]
        assert changed == rows_that_change, critic_input


@pytest.mark.parametrize("field, value, message", [
    ("td_lambda", 1.5, r"td_lambda must be a number in \[0, 1\]"),
    ("target_update", 0, "target_update must be a float in"),
    ("target_update", 1.5, "target_update must be a float in"),
    ("entropy_coeff", -1.0, "entropy_coeff must be a finite number >= 0"),
    ("agent_net", "lstm", "agent_net must be one of"),
    ("clip_epsilon", 0.0, r"clip_epsilon must be a number in \(0, 1\) or None"),
    ("clip_epsilon", 1.0, r"clip_epsilon must be a number in \(0, 1\) or None"),
    ("critic_input", "joint", "critic_input must be one of"),
    ("standardise_rewards", 1, "standardise_rewards must be a bool"),
    ("advantage_value", "return", "advantage_value must be one of"),
])
def test_bad_fields_are_refused_with_the_field_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        marl_trl.default_config("coma", **{field: value})


def test_several_groups_and_continuous_actions_are_refused_before_training():
    with pytest.raises(ValueError, match="single agent group"):
        marl_trl.train("coma", env="simple_tag", total_frames=40, progress=False, logger=None)
    with pytest.raises(ValueError, match="continuous actions"):
        marl_trl.train("coma", env="navigation", env_kwargs={"continuous_actions": True}, total_frames=40,
                       progress=False, logger=None)


@pytest.mark.parametrize("agent_net", ["mlp", "gru"])
def test_trains_checkpoints_and_resumes(agent_net, tmp_path):
    run = dict(env="navigation", num_envs=8, frames_per_batch=200, minibatch_size=100, hidden_sizes=(8,),
               agent_net=agent_net, eval_episodes=4, heldout_episodes=8, progress=False, logger=None, preset=None)
    first = marl_trl.train("coma", total_frames=400, log_dir=tmp_path, **run)
    resumed = marl_trl.train("coma", total_frames=600, resume=first.checkpoint,
                             **{k: run[k] for k in ("eval_episodes", "heldout_episodes", "progress", "logger")})
    assert [h["frames"] for h in resumed.history] == [200, 400, 600]
    assert {"loss/loss_actor", "loss/loss_critic", "loss/loss_entropy", "loss/entropy"} <= set(resumed.history[-1])


@pytest.mark.slow
def test_coma_reaches_the_two_step_optimum():
    """The two-step game (optimum 8; VDN's additive values stop at 7): greedy return of COMA over seeds 0-4, 10k
    frames each. Measured over seeds 0-9 (benchmarks: 20k frames): 8 in 8 seeds, 7 in 2."""
    returns = [marl_trl.train("coma", env="two_step", seed=s, num_envs=64, frames_per_batch=256, minibatch_size=256,
                              total_frames=10_240, eval_episodes=64, progress=False, logger=None).eval_return
               for s in range(5)]
    assert all(r in (7.0, 8.0) for r in returns), returns
    assert sum(returns) / len(returns) >= 7.5, returns
