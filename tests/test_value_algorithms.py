"""IQL, VDN and QMIX built from TorchRL parts: losses, target updates, policies, registry checks, the trainer flow."""

from __future__ import annotations

import dataclasses
import pickle
import re

import numpy as np
import pytest
import torch
from marl_trl.envs.core.base import BatchedCore, GroupInfo
from marl_trl.envs.torchrl_env import MultiAgentCoreEnv
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ExcludeTransform, TransformedEnv
from torchrl.objectives import HardUpdate, SoftUpdate

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import (
    ALGORITHMS,
    AlgorithmSpec,
    QLearningConfig,
    QMIXConfig,
    build,
    check_compatible,
    default_config,
    list_algorithms,
    make_optimizer,
    sum_losses,
)
from marl_trl.transforms import TeamReward

VALUE_ALGORITHMS = sorted(n for n, s in ALGORITHMS.items() if issubclass(s.config_cls, QLearningConfig))
def tiny(name: str) -> dict:
    """Small nets (these tests check wiring, not learning): narrow agents and, where the algorithm has one, mixer."""
    fields = {f.name for f in dataclasses.fields(ALGORITHMS[name].config_cls)}
    return dict(hidden_sizes=(16,), **({"mixing_embed_dim": 4} if "mixing_embed_dim" in fields else {}))


def nav(num_envs: int = 4, **kw):
    return envs.make_env("navigation", num_envs=num_envs, seed=0, **kw)


def collected_batch(parts, env, steps: int = 5):
    """A short exploration rollout, processed and flattened as the trainer stores it."""
    return parts.process_batch(env.rollout(steps, parts.exploration_policy, break_when_any_done=False)).reshape(-1)


def target_params(loss):
    """(source, target) parameter TensorDicts of the loss's delayed value network."""
    if hasattr(loss, "local_value_network_params"):
        return loss.local_value_network_params, loss.target_local_value_network_params
    return loss.value_network_params, loss.target_value_network_params


def max_diff(a, b) -> float:
    return max((x - y).abs().max().item() for x, y in zip(a.values(True, True), b.values(True, True), strict=True))


def test_value_algorithms_are_registered():
    assert {"iql", "vdn", "qmix"} <= set(list_algorithms())
    assert VALUE_ALGORITHMS == ["cw_qmix", "iql", "ow_qmix", "qmix", "qplex", "qtran", "vdn"]
    for name in VALUE_ALGORITHMS:
        spec = ALGORITHMS[name]
        assert spec.action_spaces == {"discrete"} and not spec.on_policy and not spec.multi_group
    qmix_needs = ALGORITHMS["qmix"].needs_state
    assert qmix_needs(QMIXConfig(mixer_input="state")) and not qmix_needs(QMIXConfig()) and not ALGORITHMS[
        "vdn"].needs_state


# ----------------------------------------------------------------------------------------------------------- losses
@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_loss_is_finite_and_reaches_every_parameter(name):
    torch.manual_seed(0)
    env = nav()
    parts = build(name, env, **tiny(name))
    batch = collected_batch(parts, env)
    assert batch.batch_size == torch.Size([4 * 5])
    out = parts.loss(batch)
    loss_keys = [k for k in out.keys() if k.startswith("loss")]
    assert loss_keys == list(parts.loss_keys)
    assert loss_keys == {"qtran": ["loss_td", "loss_opt", "loss_nopt"], "ow_qmix": ["loss_central", "loss_qmix"],
                         "cw_qmix": ["loss_central", "loss_qmix"]}.get(name, ["loss"])
    total = sum_losses(out, parts.loss_keys)
    assert total.shape == () and torch.isfinite(total)
    total.backward()
    named = [(n, p) for n, p in parts.loss.named_parameters() if p.requires_grad]
    assert named and len(named) == len(list(parts.parameters()))
    for n, p in named:
        assert p.grad is not None, f"{name}: no gradient reached {n}"
        assert torch.isfinite(p.grad).all(), f"{name}: non-finite gradient in {n}"
    assert any(p.grad.abs().sum() > 0 for _, p in named)
    if name in ("iql", "qmix", "vdn"):  # TorchRL's DQNLoss / QMixerLoss
        assert "td_error" in batch.keys()  # written for prioritised replay


