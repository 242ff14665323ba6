"""One value-based run on navigation ``observe_agents=True`` under the held-out protocol, for the ablations of issue 10
(GRU agents, TD(lambda), double Q, QPLEX against QMIX).

The base recipe is the ``value_navigation`` one of ``marl_trl/presets.toml`` (64 envs, gamma 0.97, lr 1e-3, batch 512,
128x128 agents) with 1,600 frames per batch (64 whole 25-step episodes, so GRU sequences are whole episodes) and
200,000 frames; ``CONFIG`` (JSON) overrides it. Adds one row of benchmark ``value_targets_navigation`` to the
results store (held-out normalized score on 2,000 episodes, or the env's own metric such as SMAX's win rate,
return, wall time, the periodic evaluations' scores). ``TORCH_THREADS`` (default 1) sets torch's threads; ``RUN_NOTE``
(optional) is stored with the row as its ``note``: what else ran on the machine.

    python benchmarks/value_targets_navigation.py qmix-gru-lambda-dq qmix '{"agent_net": "gru", "td_lambda": 0.6,
        "double_q": true}' 0
    python benchmarks/value_targets_navigation.py qmix-spread qmix '{}' 0 simple_spread '{}'
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import results_store
import torch
from results_io import append_line, score_fields  # benchmarks/ is on sys.path

import marl_trl

OUT = Path(__file__).resolve().parent / "results" / "value_targets_navigation.jsonl"
BASE = dict(num_envs=64, frames_per_batch=1600, gamma=0.97, lr=1e-3, batch_size=512, hidden_sizes=(128, 128),
            total_frames=200_000)


def main(label: str, algorithm: str, config: str = "{}", seed: str = "0", *, base: dict = BASE,
         out_path: Path = OUT, env: str = "navigation", env_kwargs: dict | None = None,
         preset: str | None = None, extra: dict | None = None) -> dict:
    """Train ``algorithm`` on ``env`` (``env_kwargs``; navigation's default ``observe_agents=True``) from ``preset``
    (default none) and ``base`` updated by the JSON ``config``, on seed ``seed``; add the result row to the store
    beside ``out_path`` (as benchmark ``out_path``'s stem), with ``extra``'s fields. The row is a run of ``preset``
    when the settings put over it are the preset's own (:func:`results_store.measures_preset`)."""
    torch.set_num_threads(int(os.environ.get("TORCH_THREADS", "1")))  # 1 unless asked
    overrides = json.loads(config)
    t = time.time()
    if env_kwargs is None:  # the issue-10 task on navigation; another env's own defaults
        env_kwargs = {"observe_agents": True} if env == "navigation" else {}
    r = marl_trl.train(algorithm, env=env, env_kwargs=env_kwargs, seed=int(seed), progress=False, logger=None,
                       preset=preset, **{**base, **overrides})
    frames = r.history[-1]["frames"] if r.history else None
    out = {"label": label, "algo": algorithm, "preset": preset, "env": env, "env_kwargs": env_kwargs, "kw": overrides,
           "seed": int(seed), "frames": frames, "threads": torch.get_num_threads(), "score": r.normalized_score,
           "return": r.eval_return, "wall_s": time.time() - t, "selected_frames": r.selected_frames,
           "last_logs": {k: round(v, 4) for k, v in r.history[-1].items() if isinstance(v, float)},
           "curve": [round(h["eval/normalized_score"], 3) for h in r.history if "eval/normalized_score" in h],
           **{f"heldout_{k}": v for k, v in (r.heldout or {}).items() if k in ("random", "oracle")}}
    if not out["curve"]:  # an env without an oracle (LBF, SMAX): the periodic evaluations' mean returns
        out["curve_return"] = [[h["frames"], round(h["eval/episode_return"], 4)] for h in r.history
                               if "eval/episode_return" in h]
    out.update(extra or {})
    if os.environ.get("RUN_NOTE"):  # the load the run shared the machine with, in words
        out["note"] = os.environ["RUN_NOTE"]
    if r.heldout and r.normalized_score is None:  # an env scored by its own metric (SMAX: the share of battles won)
        out.update(score_fields(r.policy, env, env_kwargs, r.heldout))
    measured = preset if results_store.measures_preset(preset, {**base, **overrides}, frames) else None
    return append_line(out_path, out, echo=True, preset=measured)


if __name__ == "__main__":
    # optional 5th and 6th arguments: the env name and its arguments as JSON
    args = sys.argv[1:]
    env_args = dict(zip(("env", "env_kwargs"), args[4:6]))
    if "env_kwargs" in env_args:
        env_args["env_kwargs"] = json.loads(env_args["env_kwargs"])
    main(*args[:4], **env_args)
