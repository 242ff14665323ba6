"""What a grid of training runs reports (``marl_trl.sweep``): per (algorithm, env) the IQM of the final held-out
scores over seeds with a stratified-bootstrap interval (:mod:`.stats`), the periodic-evaluation curves over seeds
as one PNG, and the runs in the JSON layout the ``marl-eval`` package reads.

Everything here works on *run records*, plain dicts of one run each (``marl_trl.trainer.sweeps.run_record`` makes
them from a ``TrainResult``)::

    {"algorithm": "vdn", "env": "navigation", "seed": 0, "run_dir": "...", "frames": 300,
     "eval_return": -88.1, "normalized_score": 0.41,          # the final held-out evaluation (score None: no oracle)
     "evals": [{"step_count": 100, "return": -95.2, "normalized_score": 0.2}, ...]}   # the periodic evaluations

The score of a run is its ``normalized_score`` where the env has an oracle, else its ``eval_return``.

marl-eval's raw-data layout (instadeepai/marl-eval, README "Data Structure for Raw Experiment data")::

    {env_name: {task_name: {algorithm: {"run_<seed>": {"step_<i>": {"step_count": int, "<metric>": [values]},
                                                       ..., "absolute_metrics": {"<metric>": [values]}}}}}}

Here ``env_name`` is ``"marl_trl"`` (the suite) and each registered env is a task of it, so marl-eval aggregates
over the envs of a sweep the way it does over the tasks of a benchmark. The metrics are ``return`` (and
``normalized_score`` when every run has one); each list holds one value, the mean over that evaluation's episodes
(marl-eval takes one value per metric computed over many episodes), and ``absolute_metrics`` (the last key of a run,
where marl-eval looks for it) is the held-out evaluation. Pass ``metrics_to_normalize=["return"]`` to marl-eval.

>>> records = [{"algorithm": "vdn", "env": "two_step", "seed": s, "run_dir": f"r{s}", "frames": 200,
...             "eval_return": r, "normalized_score": None,
...             "evals": [{"step_count": 100, "return": r - 1}, {"step_count": 200, "return": r}]}
...            for s, r in enumerate([6.0, 7.0, 8.0])]
>>> row = summarize_grid(records, reps=200)[0]
>>> row["metric"], row["scores"], row["iqm"]
('eval_return', [6.0, 7.0, 8.0], 7.0)
>>> run = marl_eval_data(records)["marl_trl"]["two_step"]["vdn"]["run_0"]
>>> list(run), run["step_1"], run["absolute_metrics"]
(['step_0', 'step_1', 'absolute_metrics'], {'step_count': 200, 'return': [6.0]}, {'return': [6.0]})

References:
    Agarwal et al., Deep Reinforcement Learning at the Edge of the Statistical Precipice, NeurIPS 2021.
    https://arxiv.org/abs/2108.13264
    Gorsane et al., Towards a Standardised Performance Evaluation Protocol for Cooperative MARL, NeurIPS 2022.
    https://arxiv.org/abs/2209.10485
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .stats import aggregate

__all__ = ["MARL_EVAL_ENV", "marl_eval_data", "plot_grid_curves", "run_score", "summarize_grid"]

#: the ``env_name`` of the marl-eval JSON: the suite, whose tasks are the registered envs
MARL_EVAL_ENV = "marl_trl"


def run_score(record: dict) -> tuple[str, float]:
    """``(metric, value)`` of a run's final held-out score: ``normalized_score`` where the env has an oracle, else
    ``eval_return``."""
    if record.get("normalized_score") is not None:
        return "normalized_score", float(record["normalized_score"])
    return "eval_return", float(record["eval_return"])


def _groups(records: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The records by (algorithm, env), in the order the grid ran them."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["algorithm"], r["env"]), []).append(r)
    return groups


def summarize_grid(records: list[dict], reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> list[dict]:
    """One row per (algorithm, env): :func:`~marl_trl.evaluation.stats.aggregate` of its runs' final scores (IQM,
    its stratified-bootstrap ``confidence`` interval over ``reps`` resamples, mean, std, ...) with the metric, and
    the per-seed scores, frames and run folders."""
    rows = []
    for (algorithm, env), runs in _groups(records).items():
        metrics = {run_score(r)[0] for r in runs}
        if len(metrics) > 1:  # the same env and settings give every seed the same kind of score
            raise ValueError(f"{algorithm} on {env}: some runs have a normalized score and some do not ({metrics}); "
                             f"runs of one (algorithm, env) must share their env arguments and episode cap.")
        scores = [run_score(r)[1] for r in runs]
        rows.append({"algorithm": algorithm, "env": env, "metric": metrics.pop(), "confidence": confidence,
                     **aggregate(np.asarray(scores), reps=reps, confidence=confidence, seed=seed),
                     "seeds": [r["seed"] for r in runs], "scores": scores, "frames": [r["frames"] for r in runs],
                     "run_dirs": [r["run_dir"] for r in runs]})
    return rows


def marl_eval_data(records: list[dict]) -> dict:
    """The runs as marl-eval's raw-data JSON (layout in the module docstring): ``return`` at every periodic
    evaluation and on the held-out episodes, and ``normalized_score`` as well when every run has it."""
    normalized = all(r.get("normalized_score") is not None and all(e.get("normalized_score") is not None
                                                                    for e in r["evals"]) for r in records)
    out: dict = {MARL_EVAL_ENV: {}}
    for r in records:
        run: dict = {}
        for i, e in enumerate(r["evals"]):
            step = {"step_count": int(e["step_count"]), "return": [float(e["return"])]}
            if normalized:
                step["normalized_score"] = [float(e["normalized_score"])]
            run[f"step_{i}"] = step
        run["absolute_metrics"] = {"return": [float(r["eval_return"])]}  # last: marl-eval reads it there
        if normalized:
            run["absolute_metrics"]["normalized_score"] = [float(r["normalized_score"])]
        out[MARL_EVAL_ENV].setdefault(r["env"], {}).setdefault(r["algorithm"], {})[f"run_{r['seed']}"] = run
    return out


def _curve(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, values [seeds, points])`` at the evaluation frames every run shares."""
    common = sorted(set.intersection(*({e["step_count"] for e in r["evals"]} for r in runs)))
    values = [[next(e[key] for e in r["evals"] if e["step_count"] == f) for f in common] for r in runs]
    return np.asarray(common), np.asarray(values, dtype=np.float64).reshape(len(runs), len(common))