@pytest.mark.parametrize("name", ["qmix", "ow_qmix", "cw_qmix"])
def test_two_layer_hypernetworks_keep_qmix_monotonic_and_learn(name):
    """``hypernet_layers=2``: the mixer's weight hypernetworks get a hidden layer; Q_tot stays non-decreasing in every
    agent's utility (its gradient w.r.t. them is >= 0 in any state) and the hidden layers get gradients."""
    from marl_trl.nn.mixers import DeepHyperQMixer

    torch.manual_seed(0)
    mixer = DeepHyperQMixer(state_shape=(12,), mixing_embed_dim=4, n_agents=3, hypernet_embed=16, device="cpu")
    q = torch.randn(64, 3, 1, requires_grad=True)
    mixer.mix(q, torch.randn(64, 12) * 3).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()
    env = nav()
    parts = build(name, env, hypernet_layers=2, hypernet_embed=16, **tiny(name))
    sum_losses(parts.loss(collected_batch(parts, env)), parts.loss_keys).backward()
    hidden = {n: p.grad for n, p in parts.loss.named_parameters() if n.endswith(("hyper_w_1.0.weight",
                                                                                 "hyper_w_final.0.weight"))}
    assert len(hidden) == 2 and all(g is not None and g.abs().sum() > 0 for g in hidden.values()), hidden.keys()
    assert not any("hyper_w_1.0" in n for n, _ in build(name, env, **tiny(name)).loss.named_parameters())


def test_a_two_layer_hypernetwork_run_resumes_from_its_checkpoint(tmp_path):
    run = dict(env="navigation", hypernet_layers=2, hypernet_embed=8, num_envs=8, frames_per_batch=96, batch_size=48,
               buffer_size=960, updates_per_batch=2, eval_episodes=4, heldout_episodes=8, progress=False,
               **tiny("qmix"))
    first = marl_trl.train("qmix", log_dir=tmp_path, total_frames=192, checkpoint_every=96, **run)
    resumed = marl_trl.train("qmix", total_frames=288, resume=first.checkpoint, progress=False, eval_episodes=4,
                             heldout_episodes=8)
    assert resumed.config.hypernet_layers == 2 and resumed.history[:2] == first.history
    assert [h["frames"] for h in resumed.history] == [96, 192, 288]


@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_process_batch_adds_team_reward_and_drops_policy_outputs(name):
    env = nav()
    parts = build(name, env, n_steps=1, **tiny(name))  # one-step rewards: the team mean as collected
    batch = collected_batch(parts, env)
    stored = set(batch.keys(True))
    assert ("agents", "action_value") not in stored and ("agents", "chosen_action_value") not in stored
    if name == "iql":
        assert ("next", "reward") not in batch.keys(True)
    else:
        torch.testing.assert_close(batch["next", "reward"], batch["next", "agents", "reward"].mean(-2))
        assert batch["next", "reward"].shape == (20, 1) and batch["next", "done"].shape == (20, 1)


def test_iql_targets_are_per_agent():
    parts = build("iql", nav(), **tiny("iql"))
    keys = parts.loss.tensor_keys
    assert (keys.reward, keys.done, keys.terminated) == (("agents", "reward"), ("agents", "done"),
                                                         ("agents", "terminated"))
    assert parts.loss.value_estimator.gamma == pytest.approx(marl_trl.default_config("iql").gamma)


def test_team_reward_spec_when_appended_to_env():
    env = TransformedEnv(nav(num_envs=2), TeamReward("agents", reduction="sum"))
    assert "reward" in env.reward_keys and ("agents", "reward") in env.reward_keys
    assert env.full_reward_spec["reward"].shape == (2, 1)
    td = env.rollout(2)
    torch.testing.assert_close(td["next", "reward"], td["next", "agents", "reward"].sum(-2))
    with pytest.raises(ValueError, match="reduction"):
        TeamReward("agents", reduction="max")


# --------------------------------------------------------------------------------------------------- target updates
@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_hard_target_update_copies_every_period(name):
    torch.manual_seed(0)
    env = nav()
    parts = build(name, env, target_update=2, lr=1e-2, **tiny(name))
    assert isinstance(parts.target_updater, HardUpdate)
    opt = make_optimizer(parts)
    source, target = target_params(parts.loss)
    assert max_diff(source, target) == 0.0  # targets start as copies
    sum_losses(parts.loss(collected_batch(parts, env))).backward()
    opt.step()
    assert max_diff(source, target) > 0.0
    parts.target_updater.step()
    assert max_diff(source, target) > 0.0  # first of two updates: no copy yet
    parts.target_updater.step()
    assert max_diff(source, target) == 0.0  # second: copied


