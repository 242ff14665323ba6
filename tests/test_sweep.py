"""``marl_trl.sweep`` / ``marl-trl sweep``: a tiny grid (2 algorithms x 1 env x 2 seeds) trained once per module,
its run folders, ``summary.json`` (the IQM and interval are :mod:`marl_trl.evaluation.stats` of the per-seed final
scores), ``learning_curves.png`` and ``marl_eval.json`` (marl-eval's raw-data layout)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import marl_trl
from marl_trl.cli import main
from marl_trl.evaluation import stats
from marl_trl.evaluation.sweep_report import MARL_EVAL_ENV, marl_eval_data, summarize_grid

ALGORITHMS, ENV, SEEDS = ["vdn", "qmix"], "navigation", [0, 1]
#: a few hundred frames, three periodic evaluations, tiny nets and few updates
TINY = dict(total_frames=300, num_envs=10, frames_per_batch=100, eval_every=100, eval_episodes=4, heldout_episodes=8,
            progress=False, preset=None, hidden_sizes=(16,), updates_per_batch=2, batch_size=32)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return out, marl_trl.sweep(ALGORITHMS, ENV, SEEDS, out_dir=out, **TINY)


def _final_logged(run_dir, name: str) -> float:
    """The last value the run's own CSV logger wrote for ``name`` (written by train, not by the sweep)."""
    with open(run_dir / "logs" / "scalars" / f"{name}.csv") as f:
        return float(list(csv.reader(f))[-1][1])


def test_every_run_gets_its_folder_and_the_grid_its_three_summary_files(grid):
    out, summary = grid
    for algorithm in ALGORITHMS:
        for seed in SEEDS:
            assert (out / f"{algorithm}-{ENV}-seed{seed}" / "checkpoint.pt").is_file()
    assert json.loads((out / "summary.json").read_text()) == summary
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "learning_curves.png").stat().st_size > 10_000  # axes, two lines and their bands, not a blank
    assert json.loads((out / "marl_eval.json").read_text())
    assert [(r["algorithm"], r["env"]) for r in summary["results"]] == [(a, ENV) for a in ALGORITHMS]


def test_the_summary_is_the_iqm_and_bootstrap_interval_of_the_per_seed_final_scores(grid):
    out, summary = grid
    for row in summary["results"]:
        assert row["metric"] == "normalized_score" and row["seeds"] == SEEDS and row["frames"] == [300, 300]
        expected = [_final_logged(out / f"{row['algorithm']}-{ENV}-seed{s}", "final/normalized_score") for s in SEEDS]
        np.testing.assert_allclose(row["scores"], expected, rtol=1e-6)
        assert row["scores"][0] != row["scores"][1]  # two seeds, two runs
        assert row["iqm"] == pytest.approx(stats.iqm(row["scores"]), abs=1e-12)
        lo, hi = stats.stratified_bootstrap_ci(np.asarray(row["scores"]), stats.iqm, reps=2000, confidence=0.95,
                                               seed=0)
        assert (row["ci_low"], row["ci_high"]) == pytest.approx((lo, hi), abs=1e-12)
        assert row["ci_low"] <= row["iqm"] <= row["ci_high"]


def test_marl_eval_json_has_the_raw_data_layout_marl_eval_reads(grid):
    out, summary = grid
    data = json.loads((out / "marl_eval.json").read_text())
    assert list(data) == [MARL_EVAL_ENV] and list(data[MARL_EVAL_ENV]) == [ENV]
    task = data[MARL_EVAL_ENV][ENV]
    assert list(task) == ALGORITHMS
    rows = {r["algorithm"]: r for r in summary["results"]}
    for algorithm, runs in task.items():
        assert list(runs) == [f"run_{s}" for s in SEEDS]
        for seed, run in zip(SEEDS, runs.values()):
            # steps in order, absolute_metrics last (marl-eval reads the last key as it), same count in every run
            assert list(run) == ["step_0", "step_1", "step_2", "absolute_metrics"]
            assert [run[f"step_{i}"]["step_count"] for i in range(3)] == [100, 200, 300]
            for i in range(3):
                step = run[f"step_{i}"]
                assert isinstance(step["step_count"], int) and set(step) == {"step_count", "return", "normalized_score"}
                assert all(isinstance(v, list) and len(v) == 1 and isinstance(v[0], float)
                           for k, v in step.items() if k != "step_count")
            absolute = run["absolute_metrics"]
            assert absolute["normalized_score"] == [pytest.approx(rows[algorithm]["scores"][SEEDS.index(seed)])]
            run_dir = out / f"{algorithm}-{ENV}-seed{seed}"
            assert absolute["return"] == [pytest.approx(_final_logged(run_dir, "final/eval_return"), rel=1e-6)]


