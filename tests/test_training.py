"""The trainer, checkpoints, evaluation and CLI: smoke runs, reproducibility, resume, bad input."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import marl_trl
from marl_trl.checkpoint import load_checkpoint
from marl_trl.evaluation.protocol import HELDOUT_EPISODES, HELDOUT_SEED
from marl_trl.trainer.training import TIMING_KEYS

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(total_frames=200, num_envs=10, frames_per_batch=100, batch_size=16, buffer_size=1000,
            updates_per_batch=2, hidden_sizes=(16,), eval_episodes=10, heldout_episodes=100, progress=False)
#: the on-policy counterparts of the replay fields in TINY
TINY_ON_POLICY = dict(num_epochs=2, minibatch_size=50)


def tiny(algorithm: str, **changes) -> dict:
    """TINY with only the config fields ``algorithm`` has (replay fields for off-policy, epochs for on-policy)."""
    fields = {f.name for f in dataclasses.fields(marl_trl.default_config(algorithm))}
    run = {k: v for k, v in {**TINY, **TINY_ON_POLICY, **changes}.items()
           if k in fields or k in ("total_frames", "num_envs", "eval_episodes", "heldout_episodes", "progress")}
    return run


def loss_terms(record: dict) -> dict:
    return {k: v for k, v in record.items() if k.startswith("loss/loss")}


def strip_timing(history):
    return [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in history]


class Snapshot:
    """A training callback that keeps a copy of the parameters after iteration 1."""

    def __init__(self) -> None:
        self.params: list[torch.Tensor] = []

    def __call__(self, record, run) -> None:
        if record["iteration"] == 1:
            self.params = [p.detach().clone() for p in run.parts.parameters()]

    def moved(self, parts) -> bool:
        """Whether iteration 2's updates changed every trained network (a learner that never steps fails)."""
        return all(not torch.equal(a, b.detach()) for a, b in zip(self.params, parts.parameters()) if a.numel() > 1)


@pytest.mark.parametrize("algorithm", marl_trl.list_algorithms())
def test_every_algorithm_trains_two_iterations_on_navigation(algorithm, tmp_path):
    snap = Snapshot()
    result = marl_trl.train(algorithm, env="navigation", log_dir=tmp_path, callback=snap,
                            **tiny(algorithm, heldout_episodes=HELDOUT_EPISODES))  # the default held-out protocol
    assert [h["frames"] for h in result.history] == [100, 200]
    assert all(loss_terms(h) and all(map(math.isfinite, loss_terms(h).values())) for h in result.history)
    assert snap.params and snap.moved(result.parts)
    # the reported figures are what the returned policy gets on the held-out episodes, paired with the baselines
    held = result.heldout
    assert (held["episodes"], held["seed"]) == (HELDOUT_EPISODES, HELDOUT_SEED) != (10, 123)
    again = marl_trl.evaluate(result.policy, env="navigation", episodes=held["episodes"], seed=held["seed"])
    assert again["mean"] == pytest.approx(result.eval_return, abs=1e-5)
    assert result.normalized_score == pytest.approx(again["normalized_score"], abs=1e-6)
    base = marl_trl.evaluation.baselines.baseline_returns("navigation", HELDOUT_EPISODES, HELDOUT_SEED)
    assert (held["random"], held["oracle"]) == (base["random"], base["oracle"])
    assert result.normalized_score == pytest.approx((held["mean"] - base["random"]) / (base["oracle"] - base["random"]))
    assert (tmp_path / "checkpoint.pt").is_file() and (tmp_path / "learning_curve.png").is_file()
    assert (tmp_path / "logs" / "scalars" / "eval" / "episode_return.csv").is_file()
    td = marl_trl.make_env("navigation", num_envs=2).rollout(3, result.policy)
    assert td["agents", "action"].shape == (2, 3, 3)


