"""``train(..., keep_best=True)``: the policy of the best periodic evaluation is returned, scored held-out, checkpointed
and kept through a resume; training itself is unchanged; bad input is refused before training."""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict.nn import TensorDictModule

import marl_trl
from marl_trl.checkpoint import load_checkpoint
from marl_trl.selection import BestPolicy
from marl_trl.trainer.resolve import resolve_run
from marl_trl.trainer.settings import RunConfig
from marl_trl.trainer.training import TIMING_KEYS

EVAL_EPISODES, HELDOUT = 20, 100
RUN = dict(total_frames=1200, num_envs=20, frames_per_batch=100, batch_size=32, buffer_size=2000, updates_per_batch=4,
           hidden_sizes=(16,), eval_every=100, eval_episodes=EVAL_EPISODES, heldout_episodes=HELDOUT, progress=False,
           preset=None, lr=3e-3)


def evaluations(history: list[dict]) -> list[tuple[float, int]]:
    return [(h["eval/episode_return"], h["frames"]) for h in history if "eval/episode_return" in h]


def untimed(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in history]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same seed with and without keep_best (the first one checkpointed)."""
    path = tmp_path_factory.mktemp("best")
    best = marl_trl.train("vdn", env="navigation", seed=2, log_dir=path, logger=None, keep_best=True, **RUN)
    last = marl_trl.train("vdn", env="navigation", seed=2, **RUN)
    return best, last


def test_keep_best_returns_the_policy_of_the_first_best_periodic_evaluation(runs):
    best, last = runs
    evals = evaluations(best.history)
    top = max(r for r, _ in evals)
    chosen = next(f for r, f in evals if r == top)
    assert len(evals) == 12 and best.selected_frames == chosen
    assert chosen != best.history[-1]["frames"] and evals[-1][0] < top  # this seed's last policy is not its best
    # the returned policy plays the chosen evaluation's episodes (the eval seed's) to the same return
    again = marl_trl.evaluate(best.policy, "navigation", episodes=EVAL_EPISODES, seed=123)
    assert again["mean"] == pytest.approx(top, abs=1e-5)
    assert last.selected_frames is None


def test_keep_best_changes_what_is_returned_not_how_the_run_trains(runs):
    best, last = runs
    assert untimed(best.history) == untimed(last.history)
    assert best.heldout["episodes"] == last.heldout["episodes"] == HELDOUT
    assert best.eval_return != last.eval_return  # different policies scored on the same held-out episodes
    assert best.heldout["random"] == last.heldout["random"] and best.heldout["oracle"] == last.heldout["oracle"]


def test_the_checkpoint_plays_the_kept_policy_and_a_resume_goes_on_keeping(runs):
    best, _ = runs
    ckpt = load_checkpoint(best.checkpoint)
    assert ckpt["best"]["frames"] == best.selected_frames and ckpt["frames"] == RUN["total_frames"]
    held = marl_trl.evaluate(best.checkpoint, episodes=HELDOUT, seed=marl_trl.evaluation.protocol.HELDOUT_SEED)
    assert held["mean"] == pytest.approx(best.eval_return, abs=1e-5)
    resumed = marl_trl.train("vdn", resume=best.checkpoint, total_frames=1800, eval_every=100,
                             eval_episodes=EVAL_EPISODES, heldout_episodes=HELDOUT, progress=False, logger=None)
    evals = evaluations(resumed.history)
    top = max(r for r, _ in evals)
    assert len(evals) == 18 and resumed.selected_frames == next(f for r, f in evals if r == top)
    assert resumed.selected_frames >= best.selected_frames


def test_bad_keep_best_input_is_refused_before_training():
    with pytest.raises(TypeError, match="keep_best must be a bool"):
        marl_trl.train("vdn", env="navigation", keep_best="yes", **RUN)
    with pytest.raises(ValueError, match="eval_every must be an int >= 1"):
        marl_trl.train("vdn", env="navigation", **{**RUN, "eval_every": 0})
    env = marl_trl.make_env("navigation", num_envs=4)
    with pytest.raises(ValueError, match="eval_env="):
        marl_trl.train("vdn", env=env, keep_best=True, **{k: v for k, v in RUN.items() if k != "num_envs"})


def test_best_policy_keeps_only_finite_improvements_and_refuses_another_policy():
    policy = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["x"], out_keys=["y"])
    best = BestPolicy()
    assert best.restore(policy) is None  # nothing kept: unchanged
    assert not best.offer(math.nan, 10, policy) and best.weights is None
    assert best.offer(1.0, 10, policy) and not best.offer(1.0, 20, policy) and best.frames == 10
    kept = policy.module.weight.detach().clone()
    with torch.no_grad():
        policy.module.weight.add_(1.0)  # the kept copy is a copy
    assert best.restore(policy) == 10 and torch.equal(policy.module.weight, kept)
    other = TensorDictModule(torch.nn.Linear(4, 2), in_keys=["x"], out_keys=["y"])
    with pytest.raises(ValueError, match="does not fit"):
        best.restore(other)
    assert BestPolicy.from_state_dict(best.state_dict()).frames == 10


def test_explicit_arguments_win_over_a_presets_evaluation_settings():
    r = resolve_run("qmix", "simple_spread", RunConfig()).settings
    assert (r.eval_every, r.keep_best) == (25_600, True)
    r = resolve_run("qmix", "simple_spread", RunConfig(eval_every=12_800, keep_best=False)).settings
    assert (r.eval_every, r.keep_best) == (12_800, False)
    r = resolve_run("vdn", "navigation", RunConfig(preset=None)).settings
    assert (r.eval_every, r.keep_best) == (None, False)
    r = resolve_run("vdn", "navigation", RunConfig(preset=None, eval_every=500, keep_best=True)).settings
    assert (r.eval_every, r.keep_best) == (500, True)


def test_the_cli_keeps_the_best_policy_and_reports_its_frames(runs, capsys):
    from marl_trl.cli import main

    argv = ["train", "vdn", "--env", "navigation", "--frames", "1200", "--num-envs", "20", "--seed", "2", "--preset",
            "none", "--eval-every", "100", "--eval-episodes", str(EVAL_EPISODES), "--logger", "none",
            "--no-progress", "--set", "frames_per_batch=100", "--set", "batch_size=32", "--set", "buffer_size=2000",
            "--set", "updates_per_batch=4", "--set", "hidden_sizes=(16,)", "--set", "lr=3e-3"]
    assert main([*argv, "--keep-best"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] == 1200 and report["selected_frames"] == runs[0].selected_frames  # the same run
    assert main([*argv, "--no-keep-best"]) == 0
    assert json.loads(capsys.readouterr().out)["selected_frames"] is None


def test_on_an_env_of_several_groups_the_return_of_the_one_training_group_selects():
    run = dict(env="simple_tag", total_frames=1600, num_envs=8, frames_per_batch=200, eval_every=200, eval_episodes=8,
               heldout_episodes=16, progress=False, logger=None, keep_best=True)
    with pytest.raises(ValueError, match="ambiguous when groups compete"):
        marl_trl.train("mappo", preset=None, **run)  # both groups train: refused before training
    result = marl_trl.train({"agents": "mappo", "adversaries": "random"}, seed=1, **run)
    prey = [(h["eval/episode_return/agents"], h["frames"]) for h in result.history if "eval/episode_return" in h]
    top = max(r for r, _ in prey)
    assert len(prey) == 8 and result.selected_frames == next(f for r, f in prey if r == top)
    # not the evaluation the first group's return (the adversaries', "eval/episode_return") would have picked
    first = [(h["eval/episode_return"], h["frames"]) for h in result.history if "eval/episode_return" in h]
    assert result.selected_frames != next(f for r, f in first if r == max(r for r, _ in first))

