"""OU exploration, groups held fixed to a checkpoint or a scripted policy, MADDPG critics over other groups' actions,
n-step value targets and the MAPPO critic inputs."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build
from marl_trl.algorithms.groups import is_fixed
from marl_trl.algorithms.qlearning import td_steps
from marl_trl.algorithms.registry import group_policy_from_checkpoint
from marl_trl.checkpoint import POLICY_PLACEHOLDER, load_checkpoint
from marl_trl.objectives import JointDDPGLoss
from marl_trl.transforms import NStepReturns

SMALL = dict(hidden_sizes=(16,))
RUN = dict(total_frames=200, num_envs=10, frames_per_batch=100, eval_episodes=10, heldout_episodes=100, progress=False,
           hidden_sizes=(16,))
PPO_RUN = dict(RUN, num_epochs=2, minibatch_size=50)
DDPG_RUN = dict(RUN, batch_size=16, buffer_size=1000, updates_per_batch=2)


def rollout(env, policy, steps):
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return env.rollout(steps, policy, break_when_any_done=False)


# ------------------------------------------------------------------------------------------------------ OU noise
def test_ou_noise_is_correlated_in_time_restarts_each_episode_and_stays_in_bounds():
    env = envs.make_env("navigation", num_envs=64, seed=0, continuous_actions=True)
    parts = build("maddpg", env, noise="ou", sigma_init=1.0, sigma_end=1.0, **SMALL)
    assert parts.env_transform is not None
    td = rollout(TransformedEnv(env, parts.env_transform), parts.exploration_policy, 50)  # two episodes
    with torch.no_grad():
        noise = td["agents", "action"] - parts.policy(td.clone())["agents", "action"]
    lag1 = torch.corrcoef(torch.stack([noise[:, 1:24].flatten(), noise[:, 2:25].flatten()]))[0, 1]
    assert lag1 > 0.6  # theta 0.15: ~0.85 before clipping; Gaussian noise would give ~0
    steps = td["_ou_steps_agents"][..., 0]  # [B, T]
    assert (steps[:, 0] == 1).all() and (steps[:, 25] == 1).all() and (steps[:, 24] == 25).all()
    assert (td["agents", "action"].abs() <= 0.1 + 1e-6).all()
    stored = parts.process_batch(td)
    assert not any("_ou_" in str(k) or "is_init" in str(k) for k in stored.keys(True, True))


def test_gaussian_noise_is_uncorrelated_and_needs_no_env_transform():
    env = envs.make_env("navigation", num_envs=64, seed=0, continuous_actions=True)
    parts = build("maddpg", env, sigma_init=0.3, sigma_end=0.3, **SMALL)
    assert parts.env_transform is None
    td = rollout(env, parts.exploration_policy, 25)
    with torch.no_grad():
        noise = td["agents", "action"] - parts.policy(td.clone())["agents", "action"]
    lag1 = torch.corrcoef(torch.stack([noise[:, :-1].flatten(), noise[:, 1:].flatten()]))[0, 1]
    assert abs(float(lag1)) < 0.15


def test_maddpg_with_ou_noise_trains_and_resumes_through_the_trainer(tmp_path):
    first = marl_trl.train("maddpg", env="navigation", env_kwargs={"continuous_actions": True}, noise="ou",
                           log_dir=tmp_path, **DDPG_RUN)
    assert load_checkpoint(first.checkpoint)["config"]["noise"] == "ou"
    resumed = marl_trl.train("maddpg", total_frames=300, resume=first.checkpoint, progress=False, eval_episodes=10)
    assert [h["frames"] for h in resumed.history] == [100, 200, 300]


@pytest.mark.parametrize("overrides,match", [({"noise": "pink"}, "noise must be one of"),
                                             ({"ou_theta": 0.0}, "ou_theta must be a number in"),
                                             ({"critic_actions": "some"}, "critic_actions must be one of")])
def test_nonsense_ddpg_exploration_fields_are_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        marl_trl.default_config("maddpg", **overrides)


# ------------------------------------------------------------------------------------------------ fixed groups
class Stay(torch.nn.Module):
    def forward(self, obs):
        return torch.zeros(obs.shape[:-1], dtype=torch.long)


def stay(group: str = "agents") -> TensorDictModule:
    return TensorDictModule(Stay(), in_keys=[(group, "observation")], out_keys=[(group, "action")])


def test_is_fixed_recognises_random_checkpoints_and_modules():
    assert is_fixed("random") and is_fixed("runs/x/checkpoint.pt") and is_fixed(stay())
    assert not is_fixed("mappo") and not is_fixed("maddpg")


@pytest.mark.parametrize("name", ["mappo", "maddpg"])
def test_a_group_held_to_a_scripted_policy_acts_as_scripted_and_does_not_learn(name):
    env = envs.make_env("simple_tag", num_envs=8, seed=0)
    parts = build({"adversaries": name, "agents": stay()}, env, **SMALL)
    assert list(parts.loss) == ["adversaries"]
    td = rollout(env, parts.exploration_policy, 5)
    assert (td["agents", "action"] == 0).all()


def test_a_group_held_to_a_checkpoint_plays_that_checkpoints_policy(tmp_path):
    trained = marl_trl.train("mappo", env="simple_tag", log_dir=tmp_path / "sp", **PPO_RUN)
    path = str(tmp_path / "sp" / "checkpoint.pt")
    env = envs.make_env("simple_tag", num_envs=16, seed=3)
    prey = group_policy_from_checkpoint(path, env, "agents")
    assert prey.out_keys[-1] == ("agents", "action") or ("agents", "action") in prey.out_keys
    assert all(not p.requires_grad for p in prey.parameters())
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        ours = prey(td.clone())["agents", "action"]
        theirs = trained.policy(td.clone())["agents", "action"]
    assert torch.equal(ours, theirs)
    result = marl_trl.train({"adversaries": "mappo", "agents": path}, env="simple_tag", log_dir=tmp_path / "vs",
                            **PPO_RUN)
    assert list(result.parts.loss) == ["adversaries"]
    assert load_checkpoint(result.checkpoint)["config"]["group_algorithms"]["agents"] == path


def test_a_scripted_group_is_checkpointed_as_a_placeholder_and_resumes_only_when_given_again(tmp_path):
    plan = {"adversaries": "mappo", "agents": stay()}
    first = marl_trl.train(plan, env="simple_tag", log_dir=tmp_path, **PPO_RUN)
    assert load_checkpoint(first.checkpoint)["config"]["group_algorithms"]["agents"] == POLICY_PLACEHOLDER
    with pytest.raises(ValueError, match="held to a policy object.*pass the same per-group mapping again"):
        marl_trl.train("mappo", resume=first.checkpoint, total_frames=300, progress=False)
    resumed = marl_trl.train(plan, resume=first.checkpoint, total_frames=300, progress=False, eval_episodes=10)
    assert resumed.history[-1]["frames"] == 300


@pytest.mark.parametrize("entry,error,match", [
    (stay("adversaries"), ValueError, r"writes \[\('adversaries', 'action'\)\], not \('agents', 'action'\)"),
    ("missing/checkpoint.pt", ValueError, "does not exist"),
    (3, TypeError, "a checkpoint path \\(.pt\\) or a TorchRL policy module"),
])
def test_bad_fixed_entries_say_what_was_expected(entry, error, match):
    env = envs.make_env("simple_tag", num_envs=2, seed=0)
    with pytest.raises(error, match=match):
        build({"adversaries": "mappo", "agents": entry}, env, **SMALL)


def test_a_checkpoint_of_another_env_layout_is_refused_for_a_fixed_group(tmp_path):
    marl_trl.train("mappo", env="simple_tag", env_kwargs={"num_good": 2}, log_dir=tmp_path, **PPO_RUN)
    env = envs.make_env("simple_tag", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="layout"):
        build({"adversaries": "mappo", "agents": str(tmp_path / "checkpoint.pt")}, env, **SMALL)


# ------------------------------------------------------------------------------- MADDPG critics over all groups
@pytest.mark.parametrize("continuous", [False, True], ids=["discrete", "continuous"])
def test_maddpg_critic_reads_every_groups_actions_and_targets_use_their_target_actors(continuous):
    env = envs.make_env("simple_tag", num_envs=4, seed=0, continuous_actions=continuous)
    parts = build("maddpg", env, **SMALL)
    adv = parts.loss["adversaries"]
    assert isinstance(adv, JointDDPGLoss) and ("agents", "action") in adv.value_network.in_keys
    batch = parts.process_batch(rollout(env, parts.exploration_policy, 4)).reshape(-1)
    calls = []
    original = adv.next_actors["agents"]

    def spy(td):
        calls.append(td.batch_size)
        return original(td)

    adv.next_actors = {"agents": spy}
    sample = batch.clone()
    sample["next", "agents", "action"] = torch.full_like(sample["agents", "action"], 99)  # must be overwritten
    out = adv(sample)
    assert calls == [sample.batch_size] and torch.isfinite(out["loss_value"])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        loss = parts.loss["agents"]
        with loss.target_actor_network_params.to_module(loss.actor_network):
            expected = loss.actor_network(sample["next"].clone())["agents", "action"]
    torch.testing.assert_close(sample["next", "agents", "action"], expected)
    group_only = build("maddpg", env, critic_actions="group", **SMALL).loss["adversaries"]
    assert ("agents", "action") not in group_only.value_network.in_keys


def test_maddpg_against_a_fixed_group_uses_its_policy_for_the_next_actions():
    env = envs.make_env("simple_tag", num_envs=4, seed=0)
    parts = build({"adversaries": "maddpg", "agents": stay()}, env, **SMALL)
    sample = parts.process_batch(rollout(env, parts.exploration_policy, 3)).reshape(-1)
    parts.loss["adversaries"](sample)
    assert (sample["next", "agents", "action"] == 0).all()


# ------------------------------------------------------------------------------------------------ n-step targets
def test_n_step_returns_sum_discounted_rewards_within_episodes_and_shift_flags():
    T = 6
    done = torch.tensor([[0, 0, 1, 0, 0, 0]], dtype=torch.bool)[..., None]
    term = torch.tensor([[0, 0, 1, 0, 0, 0]], dtype=torch.bool)[..., None]
    td = TensorDict({"next": {"reward": torch.arange(1.0, T + 1)[None, :, None], "done": done, "terminated": term,
                              "obs": torch.arange(float(T))[None]}}, batch_size=[1, T])
    out = NStepReturns(2, gamma=0.9)(td)
    assert out["next", "reward"].flatten().tolist() == pytest.approx([1 + 0.9 * 2, 2 + 0.9 * 3, 3, 4 + 0.9 * 5,
                                                                      5 + 0.9 * 6, 6])
    assert out["steps_to_next_obs"].flatten().tolist() == [2, 2, 1, 2, 2, 1]
    # step 1 bootstraps from the terminal step 2: its flag moved with "next"
    assert out["next", "terminated"].flatten().tolist() == [False, True, True, False, False, False]
    assert NStepReturns(1, gamma=0.9)(td) is td
    with pytest.raises(ValueError, match="n_steps must be an int >= 1"):
        NStepReturns(0, gamma=0.9)


@pytest.mark.parametrize("name", ["iql", "vdn", "qmix"])
def test_value_targets_follow_n_steps(name):
    env = envs.make_env("navigation", num_envs=4, seed=0)
    parts = build(name, env, n_steps=3, **SMALL)
    batch = parts.process_batch(rollout(env, parts.exploration_policy, 30))
    reward_key = ("next", "agents", "reward") if name == "iql" else ("next", "reward")
    assert batch["steps_to_next_obs"].shape == batch[reward_key].shape
    assert batch["steps_to_next_obs"].max() == 3
    out = parts.loss(batch.reshape(-1))
    out["loss"].backward()
    assert torch.isfinite(out["loss"])


@pytest.mark.parametrize("changes, steps", [({}, 8), ({"n_steps": 1}, 1), ({"td_lambda": 0.6}, 1)])
def test_default_targets_are_8_step_returns_unless_td_lambda(changes, steps):
    # n_steps=None: 8-step TD(0) targets; with td_lambda (alone: no n_steps needed) the TD(lambda) sequences
    env = envs.make_env("navigation", num_envs=4, seed=0)
    cfg = marl_trl.default_config("qmix", hidden_sizes=(16,), **changes)
    assert cfg.n_steps == changes.get("n_steps") and td_steps(cfg) == steps
    parts = build("qmix", env, cfg)
    batch = parts.process_batch(rollout(env, parts.exploration_policy, 30))
    assert batch.get("steps_to_next_obs", torch.ones(1, dtype=torch.long)).max() == steps


# ------------------------------------------------------------------------------------------- MAPPO critic inputs
@pytest.mark.parametrize("critic_input,in_keys", [
    ("state", ["state"]), ("observations", [("agents", "observation")]),
    ("agent_specific", [("agents", "observation"), "state"])])
def test_mappo_critic_inputs(critic_input, in_keys):
    env = envs.make_env("navigation", num_envs=4, seed=0)
    parts = build("mappo", env, critic_input=critic_input, **SMALL)
    critic = parts.loss["agents"].critic_network
    assert critic.in_keys == in_keys
    batch = parts.process_batch(rollout(env, parts.exploration_policy, 5))
    assert batch["agents", "state_value"].shape == (4, 5, 3, 1)
    out = parts.loss["agents"](batch.reshape(-1))
    (out["loss_critic"] + out["loss_objective"]).backward()
    assert all(p.grad is not None for p in critic.parameters())
    with pytest.raises(ValueError, match="critic_input must be one of"):
        marl_trl.default_config("mappo", critic_input="everything")


def test_a_checkpoint_whose_networks_do_not_fit_its_config_is_a_clear_error(tmp_path):
    from marl_trl.checkpoint import save_checkpoint

    result = marl_trl.train("mappo", env="navigation", critic_input="state", log_dir=tmp_path, **PPO_RUN)
    ckpt = load_checkpoint(result.checkpoint)
    ckpt["config"]["critic_input"] = "agent_specific"  # e.g. a checkpoint from before the default changed
    save_checkpoint(tmp_path / "edited.pt", {k: v for k, v in ckpt.items() if k not in ("format", "version")})
    with pytest.raises(ValueError, match=r"stored networks of 'mappo' \(group 'agents'\) do not fit"):
        marl_trl.evaluate(str(tmp_path / "edited.pt"), episodes=4)
    with pytest.raises(ValueError, match="do not fit"):
        marl_trl.train("mappo", resume=str(tmp_path / "edited.pt"), total_frames=300, progress=False)
