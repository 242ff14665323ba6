"""Policies to keep (issue 37): policy files (``TrainResult.save_policy``, ``marl_trl.load_policy``,
``marl-trl export``), checkpoints without the replay buffer (``save_replay=False``), the exploration an evaluation
reports, and a recurrent policy on an env that does not carry its hidden state."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

import marl_trl
from marl_trl.algorithms import policy_from_checkpoint
from marl_trl.checkpoint import load_checkpoint

TINY = dict(total_frames=200, num_envs=10, frames_per_batch=100, batch_size=16, buffer_size=1000,
            updates_per_batch=2, hidden_sizes=(16,), eval_episodes=10, heldout_episodes=20, progress=False)
TINY_ON_POLICY = dict(total_frames=200, num_envs=10, frames_per_batch=100, num_epochs=2, minibatch_size=50,
                      hidden_sizes=(16,), eval_episodes=10, heldout_episodes=20, progress=False)
GRU = dict(env="memory", agent_net="gru", gru_hidden=8, num_envs=8, frames_per_batch=96, total_frames=96,
           eval_episodes=8, heldout_episodes=8, progress=False)
RUNS = {
    "qmix": dict(env="navigation", **TINY),
    "mappo": dict(env="navigation", **TINY_ON_POLICY),
    "vdn-gru": dict(batch_size=48, buffer_size=960, updates_per_batch=1, **GRU),
}


def rollout(policy, env, seed=9, steps=8):
    """A greedy rollout of ``policy`` on ``env`` seeded ``seed``: the same actions give the same rollout."""
    env.set_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(steps, policy, break_when_any_done=False)


def actions(policy, env, seed=9):
    """The greedy actions of ``policy`` along a rollout of ``env`` seeded ``seed``."""
    return rollout(policy, env, seed)["agents", "action"]


def float_outputs(policy, env, seed=9) -> list[torch.Tensor]:
    """What ``policy`` computes besides its actions (Q-values, logits) along a rollout of ``env`` seeded ``seed``."""
    td = rollout(policy, env, seed)
    return [td[k] for k in policy.out_keys if k[0] != "next" and td[k].is_floating_point()]


def fresh_env(name: str, num_envs: int = 64, policy=None):
    env = marl_trl.make_env(name, num_envs=num_envs, seed=0)
    return marl_trl.recurrent_env(env, policy) if policy is not None else env


@pytest.fixture(scope="module")
def qmix_run(tmp_path_factory):
    """A tiny off-policy run with a checkpoint (its replay buffer holds 200 transitions)."""
    return marl_trl.train("qmix", log_dir=tmp_path_factory.mktemp("qmix"), **RUNS["qmix"])


# ------------------------------------------------------------------------------------------------ policy files
@pytest.mark.parametrize("run", sorted(RUNS))
def test_a_policy_file_rebuilds_the_greedy_policy_on_a_fresh_env(run, tmp_path):
    algorithm = run.split("-")[0]
    result = marl_trl.train(algorithm, log_dir=tmp_path / "run", **RUNS[run])
    env_name = RUNS[run]["env"]
    path = result.save_policy(tmp_path / "policy.pt")
    loaded = marl_trl.load_policy(path, marl_trl.make_env(env_name, num_envs=2, seed=3))
    env = fresh_env(env_name, policy=result.policy)
    want = actions(result.policy, env)
    torch.testing.assert_close(actions(loaded, env), want, rtol=0, atol=0)
    torch.testing.assert_close(float_outputs(loaded, env), float_outputs(result.policy, env), rtol=0, atol=0)
    fresh = marl_trl.build(algorithm, env, result.config).policy  # untrained weights compute other values
    assert not torch.allclose(float_outputs(fresh, env)[0], float_outputs(result.policy, env)[0])
    stored = torch.load(path, weights_only=True)
    assert stored["format"] == "marl-trl-policy" and stored["algorithm"] == algorithm
    assert stored["env_name"] == env_name and stored["config"]["hidden_sizes"] == result.config.hidden_sizes
    assert not {"buffer", "optimizer", "losses"} & set(stored)
    assert not any("target" in k for k in stored["policy"]), "target networks are no part of the greedy policy"


def test_a_policy_file_is_a_fraction_of_an_off_policy_checkpoint(qmix_run, tmp_path):
    path = qmix_run.save_policy(tmp_path / "policy.pt")
    ckpt_bytes, policy_bytes = Path(qmix_run.checkpoint).stat().st_size, path.stat().st_size
    assert "buffer" in load_checkpoint(qmix_run.checkpoint)
    assert policy_bytes < ckpt_bytes / 5, (policy_bytes, ckpt_bytes)


def test_load_policy_of_a_checkpoint_is_its_greedy_policy_and_refuses_another_layout(qmix_run, tmp_path):
    env = fresh_env("navigation")
    want = actions(qmix_run.policy, env)
    torch.testing.assert_close(actions(marl_trl.load_policy(qmix_run.checkpoint, env), env), want, rtol=0, atol=0)
    run_folder = Path(qmix_run.checkpoint).parent  # the run's folder, as marl_trl.render takes it
    torch.testing.assert_close(actions(marl_trl.load_policy(run_folder, env), env), want, rtol=0, atol=0)
    with pytest.raises(ValueError, match="holds no checkpoint.pt"):
        marl_trl.load_policy(tmp_path, env)
    path = qmix_run.save_policy(tmp_path / "policy.pt")
    four_agents = marl_trl.make_env("navigation", n_agents=4)
    with pytest.raises(ValueError, match=r"layout \{'agents': \[3, 8.*this env has \{'agents': \[4, 8.*"
                                         r"marl_trl.make_env\('navigation'"):
        marl_trl.load_policy(path, four_agents)
    with pytest.raises(ValueError, match="trained on an env with layout"):
        marl_trl.load_policy(qmix_run.checkpoint, four_agents)
    with pytest.raises(TypeError, match="env must be a TorchRL EnvBase"):
        marl_trl.load_policy(path, "navigation")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="neither a marl-trl policy file .* nor a checkpoint .*format tag is None"):
        marl_trl.load_policy(other, env)
    (tmp_path / "bad.pt").write_bytes(b"not a file torch wrote")
    with pytest.raises(ValueError, match="truncated or corrupt"):
        marl_trl.load_policy(tmp_path / "bad.pt", env)


def test_policy_from_checkpoint_takes_a_path(qmix_run):
    env = fresh_env("navigation")
    by_path, parts = policy_from_checkpoint(qmix_run.checkpoint, env)
    by_dict, _ = policy_from_checkpoint(load_checkpoint(qmix_run.checkpoint), env)
    assert parts.name == "qmix" and parts.config == qmix_run.config
    torch.testing.assert_close(actions(by_path, env), actions(qmix_run.policy, env), rtol=0, atol=0)
    torch.testing.assert_close(actions(by_path, env), actions(by_dict, env), rtol=0, atol=0)
    with pytest.raises(ValueError, match="does not exist"):
        policy_from_checkpoint(str(qmix_run.checkpoint) + ".missing", env)


def test_cli_export_writes_the_policy_of_a_run_folder_or_checkpoint(qmix_run, tmp_path, capsys):
    from marl_trl.cli import main

    env = fresh_env("navigation")
    want = actions(qmix_run.policy, env)
    for source in (qmix_run.log_dir, qmix_run.checkpoint):
        out = tmp_path / f"policy-{len(str(source))}.pt"
        assert main(["export", str(source), "--out", str(out)]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert len(lines) == 1 and json.loads(lines[0]) == {"policy": str(out), "bytes": out.stat().st_size}
        torch.testing.assert_close(actions(marl_trl.load_policy(out, env), env), want, rtol=0, atol=0)
    with pytest.raises(SystemExit) as exit_info:
        main(["export", str(tmp_path), "--out", str(tmp_path / "p.pt")])
    assert exit_info.value.code == 2 and "holds no checkpoint.pt" in capsys.readouterr().err


# --------------------------------------------------------------------------------- checkpoints without replay
def test_save_replay_false_leaves_the_buffer_out_and_resume_says_it_starts_empty(qmix_run, tmp_path, caplog):
    lean = marl_trl.train("qmix", log_dir=tmp_path, save_replay=False, **RUNS["qmix"])
    full_ckpt, lean_ckpt = load_checkpoint(qmix_run.checkpoint), load_checkpoint(lean.checkpoint)
    assert "buffer" in full_ckpt and "buffer" not in lean_ckpt and lean_ckpt["save_replay"] is False
    assert Path(lean.checkpoint).stat().st_size < 0.5 * Path(qmix_run.checkpoint).stat().st_size
    torch.testing.assert_close(lean_ckpt["losses"], full_ckpt["losses"])  # the same run, only the buffer left out
    with caplog.at_level("INFO", logger="marl_trl.trainer"):
        resumed = marl_trl.train("qmix", total_frames=300, resume=lean.checkpoint, progress=False)
    said = [r.getMessage() for r in caplog.records if "replay buffer starts empty" in r.getMessage()]
    assert len(said) == 1 and "save_replay=False" in said[0]
    assert [h["frames"] for h in resumed.history] == [100, 200, 300] and resumed.history[:2] == lean.history
    assert any(k.startswith("loss/loss") for k in resumed.history[-1]), "it updates from its refilled buffer"
    caplog.clear()
    with caplog.at_level("INFO", logger="marl_trl.trainer"):
        marl_trl.train("qmix", total_frames=300, resume=qmix_run.checkpoint, progress=False)
    assert not [r for r in caplog.records if "replay buffer" in r.getMessage()]


@pytest.mark.parametrize("bad", ["no", 0, None])
def test_save_replay_must_be_a_bool(bad):
    with pytest.raises(TypeError, match=f"save_replay must be a bool.*got {bad!r}"):
        marl_trl.RunConfig(save_replay=bad)


# ----------------------------------------------------------------------------------- the exploration reported
def test_evaluation_reports_the_exploration_really_used(qmix_run):
    """A greedy Q-policy asked for ``"random"`` acts greedily, and the result says ``"deterministic"`` with a note;
    its ε-greedy policy and a stochastic actor do sample, and report ``"random"``."""
    q = qmix_run.policy
    greedy = marl_trl.evaluate(q, "navigation", episodes=20, seed=5)
    asked = marl_trl.evaluate(q, "navigation", episodes=20, seed=5, exploration="random")
    assert asked["mean"] == greedy["mean"]
    assert asked["exploration"] == "deterministic" and "exploration='random'" in asked["exploration_note"]
    assert "exploration_note" not in greedy and greedy["exploration"] == "deterministic"
    given = marl_trl.evaluate(q, marl_trl.make_env("navigation", num_envs=20), episodes=20, seed=5,
                              exploration="mode")
    assert given["exploration"] == "deterministic" and "exploration='mode'" in given["exploration_note"]
    eps = marl_trl.evaluate(qmix_run.parts.exploration_policy, "navigation", episodes=20, seed=5,
                            exploration="random")
    assert eps["exploration"] == "random" and "exploration_note" not in eps
    ppo = marl_trl.train("mappo", env="navigation", log_dir=False, **TINY_ON_POLICY)
    sampled = marl_trl.evaluate(ppo.policy, "navigation", episodes=20, seed=5, exploration="random")
    assert sampled["exploration"] == "random" and "exploration_note" not in sampled
    final = marl_trl.train("vdn", env="navigation", log_dir=False, eval_exploration="random", **TINY)
    assert final.heldout["exploration"] == "deterministic" and "exploration_note" in final.heldout


# ------------------------------------------------------------------------------- recurrent policies, rollout
@pytest.mark.parametrize("algorithm", ["vdn", "mappo"])
def test_rollout_of_a_gru_policy_names_recurrent_env_as_the_fix(algorithm):
    extra = dict(batch_size=48, buffer_size=960, updates_per_batch=1) if algorithm == "vdn" else dict(
        num_epochs=1, minibatch_size=48)
    result = marl_trl.train(algorithm, log_dir=False, **GRU, **extra)
    env = marl_trl.make_env("memory", num_envs=4, seed=0)
    with pytest.raises(ValueError, match=r"wrap it with marl_trl\.recurrent_env\(env, policy\)"):
        env.rollout(25, result.policy)
    rollout = marl_trl.recurrent_env(env, result.policy).rollout(25, result.policy, break_when_any_done=False)
    assert rollout["agents", "rnn_hidden"].shape == (4, 25, 2, 8)