def plot_grid_curves(records: list[dict], path: Path) -> Path:
    """Save the periodic greedy evaluation vs frames as a PNG, one panel per env and one line per (algorithm, env):
    the mean over seeds with a band of ± one standard deviation (the normalized score where every evaluation of the
    line has one, else the episode return); returns the path."""
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    groups = _groups(records)
    envs = list(dict.fromkeys(env for _, env in groups))
    fig = Figure(figsize=(5 * len(envs), 4), dpi=100)
    axes = np.atleast_1d(fig.subplots(1, len(envs), squeeze=False)[0])
    for ax, env in zip(axes, envs):
        ylabels = set()
        for (algorithm, e), runs in groups.items():
            if e != env or not all(r["evals"] for r in runs):
                continue
            key = "normalized_score" if all(ev.get("normalized_score") is not None
                                            for r in runs for ev in r["evals"]) else "return"
            frames, values = _curve(runs, key)
            mean, std = values.mean(axis=0), values.std(axis=0)
            (line,) = ax.plot(frames, mean, marker="o", ms=3, label=f"{algorithm} ({len(runs)} seeds)")
            ax.fill_between(frames, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
            ylabels.add("normalized score" if key == "normalized_score" else "episode return")
        ax.set_title(env)
        ax.set_xlabel("frames")
        ax.set_ylabel(" / ".join(sorted(ylabels)) + " (greedy eval, mean ± std)")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)