@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_soft_target_update_moves_targets_by_tau(name):
    torch.manual_seed(0)
    env = nav()
    parts = build(name, env, target_update=0.25, lr=1e-2, **tiny(name))
    assert isinstance(parts.target_updater, SoftUpdate)
    opt = make_optimizer(parts)
    sum_losses(parts.loss(collected_batch(parts, env))).backward()
    opt.step()
    source, target = target_params(parts.loss)
    before = max_diff(source, target)
    parts.target_updater.step()
    assert max_diff(source, target) == pytest.approx(0.75 * before, rel=1e-4)


# ---------------------------------------------------------------------------------------------- policies, exploration
@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_greedy_policy_rolls_out_and_is_deterministic(name):
    env = nav()
    parts = build(name, env, **tiny(name))
    td = env.rollout(5, parts.policy)
    action = td["agents", "action"]
    assert action.shape == (4, 5, 3) and action.dtype == torch.int64
    assert ((action >= 0) & (action < 5)).all()
    again = parts.policy(td[:, 0].exclude(("agents", "action")))
    torch.testing.assert_close(again["agents", "action"], action[:, 0])
    pickle.loads(pickle.dumps(parts.exploration_policy))  # multi-process collectors pickle the policy
    pickle.loads(pickle.dumps(parts.process_batch))


def test_epsilon_anneals_with_frames_and_explores_per_agent():
    torch.manual_seed(0)
    env = nav(num_envs=64)
    parts = build("qmix", env, eps_init=1.0, eps_end=0.1, eps_anneal_frames=100, **tiny("qmix"))
    egreedy = parts.exploration_module
    td = env.reset()
    greedy = parts.policy(td.clone())["agents", "action"]
    explored = parts.exploration_policy(td.clone())["agents", "action"]
    assert (explored != greedy).float().mean() > 0.5  # eps = 1: about 4/5 of the actions differ
    egreedy.step(50)
    assert egreedy.eps.item() == pytest.approx(0.55)
    egreedy.step(1000)
    assert egreedy.eps.item() == pytest.approx(0.1)


@pytest.mark.parametrize("share_params,agent_id", [(False, False), (False, True), (True, False)])
def test_network_variants_build_and_train(share_params, agent_id):
    torch.manual_seed(0)
    env = nav()
    # TD(0) without double Q: the targets depend on the target networks only, which stay put
    parts = build("qmix", env, share_params=share_params, agent_id=agent_id, hidden_sizes=(), mixing_embed_dim=4,
                  lr=1e-2, double_q=False, n_steps=1)
    batch = collected_batch(parts, env)
    opt = make_optimizer(parts)
    start = [p.detach().clone() for p in parts.parameters()]
    before = sum_losses(parts.loss(batch.clone())).item()
    for _ in range(20):  # the target network stays put (no target update): a regression on a fixed batch
        opt.zero_grad()
        sum_losses(parts.loss(batch.clone())).backward()
        opt.step()
    after = sum_losses(parts.loss(batch.clone())).item()
    assert np.isfinite(before) and after < 0.2 * before, (before, after)  # measured: 0.013-0.017 * before
    still = [i for i, (a, b) in enumerate(zip(start, parts.parameters(), strict=True)) if torch.equal(a, b.detach())]
    assert still == [], f"parameters {still} never moved"


def test_make_optimizer_follows_the_config():
    parts = build("vdn", nav(), optimizer="rmsprop", lr=1e-3, **tiny("vdn"))
    opt = make_optimizer(parts)
    assert isinstance(opt, torch.optim.RMSprop) and opt.param_groups[0]["lr"] == 1e-3
    assert isinstance(make_optimizer(parts, dataclasses.replace(parts.config, optimizer="adam")), torch.optim.Adam)


