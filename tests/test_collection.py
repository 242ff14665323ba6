"""Collection backends of ``marl_trl.train``: one in-process ``Collector``, TorchRL's multi-process collectors and
Ray; weight sync, exact frame counts, per-worker episode returns, checkpoints across backends, worker failures, the
device path and bad input."""

from __future__ import annotations

import importlib.util
import math
import os
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import Transform

import marl_trl
from marl_trl import envs
from marl_trl.algorithms import build, default_config
from marl_trl.checkpoint import load_checkpoint
from marl_trl.compat import torchrl_version
from marl_trl.evaluation.episodes import RunningReturns
from marl_trl.trainer.collection import WORKER_KEY, Collection, WorkerEnv, WorkerReturns, check_backend, make_collection
from marl_trl.trainer.collection import _ReportingEnv as ReportingEnv
from marl_trl.trainer.training import TIMING_KEYS

#: multi-process and Ray runs are bounded in time: a hang fails the test instead of the CI job
pytestmark = pytest.mark.timeout(300)

#: a tiny off-policy run: 2 batches of 160 frames (16 env rows, 10 steps each)
TINY = dict(env="navigation", total_frames=320, num_envs=16, frames_per_batch=160, batch_size=32, buffer_size=640,
            updates_per_batch=2, hidden_sizes=(16,), eval_episodes=8, heldout_episodes=16, progress=False,
            logger=None, preset=None)


def strip(history):
    return [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in history]


# ------------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("collector, workers, num_envs, fpb, error, match", [
    ("threads", None, 16, 160, ValueError, "collector must be one of"),
    ("multisync", 0, 16, 160, ValueError, "num_workers must be an int >= 1, got 0"),
    ("multiasync", -1, 16, 160, ValueError, "num_workers must be an int >= 1"),
    ("multisync", True, 16, 160, ValueError, "num_workers must be an int >= 1"),
    ("multisync", 2.0, 16, 160, ValueError, "num_workers must be an int >= 1"),
    ("single", 2, 16, 160, ValueError, "num_workers=2 needs collector="),
    ("multisync", 3, 16, 160, ValueError, "num_envs=16 must split evenly over num_workers=3"),
    ("multisync", 2, 16, 100, ValueError, "frames_per_batch=100 must be a multiple of num_envs=16"),
])
def test_bad_backends_are_refused_with_what_to_change(collector, workers, num_envs, fpb, error, match):
    with pytest.raises(error, match=match):
        check_backend(collector, workers, num_envs, fpb)


