"""A run's one-page report: ``train`` leaves ``report.md`` in the run folder (held-out result against random and
oracle, learning curve, what differs from the defaults, versions), and ``marl-trl report RUN_DIR`` writes it again."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import marl_trl
from marl_trl.cli import main
from marl_trl.trainer.run_report import report_markdown, write_report

TINY = dict(total_frames=200, num_envs=10, frames_per_batch=100, batch_size=16, buffer_size=400, updates_per_batch=2,
            hidden_sizes=(16,), eval_episodes=8, heldout_episodes=16, progress=False)


@pytest.fixture(scope="module")
def vdn_run(tmp_path_factory):
    return marl_trl.train("vdn", env="navigation", log_dir=tmp_path_factory.mktemp("run") / "vdn", **TINY)


def test_a_run_folder_ends_with_a_report_of_its_heldout_result_config_and_versions(vdn_run):
    folder = Path(vdn_run.log_dir)
    text = (folder / "report.md").read_text()
    config = json.loads((folder / "config.json").read_text())
    held = vdn_run.heldout
    assert text.startswith("# vdn on navigation\n")
    assert f"| **vdn** (greedy) | {held['mean']:.2f} | {held['std']:.2f} |" in text
    assert f"| random | {held['random']:.2f} |" in text and f"| oracle | {held['oracle']:.2f} |" in text
    assert f"Normalized score **{vdn_run.normalized_score:.3f}**" in text and "16 episodes on seed 1000003" in text
    assert "![learning curve](learning_curve.png)" in text and (folder / "learning_curve.png").is_file()
    # what differs from the defaults, who set it and what it means; defaults are not listed as changes
    assert "| batch_size | `16` | `2048` | you | transitions per gradient update" in text
    assert "| gamma |" not in text.split("<details>")[0] and "| gamma | `0.97` |" in text.split("<details>")[1]
    assert "| heldout_episodes | `16` | `2000` |" in text
    assert f"| torch | {config['versions']['torch']} |" in text and f"commit `{config['commit']}`" in text
    assert f"marl-trl train --config {folder / 'config.json'}" in text


def test_marl_trl_report_writes_the_same_report_again(vdn_run, capsys):
    path = Path(vdn_run.log_dir) / "report.md"
    written = path.read_text()
    path.unlink()
    assert main(["report", vdn_run.log_dir]) == 0
    assert json.loads(capsys.readouterr().out) == {"report": str(path)} and path.read_text() == written
    assert write_report(vdn_run.log_dir) == path and path.read_text() == written


def test_a_folder_that_is_not_a_finished_run_is_a_clear_error(vdn_run, tmp_path, capsys):
    with pytest.raises(ValueError, match="run folder .*nowhere does not exist; give the folder marl_trl.train wrote"):
        write_report(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="is not a finished run folder: it lacks config.json and result.json"):
        write_report(tmp_path)
    shutil.copy(Path(vdn_run.log_dir) / "config.json", tmp_path / "config.json")
    with pytest.raises(ValueError, match=r"it lacks result.json .* resume it with marl-trl train --resume"):
        write_report(tmp_path)
    (tmp_path / "result.json").write_text("{not json")
    with pytest.raises(ValueError, match="result.json is not valid JSON"):
        write_report(tmp_path)
    assert not (tmp_path / "report.md").exists()
    with pytest.raises(SystemExit) as exit_info:
        main(["report", str(tmp_path / "nowhere")])
    assert exit_info.value.code == 2 and "marl-trl: error: run folder" in capsys.readouterr().err


def test_a_run_without_an_oracle_or_with_keep_best_says_so(vdn_run):
    folder = Path(vdn_run.log_dir)
    config = json.loads((folder / "config.json").read_text())
    result = json.loads((folder / "result.json").read_text())
    for key in ("random", "oracle"):
        result["heldout"].pop(key)
    result["heldout"]["normalized_score"] = result["normalized_score"] = None
    result["selected_frames"] = 100
    text = report_markdown({**config, "preset": "some-preset", "preset_fields": {"lr": 0.01}}, result, folder)
    assert "| random |" not in text and "this env has no oracle, so no normalized score" in text
    assert "the best periodic evaluation, at 100 frames (keep_best)" in text and "preset `some-preset`" in text