@pytest.mark.parametrize("optimizer", ["adam", "rmsprop"])
def test_the_multi_tensor_optimiser_steps_to_the_same_bits_as_the_per_tensor_loop(optimizer):
    """make_optimizer asks for foreach=True (faster on CPU); the parameters it reaches must equal, bit for bit,
    those of PyTorch's default per-tensor loop on CPU, so earlier runs reproduce."""
    env = nav()
    parts = build("qmix", env, optimizer=optimizer, lr=1e-2, **tiny("qmix"))
    batch = collected_batch(parts, env)
    twin = build("qmix", env, optimizer=optimizer, lr=1e-2, **tiny("qmix"))
    twin.loss.load_state_dict(parts.loss.state_dict())
    start = {n: q.detach().clone() for n, q in parts.loss.named_parameters()}
    cls = torch.optim.Adam if optimizer == "adam" else torch.optim.RMSprop
    kwargs = {} if optimizer == "adam" else {"alpha": 0.99, "eps": 1e-5}
    opts = [make_optimizer(parts), cls(list(twin.parameters()), lr=1e-2, foreach=False, **kwargs)]
    assert opts[0].defaults["foreach"] is True
    for _ in range(5):
        for p, opt in zip((parts, twin), opts, strict=True):
            opt.zero_grad()
            sum_losses(p.loss(batch.clone())).backward()
            opt.step()
    ours = dict(parts.loss.named_parameters())
    assert [n for n, q in twin.loss.named_parameters() if not torch.equal(ours[n], q)] == []
    assert any(not torch.equal(ours[n], q) for n, q in start.items())  # the steps did move the parameters


# ------------------------------------------------------------------------------------------------ registry and config
class TwoGroupCore(BatchedCore):
    """A minimal two-group core: only its layout matters here."""

    name = "two_groups"

    def __init__(self, num_envs: int = 1, seed: int | None = None) -> None:
        super().__init__(num_envs, seed, max_steps=2)
        self._set_groups(GroupInfo("red", ("red_0", "red_1"), obs_dim=2, n_actions=3),
                         GroupInfo("blue", ("blue_0",), obs_dim=2, n_actions=3))
        self.state_dim = 2

    def _reset_rows(self, idx):
        pass

    def _advance(self, actions):
        rewards = {"red": np.zeros((self.num_envs, 2)), "blue": np.zeros((self.num_envs, 1))}
        return rewards, np.zeros(self.num_envs, dtype=bool)

    def observe(self):
        return {"red": np.zeros((self.num_envs, 2, 2)), "blue": np.zeros((self.num_envs, 1, 2))}

    def global_state(self):
        return np.zeros((self.num_envs, 2))


def test_continuous_actions_are_refused_naming_group_space_and_fitting_algorithms(monkeypatch):
    env = nav(continuous_actions=True)
    continuous = sorted(n for n, s in ALGORITHMS.items() if "continuous" in s.action_spaces)
    message = rf"qmix supports \['discrete'\].*group 'agents' has continuous.*fit: {re.escape(str(continuous))}"
    with pytest.raises(ValueError, match=message):
        check_compatible("qmix", env)
    monkeypatch.setitem(ALGORITHMS, "cont_algo", AlgorithmSpec(
        name="cont_algo", config_cls=QMIXConfig, builder=None, action_spaces=frozenset({"continuous"})))
    with pytest.raises(ValueError, match=re.escape(f"algorithms that fit: {sorted(continuous + ['cont_algo'])}")):
        build("qmix", env)  # refused before anything is built


@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_several_groups_are_refused(name):
    env = MultiAgentCoreEnv(TwoGroupCore(num_envs=2))
    with pytest.raises(ValueError, match=r"single agent group.*\['red', 'blue'\]"):
        check_compatible(name, env)


def test_qmix_without_a_state_mixes_on_the_joint_observations_unless_told_to_read_the_state(caplog):
    env = TransformedEnv(nav(), ExcludeTransform("state"))
    with caplog.at_level("INFO", logger="marl_trl.algorithms.qmix"):
        parts = build("qmix", env, **tiny("qmix"))
    assert parts.loss.mixer_network.in_keys == [("agents", "chosen_action_value"), ("agents", "observation")]
    assert any("no root 'state'" in r.getMessage() for r in caplog.records)
    # auto: the state where there is one
    assert build("qmix", nav(), **tiny("qmix")).loss.mixer_network.in_keys[-1] == "state"
    assert build("qmix", nav(), mixer_input="observations", **tiny("qmix")).loss.mixer_network.in_keys[-1] == (
        "agents", "observation")
    with pytest.raises(ValueError, match=r"told to condition on a global 'state'.*mixer_input='observations'"):
        build("qmix", env, mixer_input="state", **tiny("qmix"))
    check_compatible("vdn", env)
    check_compatible("iql", env)