@pytest.mark.parametrize("algorithm", marl_trl.list_algorithms())
def test_every_algorithm_trains_on_wrapped_mpe2_simple_spread(algorithm):
    simple_spread = marl_trl.mpe2_module("simple_spread")
    env = marl_trl.wrap_pettingzoo(simple_spread.parallel_env(N=3, max_cycles=25))
    snap = Snapshot()
    result = marl_trl.train(algorithm, env=env, callback=snap, **tiny(algorithm, num_envs=1, total_frames=50,
                                                                      frames_per_batch=25, eval_episodes=2))
    assert [h["frames"] for h in result.history] == [25, 50]
    assert snap.params and snap.moved(result.parts)
    assert result.normalized_score is None
    assert marl_trl.evaluate(result.policy, env=env, episodes=2, seed=HELDOUT_SEED)["mean"] == pytest.approx(
        result.eval_return, abs=1e-5)


@pytest.mark.parametrize(("algorithm", "env_kwargs"), [("qmix", {}), ("masac", {"continuous_actions": True})])
def test_same_seed_same_history(algorithm, env_kwargs):
    # MASAC's TanhNormal actors go through softplus/atanh kernels whose last bit depends on the CPU's vector ISA
    # (README, reproducibility): on one machine a seed still gives the same run, history and weights
    a, b, c = (marl_trl.train(algorithm, env="navigation", env_kwargs=env_kwargs, seed=seed, **tiny(algorithm))
               for seed in (3, 3, 4))
    assert strip_timing(a.history) == strip_timing(b.history)
    assert strip_timing(a.history) != strip_timing(c.history)
    assert all(torch.equal(p, q) for p, q in zip(a.policy.parameters(), b.policy.parameters(), strict=True))


def test_resume_continues_the_run(tmp_path):
    first = marl_trl.train("vdn", env="navigation", log_dir=tmp_path, checkpoint_every=100,
                           **{**TINY, "total_frames": 200})
    ckpt = load_checkpoint(first.checkpoint)
    assert ckpt["frames"] == 200
    resumed = marl_trl.train("vdn", env="navigation", total_frames=400, resume=first.checkpoint, progress=False,
                             eval_episodes=10)
    assert [h["frames"] for h in resumed.history] == [100, 200, 300, 400]
    assert resumed.history[:2] == first.history
    eps = [h["train/epsilon"] for h in resumed.history]
    assert eps == sorted(eps, reverse=True) and eps[2] < eps[1]


def test_resume_rejects_other_algorithm_and_corrupt_files(tmp_path):
    result = marl_trl.train("iql", env="navigation", log_dir=tmp_path, **TINY)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="algorithm 'iql'"):
        marl_trl.train("qmix", env="navigation", total_frames=400, resume=result.checkpoint, progress=False)
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(Path(result.checkpoint).read_bytes()[:500])
    with pytest.raises(ValueError, match="truncated or corrupt"):
        marl_trl.train("iql", total_frames=400, resume=bad, progress=False)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="not a marl-trl checkpoint"):
        marl_trl.evaluate(other)
    with pytest.raises(ValueError, match="layout"):
        marl_trl.evaluate(result.checkpoint, env=marl_trl.make_env("navigation", n_agents=2, n_landmarks=2))
    after = {p: p.stat().st_mtime_ns for p in before}
    assert after == before, "a failed resume must not touch log_dir"


@pytest.mark.parametrize("overrides,match", [
    ({"lr": 0.0}, "lr"), ({"lr": -1e-3}, "lr"), ({"batch_size": 2000, "buffer_size": 1000}, "batch_size"),
    ({"total_frames": 0}, "total_frames"), ({"gamma": 1.5}, "gamma"),
])
def test_nonsense_hyperparameters_fail_before_training(overrides, match):
    with pytest.raises(ValueError, match=match):
        marl_trl.train("qmix", env="navigation", **{**TINY, **overrides})


def test_total_frames_round_up_to_whole_batches_and_say_so(caplog):
    with caplog.at_level("INFO", logger="marl_trl.trainer"):
        result = marl_trl.train("iql", env="navigation", **{**TINY, "total_frames": 150})
    assert [h["frames"] for h in result.history] == [100, 200]
    assert [r.getMessage() for r in caplog.records] == [
        "iql: no preset, the generic defaults; you set ['batch_size', 'buffer_size', 'frames_per_batch', "
        "'hidden_sizes', 'updates_per_batch']",
        "total_frames 150 rounded up to 200: whole batches of frames_per_batch=100"]


