"""How much of a Level-Based Foraging task a scripted team solves, on the learners' own held-out episodes: the
reference a learner's team return is read against, beside random.

A learner's 0.3 team return says little alone: is the task hard, or is the learner poor? The ``"planner"`` baseline
of :func:`marl_trl.evaluation.baselines.make_policy` (:func:`envs.core.lbf.planner_actions`: each food gets the
nearest team of agents whose levels suffice, who load once all stand beside it) reads the env's global state, so it
sees everything a learner sees and more (all of the field on the ``-2s`` tasks); it is a heuristic, so an optimal
team scores at least as much. It and the random policy play the presets' held-out episodes (``num_envs=2000`` rows,
seed 1000003, the first episode of each: :func:`greedy_stalls.play`, whose greedy return is the held-out protocol's),
and a row per (task, policy) holds the team return (the agents' rewards summed, EPyMARL's metric: 1 = every food
eaten), ``solved`` (the share of episodes that ended with every food eaten), ``episode_steps``, the stalled share and
the action shares. ``docs/results/published.md`` shows the planner's figure beside EPyMARL's and ours.

    python benchmarks/lbf_planner.py                                   # EPyMARL's LBF tasks
    python benchmarks/lbf_planner.py --tasks Foraging-8x8-2p-2f-coop-v3 --episodes 500

One row of benchmark ``lbf_planner`` per (task, policy) in the results store; the table is printed.
"""

from __future__ import annotations

import argparse
import time

import torch
from greedy_stalls import play  # benchmarks/ is on sys.path
from results_io import add_run, team_size
from results_store import DEFAULT_KEY

import marl_trl
from marl_trl.evaluation.baselines import make_policy
from marl_trl.evaluation.protocol import HELDOUT_EPISODES, HELDOUT_SEED

NAME = "lbf_planner"
#: the Level-Based Foraging tasks of EPyMARL's table (benchmarks/published.toml)
TASKS = ("Foraging-8x8-2p-2f-coop-v3", "Foraging-2s-8x8-2p-2f-coop-v3", "Foraging-10x10-3p-3f-v3",
         "Foraging-2s-10x10-3p-3f-v3", "Foraging-15x15-4p-3f-v3")
POLICIES = ("planner", "random")
KEY = (*DEFAULT_KEY, "policy")


def measure(task: str, episodes: int = HELDOUT_EPISODES, seed: int = HELDOUT_SEED) -> list[dict]:
    """One row per policy of :data:`POLICIES` on ``episodes`` held-out episodes of ``task``."""
    rows = []
    for kind in POLICIES:
        env = marl_trl.make_env(task, num_envs=episodes, seed=seed)
        start = time.perf_counter()
        out = play(env, make_policy(kind, env, seed=seed), "deterministic", episodes, seed)
        rows.append({"env": task, "env_kwargs": {}, "policy": kind, "label": f"{task}/{kind}", "seed": seed,
                     "episodes": episodes, "team_players": team_size(task), **out,
                     "wall_s": time.perf_counter() - start})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--episodes", type=int, default=HELDOUT_EPISODES)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--note", default="", help="what else ran on the machine, kept in each row")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for task in args.tasks:
        for row in measure(task, args.episodes):
            add_run(NAME, {**row, "threads": torch.get_num_threads(), "note": args.note}, key=KEY)
            print(f"{task:32s} {row['policy']:8s} team return {row['return']:.4f}  solved {row['solved']:.4f}  "
                  f"steps {row['episode_steps']:.1f}  stalled {row['stalled']:.3f}", flush=True)


if __name__ == "__main__":
    main()