def test_unknown_algorithm_lists_the_registered_ones():
    with pytest.raises(ValueError, match=rf"unknown algorithm 'qmixx'.*{re.escape(str(list_algorithms()))}"):
        build("qmixx", nav())
    with pytest.raises(ValueError, match="unknown algorithm"):
        default_config("nope")


def test_unknown_override_is_a_type_error_listing_fields():
    with pytest.raises(TypeError, match=r"\['learning_rate'\].*valid fields.*'lr'"):
        default_config("qmix", learning_rate=1e-3)
    with pytest.raises(TypeError, match="learning_rate"):
        build("iql", nav(), config=default_config("iql"), learning_rate=1e-3)


@pytest.mark.parametrize("field,value", [
    ("lr", 0.0), ("lr", -1e-3), ("lr", float("nan")), ("gamma", 1.5), ("gamma", -0.1), ("eps_init", 1.2),
    ("eps_end", -0.1), ("batch_size", 0), ("buffer_size", 10), ("target_update", 1.0), ("target_update", 0),
    ("target_update", True), ("hidden_sizes", (64, 0)), ("optimizer", "sgd"), ("loss_function", "huber"),
    ("max_grad_norm", 0.0), ("share_params", 1), ("eps_anneal_frames", 0), ("mixing_embed_dim", 0),
    ("hypernet_layers", 3), ("hypernet_layers", True), ("hypernet_embed", 0),
])
def test_nonsense_config_is_a_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field if field != "buffer_size" else "batch_size"):
        default_config("qmix", **{field: value})


def test_eps_end_above_eps_init_is_refused_and_configs_are_frozen():
    with pytest.raises(ValueError, match="eps_end"):
        QMIXConfig(eps_init=0.1, eps_end=0.5)
    cfg = default_config("vdn", hidden_sizes=[32, 32])
    assert cfg.hidden_sizes == (32, 32)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lr = 1.0  # type: ignore[misc]


# -------------------------------------------------------------------------------------------------- trainer flow
@pytest.mark.parametrize("name", VALUE_ALGORITHMS)
def test_trainer_flow_two_iterations(name):
    """Exactly the loop the trainer runs: Collector -> process_batch -> buffer -> loss -> clip -> step -> updates."""
    torch.manual_seed(0)
    env = nav(num_envs=8)
    parts = build(name, env, frames_per_batch=80, batch_size=32, buffer_size=1_000, updates_per_batch=3,
                  eps_anneal_frames=1_000, target_update=2, **tiny(name))
    cfg = parts.config
    collector = Collector(env, parts.exploration_policy, frames_per_batch=cfg.frames_per_batch,
                          total_frames=2 * cfg.frames_per_batch,
                          auto_register_policy_transforms=False)  # no recurrent state: no InitTracker needed
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size), batch_size=cfg.batch_size)
    optimizer = make_optimizer(parts, cfg)
    before = [p.detach().clone() for p in parts.parameters()]
    iterations = 0
    for batch in collector:
        assert batch.numel() == cfg.frames_per_batch
        buffer.extend(parts.process_batch(batch).reshape(-1))
        for _ in range(cfg.updates_per_batch):
            loss_td = parts.loss(buffer.sample())
            loss = sum(v for k, v in loss_td.items() if k.startswith("loss"))
            optimizer.zero_grad()
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(list(parts.parameters()), cfg.max_grad_norm)
            assert torch.isfinite(loss) and torch.isfinite(grad_norm)
            optimizer.step()
            parts.target_updater.step()
        parts.exploration_module.step(batch.numel())
        iterations += 1
    collector.shutdown()
    assert iterations == 2 and len(buffer) == 2 * cfg.frames_per_batch
    assert parts.exploration_module.eps.item() == pytest.approx(1.0 - 0.95 * 160 / 1_000, abs=1e-5)
    assert any((p - b).abs().max() > 0 for p, b in zip(parts.parameters(), before, strict=True))