def test_a_batch_that_is_not_whole_env_steps_is_rounded_up_and_said_once(caplog):
    with caplog.at_level("INFO", logger="marl_trl.trainer"):
        result = marl_trl.train("iql", env="navigation", **{**TINY, "num_envs": 16, "total_frames": 224})
    assert result.config.frames_per_batch == 112 and [h["frames"] for h in result.history] == [112, 224]
    messages = [r.getMessage() for r in caplog.records]
    assert "frames_per_batch 100 rounded up to 112: whole steps of num_envs=16" in messages
    assert not any("divisible" in m for m in messages)


def test_unknown_override_and_incompatible_env():
    with pytest.raises(TypeError, match="lrr.*did you mean.*'lr'.*valid keywords"):
        marl_trl.train("qmix", env="navigation", lrr=1e-3, **TINY)
    with pytest.raises(ValueError, match="continuous"):
        marl_trl.train("qmix", env="navigation", env_kwargs={"continuous_actions": True}, **TINY)
    with pytest.raises(ValueError, match="groups"):
        marl_trl.train("vdn", env="simple_tag", **TINY)
    with pytest.raises(ValueError, match="unknown algorithm"):
        marl_trl.train("dqnn", env="navigation", **TINY)


def test_evaluate_policy_and_checkpoint_agree(tmp_path):
    result = marl_trl.train("qmix", env="navigation", log_dir=tmp_path, **TINY)
    by_policy = marl_trl.evaluate(result.policy, env="navigation", episodes=30, seed=5)
    by_path = marl_trl.evaluate(result.checkpoint, episodes=30, seed=5)
    assert by_policy["mean"] == pytest.approx(by_path["mean"], abs=1e-5)
    assert by_path["episodes"] == 30 and by_path["normalized_score"] is not None


def test_evaluate_samples_a_stochastic_actor_with_exploration_random():
    """``exploration="random"`` samples MAPPO's actor (other episodes than its greedy mode), reproducibly from the
    evaluation seed and without moving the caller's torch stream; a greedy Q-policy stays greedy; a bad name is
    refused before anything runs."""
    ppo = marl_trl.train("mappo", env="navigation", **tiny("mappo"))
    greedy = marl_trl.evaluate(ppo.policy, env="navigation", episodes=40, seed=5)
    torch.manual_seed(11)
    sampled = marl_trl.evaluate(ppo.policy, env="navigation", episodes=40, seed=5, exploration="random")
    after = torch.rand(1)
    torch.manual_seed(11)
    assert torch.equal(after, torch.rand(1)), "a sampled evaluation must not move the caller's torch stream"
    again = marl_trl.evaluate(ppo.policy, env="navigation", episodes=40, seed=5, exploration="random")
    other = marl_trl.evaluate(ppo.policy, env="navigation", episodes=40, seed=6, exploration="random")
    assert sampled["exploration"] == "random" and greedy["exploration"] == "deterministic"
    assert sampled["mean"] == again["mean"] and sampled["mean"] != greedy["mean"]
    assert other["mean"] != sampled["mean"]
    q = marl_trl.train("vdn", env="navigation", **TINY)
    assert (marl_trl.evaluate(q.policy, env="navigation", episodes=40, seed=5, exploration="random")["mean"]
            == marl_trl.evaluate(q.policy, env="navigation", episodes=40, seed=5)["mean"])
    with pytest.raises(ValueError, match=r"exploration must be one of \['deterministic', 'random'"):
        marl_trl.evaluate("no-such-checkpoint.pt", exploration="greedy")


def test_train_evaluates_with_sampled_actions_without_changing_the_run():
    """``train(..., eval_exploration="random")``: the periodic and final evaluations sample the actor; training itself
    is the same run as with greedy evaluations (same weights), and the final figure is ``evaluate``'s sampled one on
    the held-out episodes."""
    greedy = marl_trl.train("mappo", env="navigation", **tiny("mappo", eval_every=100))
    sampled = marl_trl.train("mappo", env="navigation", eval_exploration="random", **tiny("mappo", eval_every=100))
    for a, b in zip(greedy.policy.parameters(), sampled.policy.parameters()):
        assert torch.equal(a, b)
    assert sampled.heldout["exploration"] == "random" and greedy.heldout["exploration"] == "deterministic"
    again = marl_trl.evaluate(sampled.policy, "navigation", episodes=TINY["heldout_episodes"], seed=HELDOUT_SEED,
                              exploration="random")
    assert sampled.eval_return == pytest.approx(again["mean"], abs=1e-6) and sampled.eval_return != greedy.eval_return
    curves = [[h["eval/episode_return"] for h in r.history if "eval/episode_return" in h] for r in (greedy, sampled)]
    assert len(curves[0]) == len(curves[1]) == 2 and curves[0] != curves[1]
    with pytest.raises(ValueError, match="exploration must be one of"):
        marl_trl.train("mappo", env="navigation", eval_exploration="sample", **tiny("mappo"))