def test_ray_without_ray_installed_names_the_extra(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        check_backend("ray", 2, 16, 160)


def test_bad_backends_are_refused_before_anything_is_built():
    with pytest.raises(ValueError, match="collector must be one of"):
        marl_trl.train("vdn", collector="threads", **TINY)
    with pytest.raises(ValueError, match="needs a registered env name or a zero-argument factory"):
        marl_trl.train("vdn", **{**TINY, "env": envs.make_env("navigation", num_envs=16), "num_envs": None},
                       collector="multisync")


# --------------------------------------------------------------------------------------------- in-process
@pytest.mark.parametrize("name", ["vdn", "mappo"])
def test_an_explicit_cpu_device_runs_the_copy_and_sync_path_and_reproduces_the_default(name):
    """``device="cpu"`` collects with a copy of the policy kept current by weight sync (the path of a GPU learner);
    on the CPU it must reproduce the shared-policy default exactly, exploration schedule included."""
    kw = {**TINY, "num_epochs": 1, "minibatch_size": 80} if name == "mappo" else TINY
    kw = {k: v for k, v in kw.items() if not (name == "mappo" and k in ("batch_size", "buffer_size",
                                                                         "updates_per_batch"))}
    shared = marl_trl.train(name, **kw)
    copied = marl_trl.train(name, device="cpu", **kw)
    assert strip(copied.history) == strip(shared.history)
    assert copied.eval_return == shared.eval_return


def test_worker_returns_split_rows_by_their_stamp_and_keep_running_sums_per_worker():
    """Batches of one step from two workers, interleaved as an asynchronous collector yields them: every 2-step
    episode spans two batches, and each worker's sums must match a tracker that saw that worker alone."""
    env = envs.make_env("two_step", num_envs=2, seed=0)
    rollouts = [TransformedEnv(envs.make_env("two_step", num_envs=2, seed=s), _Stamp(s)).rollout(
        4, break_when_any_done=False) for s in (0, 1)]  # [rows=2, T=4]: two episodes per row
    tracker, reference = WorkerReturns(env), [RunningReturns(env) for _ in rollouts]
    ended = 0
    for t in range(4):
        for w, rollout in enumerate(rollouts):
            step = rollout[:, t:t + 1]
            got = tracker.update(step)
            assert got == reference[w].update(step)
            ended += len(got["agents"])
    assert ended == 8
    both = torch.cat(rollouts, 0)  # a synchronous batch: both workers' rows
    assert len(WorkerReturns(env).update(both)["agents"]) == 8


class _Stamp(Transform):
    def __init__(self, w):
        super().__init__(in_keys=[], out_keys=[WORKER_KEY])
        self.w = w

    def _call(self, td):
        return td.set(WORKER_KEY, torch.full(td.batch_size, self.w))

    def _reset(self, td, td_reset):
        return td_reset.set(WORKER_KEY, torch.full(td_reset.batch_size, self.w))

    def transform_observation_spec(self, spec):
        from torchrl.data import Unbounded
        spec[WORKER_KEY] = Unbounded(shape=spec.shape, dtype=torch.int64)
        return spec


def test_a_worker_env_is_seeded_per_worker_and_stamped():
    a, b = (WorkerEnv(worker=w, seed=10, name="navigation", num_envs=3)() for w in (0, 1))
    ra, rb = a.reset(), b.reset()
    assert ra[WORKER_KEY].tolist() == [0, 0, 0] and rb[WORKER_KEY].tolist() == [1, 1, 1]
    assert torch.equal(ra["state"], envs.make_env("navigation", num_envs=3, seed=10).reset()["state"])
    assert not torch.equal(ra["state"], rb["state"])


# ------------------------------------------------------------------------------------------- multi-process
def _vdn_on_two_workers():
    """A small VDN's parts and a ``multisync`` collection of 3 batches of 160 frames from 2 workers x 8 envs."""
    env = envs.make_env("navigation", num_envs=16, seed=0)
    parts = build("vdn", env, default_config("vdn", frames_per_batch=160, hidden_sizes=(16,)))
    collection = make_collection("multisync", env, lambda w: WorkerEnv(worker=w, seed=0, name="navigation",
                                                                        num_envs=8),
                                 parts.exploration_policy, frames_per_batch=160, total_frames=480, num_workers=2,
                                 learner_device="cpu")
    return parts, collection


def _greedy_share(batch) -> float:
    q, a = batch["agents", "action_value"].argmax(-1), batch["agents", "action"]
    return float((q == (a.argmax(-1) if a.shape != q.shape else a)).float().mean())


def test_multisync_workers_act_with_the_weights_and_buffers_sent_after_each_update():
    """Exploration off after the first batch: every later action the workers take is the greedy one."""
    parts, collection = _vdn_on_two_workers()
    greedy = []
    try:
        for batch in collection:
            assert batch.shape == (16, 10) and set(batch[WORKER_KEY][:, 0].tolist()) == {0, 1}
            greedy.append(_greedy_share(batch))
            parts.exploration_module.eps.fill_(0.0)
            collection.sync(parts.exploration_policy)
            assert collection.lag(batch) == {}
    finally:
        collection.shutdown()
    assert greedy[0] < 0.5 and greedy[1:] == [1.0, 1.0]


def test_multisync_workers_see_new_weights_only_when_sent_where_torchrl_has_atomic_sync():
    """torchrl 0.15's atomic shared-memory scheme (marl_trl.compat): a change to the collector's copy of the policy
    reaches the workers at ``sync`` and not before; on 0.14 (no such option) the workers read those weights in place."""
    parts, collection = _vdn_on_two_workers()
    collect_policy = collection.collector.policy  # the CPU copy the workers are fed from
    greedy = []
    try:
        for i, batch in enumerate(collection):
            greedy.append(_greedy_share(batch))
            if i == 0:  # exploration off in the collector's own copy, not sent
                for module in collect_policy.modules():
                    if hasattr(module, "eps"):
                        module.eps.fill_(0.0)
            elif i == 1:
                parts.exploration_module.eps.fill_(0.0)
                collection.sync(parts.exploration_policy)
    finally:
        collection.shutdown()
    if torchrl_version() >= (0, 15):
        assert greedy[0] < 0.5 and greedy[1] < 0.5 and greedy[2] == 1.0
    else:
        assert greedy[0] < 0.5 and greedy[1] == 1.0 and greedy[2] == 1.0


def test_multisync_trains_every_frame_once_checkpoints_and_resumes_on_another_backend(tmp_path):
    first = marl_trl.train("vdn", collector="multisync", num_workers=2, log_dir=tmp_path, **TINY)
    assert [h["frames"] for h in first.history] == [160, 320]
    assert load_checkpoint(first.checkpoint)["frames"] == 320
    resumed = marl_trl.train("vdn", total_frames=640, resume=first.checkpoint, collector="multiasync",
                             num_workers=2, progress=False, logger=None, eval_episodes=8, heldout_episodes=16)
    assert [h["frames"] for h in resumed.history] == [160, 320, 480, 640]
    assert strip(resumed.history[:2]) == strip(first.history)
    assert all(math.isfinite(h["loss/loss"]) for h in resumed.history)


# one algorithm per update path (CI time: every case starts two worker processes): on-policy minibatches (MAPPO;
# COMA shares the path), off-policy replay with a continuous actor and several critics (MASAC; MADDPG runs on
# the asynchronous backend below), recurrent sequences (QMIX with GRU agents)
@pytest.mark.parametrize("name, kwargs", [
    ("mappo", dict(num_epochs=1, minibatch_size=80)),
    ("masac", dict(env_kwargs={"continuous_actions": True})),
    ("qmix", dict(env="memory", agent_net="gru", gru_hidden=8, num_envs=16, frames_per_batch=192,
                  total_frames=384, batch_size=48, buffer_size=768)),
])
def test_every_family_trains_on_the_multi_process_collector(name, kwargs):
    run = {**TINY, **kwargs}
    if name == "mappo":
        run = {k: v for k, v in run.items() if k not in ("batch_size", "buffer_size", "updates_per_batch")}
    result = marl_trl.train(name, collector="multisync", num_workers=2, **run)
    fpb = run["frames_per_batch"]
    assert [h["frames"] for h in result.history] == [fpb, 2 * fpb]
    losses = {k: v for k, v in result.history[-1].items() if k.startswith("loss/loss")}
    assert losses and all(map(math.isfinite, losses.values())), losses


@pytest.mark.parametrize("name, kwargs", [("qmix", {}), ("mappo", dict(num_epochs=1, minibatch_size=80)),
                                          ("maddpg", dict(env_kwargs={"continuous_actions": True}))])
def test_multiasync_logs_a_bounded_policy_lag(name, kwargs):
    run = {**TINY, **kwargs, "total_frames": 1600}
    if name == "mappo":
        run = {k: v for k, v in run.items() if k not in ("batch_size", "buffer_size", "updates_per_batch")}
    result = marl_trl.train(name, collector="multiasync", num_workers=2, **run)
    assert [h["frames"] for h in result.history] == [160 * i for i in range(1, 11)]
    lags = [h["perf/policy_lag_max"] for h in result.history]
    # a worker starts its next batch as soon as it delivers one, and applies new weights between batches: a
    # frame's weights are at most about 2 x num_workers updates old (TorchRL's per-frame version tags)
    assert all(0 <= lag <= 5 for lag in lags) and max(lags) >= 1, lags
    assert all(h["perf/policy_lag"] <= h["perf/policy_lag_max"] for h in result.history)
    # each worker's rows keep their own running returns: navigation's episodes end after 25 steps of a worker
    returns = [h["train/episode_return"] for h in result.history if "train/episode_return" in h]
    assert returns and all(-200 < r < 0 for r in returns), returns


class _Explode(Transform):
    def __init__(self):
        super().__init__()
        self.steps = 0

    def _step(self, tensordict, next_tensordict):
        self.steps += 1
        if self.steps > 25:
            raise RuntimeError("the simulator exploded at step 26")
        return next_tensordict


def _exploding_env():
    return TransformedEnv(envs.make_env("navigation", num_envs=8), _Explode())


def test_a_worker_error_is_read_only_once_written_whole(tmp_path):
    # the learner polls the folder while a worker may be writing: a half-written report must not be read as the error
    collection = Collection("multiasync", None, shared=False, learner_device="cpu", error_dir=str(tmp_path))
    (tmp_path / "worker1.txt.tmp").write_text("RuntimeErr")  # worker 1 still writing
    assert collection.worker_errors() == []
    reporter = SimpleNamespace(error_file=str(tmp_path / "worker0.txt"))
    try:
        raise RuntimeError("the simulator exploded")
    except RuntimeError as exc:
        ReportingEnv._report(reporter, exc)
    (worker, text), = collection.worker_errors()
    assert worker == 0 and text.startswith("RuntimeError: the simulator exploded\n\nTraceback")
    assert sorted(os.listdir(tmp_path)) == ["worker0.txt", "worker1.txt.tmp"]  # renamed into place, no tmp left


@pytest.mark.parametrize("collector", ["multisync", "multiasync"])
def test_a_dying_worker_raises_its_own_error_and_the_last_checkpoint_stays_intact(collector, tmp_path, request):
    if collector == "multisync":
        request.getfixturevalue("spawn_workers")  # one case starts its workers as a user's run does (spawn)
    # every worker explodes at its 26th step; whichever reports first is named
    with pytest.raises(RuntimeError, match=rf"collector worker [01] \({collector}\) failed with RuntimeError: "
                                           r"the simulator exploded at step 26"):
        marl_trl.train("vdn", **{**TINY, "env": _exploding_env, "num_envs": None, "total_frames": 1600},
                       collector=collector, num_workers=2, log_dir=tmp_path, checkpoint_every=160)
    saved = load_checkpoint(tmp_path / "checkpoint.pt")
    assert saved["frames"] in (160, 320) and saved["algorithm"] == "vdn"


# ---------------------------------------------------------------------------------------------------- Ray
def test_ray_collects_on_a_local_cluster_and_trains():
    result = marl_trl.train("vdn", collector="ray", num_workers=2, **TINY)
    assert [h["frames"] for h in result.history] == [160, 320]
    assert math.isfinite(result.history[-1]["loss/loss"])
    import ray

    assert not ray.is_initialized()  # the run started its local instance and shut it down


def test_weights_tensordict_holds_the_exploration_schedule():
    parts = build("vdn", envs.make_env("navigation", num_envs=2), default_config("vdn", hidden_sizes=(8,)))
    keys = ["/".join(k) for k in TensorDict.from_module(parts.exploration_policy).keys(True, True)]
    assert any(k.endswith("eps") for k in keys)


def test_gpu_check_exits_cleanly_with_a_message_on_a_machine_without_a_gpu():
    import subprocess
    import sys
    from pathlib import Path

    gpu = torch.cuda.is_available()  # a GPU machine runs a short version of the whole check instead
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.py"
    args = ["--steps", "2", "--frames", "4800", "3200"] if gpu else []
    out = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert ("agree=True" if gpu else "no CUDA GPU on this machine") in out.stdout
