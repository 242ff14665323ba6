"""One run-settings object: ``train``'s keywords and ``RunConfig`` are the same call; mistakes are named once."""

from __future__ import annotations

import dataclasses

import pytest

import marl_trl
from marl_trl import RunConfig
from marl_trl.trainer.settings import RUN_FIELDS, split_overrides
from marl_trl.trainer.training import TIMING_KEYS

TINY_CONFIG = dict(frames_per_batch=100, batch_size=16, buffer_size=400, updates_per_batch=2, hidden_sizes=(16,))
TINY_RUN = dict(total_frames=200, num_envs=10, eval_episodes=8, heldout_episodes=16, progress=False, logger=None)


def history(result):
    return [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in result.history]


def test_keywords_and_a_run_config_are_the_same_run():
    by_keywords = marl_trl.train("vdn", env="navigation", seed=3, **TINY_RUN, **TINY_CONFIG)
    by_object = marl_trl.train("vdn", env="navigation", run=RunConfig(seed=3, **TINY_RUN), **TINY_CONFIG)
    assert history(by_keywords) == history(by_object) and by_keywords.eval_return == by_object.eval_return


def test_a_keyword_wins_over_the_same_field_of_a_given_run_config():
    run, rest = split_overrides("vdn", RunConfig(seed=1, total_frames=500), {"seed": 2, "lr": 1e-3})
    assert (run.seed, run.total_frames, rest) == (2, 500, {"lr": 1e-3})


def test_a_given_algorithm_config_is_trained_as_it_is():
    cfg = marl_trl.default_config("vdn", preset=None, **TINY_CONFIG, lr=2e-3)
    result = marl_trl.train("vdn", env="navigation", config=cfg, **TINY_RUN)
    assert result.config == cfg and result.preset is None
    with pytest.raises(TypeError, match="must be a VDNConfig"):
        marl_trl.train("vdn", env="navigation", config=marl_trl.default_config("qmix"), **TINY_RUN)


@pytest.mark.parametrize("typo, suggestion", [("total_frame", "total_frames"), ("eval_episode", "eval_episodes"),
                                              ("learning_rat", None), ("lrr", "lr")])
def test_a_mistyped_keyword_says_what_it_may_have_meant(typo, suggestion):
    with pytest.raises(TypeError, match=f"unknown keyword '{typo}'") as info:
        marl_trl.train("vdn", env="navigation", **{typo: 1})
    if suggestion:
        assert f"did you mean ['{suggestion}'" in str(info.value)


@pytest.mark.parametrize("settings, message", [
    ({"total_frames": 0}, "total_frames must be an int >= 1 or None, got 0"),
    ({"eval_episodes": 0}, "eval_episodes must be an int >= 1, got 0"),
    ({"seed": 1_000_003}, "heldout_seed 1000003 must differ from the training seed"),
    ({"collector": "threads"}, "collector must be one of"),
    ({"logger": "wandbb"}, "logger must be"),
    ({"eval_exploration": "greedy"}, "greedy"),
])
def test_bad_settings_are_refused_when_the_run_config_is_made(settings, message):
    with pytest.raises(ValueError, match=message):
        RunConfig(**settings)


def test_every_run_setting_is_a_train_keyword_documented_on_the_field():
    import inspect

    fields = [f.name for f in dataclasses.fields(RunConfig)]
    assert fields == list(RUN_FIELDS) and {"total_frames", "seed", "num_envs", "log_dir", "resume", "device"} <= set(
        fields)
    lines = inspect.getsource(RunConfig).splitlines()
    for name in fields:
        at = next(i for i, line in enumerate(lines) if line.startswith(f"    {name}:"))
        assert lines[at - 1].lstrip().startswith("#:"), f"RunConfig.{name} has no '#:' line saying what it does"