def test_the_grid_summary_trims_outlying_seeds_as_the_iqm_does():
    """Two seeds cannot tell the IQM from the mean; five with outliers can."""
    scores = [0.1, 0.8, 0.85, 0.9, 5.0]
    records = [{"algorithm": "vdn", "env": "navigation", "seed": s, "run_dir": f"r{s}", "frames": 10,
                "eval_return": -1.0, "normalized_score": x, "evals": []} for s, x in enumerate(scores)]
    (row,) = summarize_grid(records, reps=500)
    assert row["iqm"] == pytest.approx(0.85) and row["mean"] == pytest.approx(np.mean(scores))
    assert (row["ci_low"], row["ci_high"]) == pytest.approx(stats.stratified_bootstrap_ci(scores, reps=500))
    assert row["scores"] == scores and row["seeds"] == [0, 1, 2, 3, 4]


def test_marl_eval_json_keeps_only_the_metrics_every_run_has():
    records = [{"algorithm": "vdn", "env": env, "seed": 0, "run_dir": "r", "frames": 10, "eval_return": 1.0,
                "normalized_score": score, "evals": [{"step_count": 10, "return": 1.0,
                                                      **({"normalized_score": score} if score is not None else {})}]}
               for env, score in (("navigation", 0.5), ("two_step", None))]
    data = marl_eval_data(records)[MARL_EVAL_ENV]
    for env in ("navigation", "two_step"):  # one env without an oracle: marl-eval needs the same metrics everywhere
        run = data[env]["vdn"]["run_0"]
        assert set(run["step_0"]) == {"step_count", "return"} and set(run["absolute_metrics"]) == {"return"}
    assert "normalized_score" in marl_eval_data(records[:1])[MARL_EVAL_ENV]["navigation"]["vdn"]["run_0"]["step_0"]


def test_cli_sweep_prints_the_summary_as_one_json_document(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", "vdn", "--env", "two_step", "--seeds", "0", "1", "--out", str(out), "--frames", "64",
                 "--num-envs", "16", "--no-progress", "--set", "frames_per_batch=32", "--set", "batch_size=16",
                 "--set", "updates_per_batch=1", "--set", "eval_episodes=4", "--set", "heldout_episodes=8",
                 "--set", "preset=None", "--set", "hidden_sizes=(16,)"]) == 0
    summary = json.loads(capsys.readouterr().out)  # stdout is the summary alone
    assert summary == json.loads((out / "summary.json").read_text())
    (row,) = summary["results"]
    assert (row["algorithm"], row["env"], row["metric"], row["seeds"]) == ("vdn", "two_step", "eval_return", [0, 1])
    assert row["iqm"] == pytest.approx(stats.iqm(row["scores"]))  # no oracle: the eval return is the score
    assert (out / "learning_curves.png").is_file() and (out / "vdn-two_step-seed1" / "checkpoint.pt").is_file()
    assert list(json.loads((out / "marl_eval.json").read_text())[MARL_EVAL_ENV]["two_step"]["vdn"]) == ["run_0",
                                                                                                        "run_1"]


@pytest.mark.parametrize("args, keywords, error, message", [
    ((["vdn"], ["no_such_env"], [0]), {}, ValueError, "registered env names"),
    ((["vdn"], ["navigation"], [0, 0]), {}, ValueError, "repeats an entry"),
    ((["vdn"], ["navigation"], ["0"]), {}, TypeError, "list of int seeds"),
    ((["vdn"], ["navigation"], [0]), {"seed": 3}, ValueError, r"sweep sets \['seed'\] itself"),
    ((["vdn"], ["navigation"], [0]), {"log_dir": "x"}, ValueError, "sweep sets"),
    ((["vdn", "mappo"], ["navigation"], [0]), {"num_epochs": 2}, TypeError, "not fields of the vdn config"),
    ((["vdn"], ["navigation"], [0]), {"total_frame": 10}, TypeError, "unknown keyword 'total_frame'"),
    ((["vdn"], ["navigation"], [0, 1_000_003]), {}, ValueError, "heldout_seed 1000003 must differ"),
])
def test_a_bad_grid_is_refused_before_any_run_starts(tmp_path, args, keywords, error, message):
    with pytest.raises(error, match=message):
        marl_trl.sweep(*args, out_dir=tmp_path / "never", **keywords)
    assert not (tmp_path / "never").exists()
