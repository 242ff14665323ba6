"""Runs a researcher keeps: a run folder by default, a config.json that replays the run, clean CLI output (stdout is
the result, one JSON document; notes and bars on stderr), one-line errors with exit 2, readable configs."""

from __future__ import annotations

import json
import os
import pickle
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import marl_trl
from marl_trl.config import field_docs
from marl_trl.trainer import runfolder
from marl_trl.trainer.training import TIMING_KEYS

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(total_frames=200, num_envs=10, frames_per_batch=100, batch_size=16, buffer_size=400, updates_per_batch=2,
            hidden_sizes=(16,), eval_episodes=8, heldout_episodes=16, progress=False)
CLI_TINY = ["--frames", "200", "--num-envs", "10", "--set", "frames_per_batch=100", "--set", "batch_size=16",
            "--set", "updates_per_batch=2", "--set", "hidden_sizes=(16,)", "--eval-episodes", "8"]


def history(result):
    return [{k: v for k, v in h.items() if k not in TIMING_KEYS} for h in result.history]


def cli(*args, timeout=300, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "marl_trl", *args], cwd=kw.pop("cwd", ROOT), capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def test_a_run_without_log_dir_keeps_its_folder_with_config_checkpoint_curve_and_result():
    result = marl_trl.train("vdn", env="navigation", seed=4, **TINY)
    folder = Path(result.log_dir)
    assert folder.parent == Path(os.environ["MARL_TRL_RUNS"])
    assert re.fullmatch(r"vdn-navigation-\d{8}-\d{6}-seed4(-\d+)?", folder.name)
    assert {"config.json", "checkpoint.pt", "learning_curve.png", "result.json", "logs"} <= set(os.listdir(folder))
    config = json.loads((folder / "config.json").read_text())
    assert config["algorithm"] == "vdn" and config["config"]["hidden_sizes"] == [16] and config["run"]["seed"] == 4
    assert config["overrides"]["batch_size"] == 16 and config["versions"]["torch"] and config["torch_threads"] >= 1
    saved = json.loads((folder / "result.json").read_text())
    assert saved["eval_return"] == result.eval_return and saved["heldout"]["random"] == result.heldout["random"]


def test_runs_started_in_the_same_second_never_share_a_folder(monkeypatch):
    # the default name has one-second resolution: fix the clock so three runs (and eight racing claims) collide
    monkeypatch.setattr(runfolder, "run_dir_name", lambda algorithm, env, seed: f"{algorithm}-{env}-fixed-seed{seed}")
    folders = [Path(marl_trl.train("vdn", env="navigation", seed=1, **TINY).log_dir) for _ in range(3)]
    assert [f.name for f in folders] == ["vdn-navigation-fixed-seed1", "vdn-navigation-fixed-seed1-2",
                                         "vdn-navigation-fixed-seed1-3"]
    assert all({"config.json", "checkpoint.pt", "result.json"} <= set(os.listdir(f)) for f in folders)
    base = Path(os.environ["MARL_TRL_RUNS"]) / "race"
    with ThreadPoolExecutor(8) as pool:
        claimed = list(pool.map(lambda _: runfolder.claim_run_dir(base), range(8)))
    assert len(set(claimed)) == 8 and all(p.is_dir() and p.name.startswith("race") for p in claimed)