def run_cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "marl_trl", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=300, **kw)


@pytest.mark.parametrize("argv,message", [
    (["train", "qmix", "--set", "lr=-1", "--no-progress"], "QMIXConfig.lr must be a finite number > 0, got -1"),
    (["train", "qmix", "--env", "nope"], "unknown env 'nope'; registered envs are"),
    (["train", "qmix", "--set", "lrr=1"], "unknown keyword 'lrr' (did you mean ['lr']?)"),
    (["eval", "CORRUPT"], "is truncated or corrupt"),
    (["train", "vdn", "--collector", "multisync", "--num-workers", "0"],
     "num_workers must be an int >= 1 or None, got 0"),
    (["train", "vdn", "--collector", "single", "--num-workers", "2"], "num_workers=2 needs collector="),
    (["eval", "CORRUPT", "--exploration", "greedy"], "exploration must be one of ['deterministic', 'random'"),
])
def test_cli_answers_a_mistake_with_one_line_and_exit_2(tmp_path, capsys, argv, message):
    from marl_trl.cli import main

    corrupt = tmp_path / "bad.pt"
    corrupt.write_bytes(b"not a checkpoint")
    argv = [str(corrupt) if a == "CORRUPT" else a for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert err.startswith("marl-trl: error: ") and message in err and "Traceback" not in err
    with pytest.raises((ValueError, TypeError)):  # --debug shows the real exception instead
        main(["--debug", *argv])


def test_cli_lists_and_trains_and_evaluates(tmp_path, capsys):
    from marl_trl.cli import main

    assert main(["envs"]) == 0 and capsys.readouterr().out.split() == marl_trl.list_envs()
    assert main(["algorithms"]) == 0 and "qmix" in capsys.readouterr().out
    # the entry point itself, end to end in a fresh interpreter: `python -m marl_trl train ...`
    out = run_cli("train", "vdn", "--env", "navigation", "--frames", "200", "--num-envs", "10", "--log-dir",
                  str(tmp_path), "--set", "frames_per_batch=100", "--set", "batch_size=16", "--set",
                  "updates_per_batch=2", "--set", "hidden_sizes=(16,)", "--eval-episodes", "10", "--no-progress")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout[out.stdout.index("{"):])
    assert report["frames"] == 200 and Path(report["checkpoint"]).is_file()
    assert main(["eval", report["checkpoint"], "--episodes", "20"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 20


def test_sigkill_then_resume_loses_at_most_one_interval(tmp_path):
    args = ["train", "vdn", "--env", "navigation", "--frames", "3000", "--num-envs", "10", "--log-dir",
            str(tmp_path), "--checkpoint-every", "200", "--set", "frames_per_batch=100", "--set", "batch_size=16",
            "--set", "buffer_size=1000",  # TINY's: a full replay starts overwriting after 1,000 frames in both runs
            "--set", "updates_per_batch=2", "--set", "hidden_sizes=(16,)", "--eval-episodes", "10", "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "marl_trl", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "checkpoint.pt"
    deadline = time.time() + 120
    while time.time() < deadline:
        if ckpt.is_file() and load_checkpoint(ckpt)["frames"] >= 600:
            break
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(ckpt)
    assert 600 <= saved["frames"] < 3000, "the run should have been killed mid-way"
    n = saved["iteration"]

    def assert_same(a, b, where="state"):
        """Equal to the bit, tensors included, recursively."""
        if isinstance(a, torch.Tensor):
            assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
        elif isinstance(a, dict):
            assert isinstance(b, dict) and list(a) == list(b), where
            for k in a:
                assert_same(a[k], b[k], f"{where}[{k!r}]")
        elif isinstance(a, (list, tuple)):
            assert type(a) is type(b) and len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                assert_same(x, y, f"{where}[{i}]")
        else:
            assert a == b, (where, a, b)

    def comparable(c):  # timing aside; the replay's storage is allocated whole, rows past its length uninitialised
        store = c["buffer"]["_storage"]
        rows = {k: v[:store["_len"]] for k, v in store["_storage"].items()}
        return {**c, "history": strip_timing(c["history"]),
                "buffer": {**c["buffer"], "_storage": {**store, "_storage": rows}}}

    class Stop(Exception):
        pass

    live = {}

    def stop_at_iteration_n(record, run):  # called after the iteration's checkpoint
        if record["iteration"] == n:
            live["loss"] = {k: v.clone() for k, v in run.parts.loss.state_dict().items()}
            live["exploration"] = {k: v.clone() for k, v in run.parts.exploration_module.state_dict().items()}
            raise Stop

    # the uninterrupted run, stopped at the killed run's last checkpoint: that file is, to the bit, its checkpoint
    clean_dir = tmp_path / "clean"
    with pytest.raises(Stop):
        marl_trl.train("vdn", env="navigation", seed=0, log_dir=clean_dir, checkpoint_every=200,
                       callback=stop_at_iteration_n, **{**TINY, "total_frames": 3000})
    clean = load_checkpoint(clean_dir / "checkpoint.pt")
    assert clean["iteration"] == n
    assert_same(comparable(saved), comparable(clean), "checkpoint")
    # resuming restores the run as it was: networks, target networks, exploration schedule
    resume_kw = dict(total_frames=3000, progress=False, eval_episodes=10, heldout_episodes=100)
    restored = marl_trl.train("vdn", resume=ckpt, **{**resume_kw, "total_frames": saved["frames"],
                                                      "heldout_episodes": 10})  # nothing left to train
    assert_same(live["loss"], dict(restored.parts.loss.state_dict()), "loss")
    assert_same(live["exploration"], dict(restored.parts.exploration_module.state_dict()), "exploration")
    # and goes on from there (the resumed run checkpoints over ckpt, into its directory)
    resumed = marl_trl.train("vdn", resume=ckpt, **resume_kw)
    frames = [h["frames"] for h in resumed.history]
    assert frames == list(range(100, 3001, 100)), "no frames lost or repeated after the last checkpoint"
    assert strip_timing(resumed.history[:n]) == strip_timing(clean["history"])  # the uninterrupted run's records
    # the killed run goes on as the clean one does, to the bit
    again = marl_trl.train("vdn", resume=clean_dir / "checkpoint.pt", **resume_kw)
    assert strip_timing(resumed.history) == strip_timing(again.history)
    assert resumed.eval_return == again.eval_return
    assert all(torch.equal(p, q) for p, q in zip(resumed.parts.parameters(), again.parts.parameters(), strict=True))
    # Not asserted: that the records after the checkpoint are the never-stopped run's. They are not: the resumed
    # collector resets the envs into other start states (a checkpoint keeps the env's RNG, not its state) and its
    # construction draws from torch's RNG after the restore, which the never-stopped run's did at the start.


def test_tensorboard_logger_writes_event_files(tmp_path):
    import tensorboard  # noqa: F401  (a test-extra dependency: missing means a failure, not a skip)
    marl_trl.train("iql", env="navigation", log_dir=tmp_path, logger="tensorboard", **TINY)
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents*"))


def test_nan_loss_stops_training_naming_term_and_iteration_and_keeps_last_checkpoint(tmp_path):
    def poison_after_iteration_1(record, run):  # the public hook: NaN mixer weights (only the loss reads them)
        if record["iteration"] == 1:
            with torch.no_grad():
                for p in run.parts.loss.mixer_network_params.values(True, True):
                    p.fill_(float("nan"))

    with pytest.raises(FloatingPointError, match=r"loss term 'loss'.*iteration 2"):
        marl_trl.train("qmix", env="navigation", log_dir=tmp_path, checkpoint_every=100,
                       callback=poison_after_iteration_1, **TINY)
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ckpt["frames"] == 100, "the checkpoint of the last good iteration is kept"
    assert all(torch.isfinite(p).all() for p in ckpt["losses"][""].values() if p.is_floating_point())


def test_same_seed_same_history_on_a_given_pettingzoo_env():
    simple_spread = marl_trl.mpe2_module("simple_spread")
    runs = [marl_trl.train("iql", env=marl_trl.wrap_pettingzoo(simple_spread.parallel_env(N=3, max_cycles=25)),
                           seed=5, **{**TINY, "num_envs": 1, "total_frames": 50, "frames_per_batch": 25,
                                      "eval_episodes": 2}) for _ in range(2)]
    assert strip_timing(runs[0].history) == strip_timing(runs[1].history)


def test_resume_and_evaluate_take_the_checkpoints_env_and_refuse_another(tmp_path):
    result = marl_trl.train("vdn", env="two_step", log_dir=tmp_path, **{**TINY, "eval_episodes": 4})
    assert marl_trl.evaluate(result.checkpoint, episodes=8)["episodes"] == 8  # two_step, from the checkpoint
    with pytest.raises(ValueError, match="is for env 'two_step', not 'navigation'"):
        marl_trl.train("vdn", env="navigation", total_frames=400, resume=result.checkpoint, progress=False)
    resumed = marl_trl.train("vdn", total_frames=400, resume=result.checkpoint, progress=False, eval_episodes=4)
    assert resumed.history[-1]["frames"] == 400 and resumed.normalized_score is None


@pytest.mark.parametrize("algorithm", ["qmix", "mappo"])
def test_lr_end_decays_the_learning_rate_linearly_and_resumes_on_the_same_schedule(tmp_path, algorithm):
    run = tiny(algorithm, total_frames=400, lr=1e-3, lr_end=1e-4)
    full = marl_trl.train(algorithm, env="navigation", **run)
    lrs = [h["train/lr"] for h in full.history]
    frames_before = [h["frames"] - 100 for h in full.history]
    assert lrs == pytest.approx([1e-3 - 9e-4 * f / 400 for f in frames_before])
    first = marl_trl.train(algorithm, env="navigation", log_dir=tmp_path, checkpoint_every=100,
                           **{**run, "total_frames": 200})
    resumed = marl_trl.train(algorithm, total_frames=400, resume=first.checkpoint, progress=False, eval_episodes=10,
                             heldout_episodes=100)
    # the first half decayed towards 200 frames, so resuming to 400 reads the schedule of a 400-frame run from there
    assert [h["train/lr"] for h in resumed.history[2:]] == pytest.approx(lrs[2:])
    constant = marl_trl.train(algorithm, env="navigation", **{**run, "lr_end": None})
    assert "train/lr" not in constant.history[0]


@pytest.mark.parametrize("bad", [-1e-4, float("nan"), "0.1"])
def test_lr_end_must_be_a_finite_non_negative_number(bad):
    with pytest.raises(ValueError, match="lr_end"):
        marl_trl.default_config("qmix", lr_end=bad)


def test_warm_up_batches_get_their_own_number_of_updates(monkeypatch):
    """The batches within the first ``warmup_frames`` frames take ``warmup_updates_per_batch`` gradient steps, the
    later ones ``updates_per_batch``; bad warm-up settings are refused before training."""
    import marl_trl.trainer.updates as updates

    steps, real = [], updates._gradient_step
    monkeypatch.setattr(updates, "_gradient_step", lambda run, sample, totals: (steps.append(run.frames),
                                                                                 real(run, sample, totals)))
    marl_trl.train("vdn", env="navigation", seed=0, logger=None, preset=None,
                   **tiny("vdn", total_frames=400, warmup_frames=200, warmup_updates_per_batch=5))
    assert [steps.count(f) for f in (100, 200, 300, 400)] == [5, 5, 2, 2]
    with pytest.raises(ValueError, match="warmup_updates_per_batch"):
        marl_trl.default_config("qmix", warmup_frames=1_000)
    with pytest.raises(ValueError, match="warmup_frames"):
        marl_trl.default_config("qmix", warmup_frames=-1, warmup_updates_per_batch=4)