def test_a_save_that_fails_midway_keeps_the_file_before_it_and_leaves_no_temporary(tmp_path):
    # checkpoints, policy files, GIFs and the run folder's JSON all write through checkpoint.atomic_file
    import torch

    from marl_trl.checkpoint import save_checkpoint

    path = save_checkpoint(tmp_path / "checkpoint.pt", {"frames": 1})
    with pytest.raises((pickle.PicklingError, AttributeError)):  # a lambda does not pickle: torch.save fails midway
        save_checkpoint(path, {"frames": 2, "bad": lambda: None})
    assert torch.load(path, weights_only=True)["frames"] == 1 and os.listdir(tmp_path) == ["checkpoint.pt"]
    runfolder.write_json(tmp_path / "result.json", {"a": 1})
    assert json.loads((tmp_path / "result.json").read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["checkpoint.pt", "result.json"]


def test_a_run_refused_while_it_is_built_leaves_no_folder():
    before = set(os.listdir(os.environ["MARL_TRL_RUNS"]))
    with pytest.raises(ValueError):
        marl_trl.train("qmix", env="simple_tag", **TINY)  # mixed groups: the mixer refuses before training
    assert set(os.listdir(os.environ["MARL_TRL_RUNS"])) == before


def test_log_dir_false_keeps_nothing():
    before = set(os.listdir(os.environ["MARL_TRL_RUNS"]))
    result = marl_trl.train("vdn", env="navigation", log_dir=False, **TINY)
    assert result.log_dir is None and result.checkpoint is None
    assert set(os.listdir(os.environ["MARL_TRL_RUNS"])) == before


def test_a_config_json_replays_the_run_to_the_same_history():
    first = marl_trl.train("qmix", env="navigation", seed=2, **TINY)
    again = marl_trl.train(config=Path(first.log_dir) / "config.json")
    from_folder = marl_trl.train(config=first.log_dir, log_dir=False)
    assert history(again) == history(first) == history(from_folder) and again.eval_return == first.eval_return
    assert again.log_dir != first.log_dir  # a new folder of its own
    with pytest.raises(ValueError, match="is a run of 'qmix', not 'vdn'"):
        marl_trl.train("vdn", config=first.log_dir)


def test_the_cli_prints_one_json_document_on_stdout_and_replays_a_config(tmp_path):
    out = cli("train", "vdn", "--env", "navigation", *CLI_TINY, "--log-dir", str(tmp_path / "run"))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)  # stdout is the result alone; the preset line and the bar went to stderr
    assert "no preset, the generic defaults" in out.stderr and report["log_dir"] == str(tmp_path / "run")
    again = cli("train", "--config", str(tmp_path / "run" / "config.json"), "--log-dir", "none", "--quiet")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["eval_return"] == report["eval_return"] and again.stderr == ""


@pytest.mark.parametrize("args, message", [
    (["train", "vdn", "--device", "cuda"], "this torch build has no usable CUDA device"),
    (["train", "vdn", "--device", "cud"], "device 'cud' is not a torch device"),
    (["train", "vdn", "--set", "total_frame=100"], "did you mean ['total_frames']"),
    (["train", "vdn", "--set", "qplex_heads=2"], "'qplex_heads' is a field of ['qplex'], not of 'vdn'"),
    (["config", "dqn"], "unknown algorithm 'dqn'"),
])
def test_cli_mistakes_are_one_line_and_exit_2(args, message):
    out = cli(*args, timeout=120)
    assert out.returncode == 2 and out.stderr.startswith("marl-trl: error: ") and message in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_a_closed_pipe_ends_the_cli_quietly():
    out = subprocess.run(f"{sys.executable} -m marl_trl presets | head -1", shell=True, cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.stdout.strip() and "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr, out.stderr


def test_train_help_lists_the_algorithms_and_config_lists_fields_with_the_presets_values():
    out = cli("train", "--help", timeout=120)
    assert out.returncode == 0 and all(name in out.stdout for name in marl_trl.list_algorithms())
    shown = cli("config", "qmix", "--env", "navigation", "--json", timeout=120)
    rows = {r["field"]: r for r in json.loads(shown.stdout)["fields"]}
    default = marl_trl.default_config("qmix").gamma
    assert rows["gamma"]["preset"] == 0.8 and rows["gamma"]["default"] == default and rows["gamma"]["doc"]
    assert "qplex_heads" not in rows


@pytest.mark.parametrize("name", marl_trl.list_algorithms())
def test_every_config_field_says_what_it_means(name):
    cls = marl_trl.algorithms.get_spec(name).config_cls
    docs = field_docs(cls)
    missing = [f for f in cls.__dataclass_fields__ if not docs.get(f)]
    assert not missing, f"{cls.__name__} fields without a comment: {missing}"
    assert "gamma" in marl_trl.describe(name) or name == "nonexistent"


SCRIPT = """
import marl_trl
from torchrl.envs import ParallelEnv

def make():
    return marl_trl.make_env("navigation", num_envs=4, seed=0)

if __name__ == "__main__":
    env = ParallelEnv(2, make, mp_start_method="fork")
    eval_env = ParallelEnv(2, make, mp_start_method="fork")
    result = marl_trl.train("vdn", env=env, eval_env=eval_env, total_frames=160, frames_per_batch=80, batch_size=16,
                            updates_per_batch=1, hidden_sizes=(8,), eval_episodes=8, progress=False, log_dir=False)
    print("closed", env.is_closed, eval_env.is_closed)
"""


def test_train_closes_the_envs_it_was_given_so_a_script_on_forked_parallel_envs_exits(tmp_path):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    out = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=240,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-3:] == ["closed", "True", "True"]
