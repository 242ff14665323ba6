"""How often a trained policy stalls on Level-Based Foraging: why a greedy policy can score below its sampled self, or
below random.

Level-Based Foraging is deterministic: an action that changes nothing (NONE; LOAD with no food beside the agent or
too little level in its group; a move off the field, onto food or into a cell another agent keeps) leaves the state
as it was, so a greedy feed-forward policy sees the same observation again and picks the same action again, for the
rest of the episode. For each run folder given, the final policy of its checkpoint plays the held-out episodes of the
presets' protocol (``num_envs=2000`` rows, seed 1000003) greedily and, for a stochastic actor, sampled as trained;
per mode a row holds the team return (the agents' rewards summed, EPyMARL's metric), the share of agent-steps spent
on each action, ``solved`` (the share of episodes that ended with every food eaten), ``episode_steps`` and
``stalled``: the share of the steps of unfinished episodes on which the env's global state (every
agent's and food's position and level) did not change, and where each agent's steps went when its own position did
not change and no food was eaten: ``stay_wait_load`` (LOAD beside food: waiting for a group of enough level),
``stay_idle_load`` (LOAD with no food beside it), ``stay_blocked`` (a move that did not happen: off the field, onto
food, or a cell two agents claimed) and ``stay_none`` (NONE), as shares of all agent-steps.

    python benchmarks/greedy_stalls.py runs/qmix-Foraging-10x10-3p-3f-v3-20261225-110044-seed0 [RUN ...]

One row of benchmark ``greedy_stalls`` per (run folder, mode) in the results store; the table is printed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from marl_trl.envs import core_class
from results_io import add_run  # benchmarks/ is on sys.path
from results_store import DEFAULT_KEY
from torchrl.envs.utils import set_exploration_type, step_mdp

import marl_trl
from marl_trl.algorithms.registry import policy_from_checkpoint
from marl_trl.checkpoint import load_checkpoint, run_checkpoint
from marl_trl.environments import innermost
from marl_trl.evaluation.episodes import exploration_type, exploration_used
from marl_trl.evaluation.protocol import HELDOUT_SEED
from marl_trl.nn.recurrent import recurrent_env

NAME = "greedy_stalls"
ACTIONS = ("none", "north", "south", "west", "east", "load")  # envs.core.lbf's action indices
LOAD = ACTIONS.index("load")
IDLE = ("wait_load", "idle_load", "blocked", "none")  # an agent's steps that changed nothing, by kind
KEY = (*DEFAULT_KEY, "mode")  # a run's greedy and sampled rows are two measurements


def stalls(run: str | Path, episodes: int = 2000, seed: int = HELDOUT_SEED) -> list[dict]:
    """One row per mode (greedy; sampled too for a stochastic actor): the team return, action shares and stalled
    share of the policy of run folder ``run`` on ``episodes`` held-out Level-Based Foraging episodes."""
    ckpt = load_checkpoint(run_checkpoint(run))
    base = marl_trl.make_env(ckpt["env_name"], num_envs=episodes, seed=seed, **ckpt["env_kwargs"])
    if not isinstance(getattr(innermost(base), "core", None), core_class("lbf")):
        raise ValueError(f"{run}: trained on {ckpt['env_name']!r}; this benchmark reads Level-Based Foraging's "
                         f"state and actions (env 'lbf' or a 'Foraging-...' task id).")
    policy, _ = policy_from_checkpoint(ckpt, base, path=run)
    env = recurrent_env(base, policy)
    modes = ["deterministic"] + (["random"] if exploration_used(policy, "random")[0] == "random" else [])
    return [{"run": Path(run).name, "algorithm": ckpt["algorithm"], "env": ckpt["env_name"],
             "env_kwargs": ckpt["env_kwargs"], "seed": ckpt["seed"], "frames": ckpt["frames"], "mode": mode,
             "episodes": episodes, "heldout_seed": seed, **play(env, policy, mode, episodes, seed)} for mode in modes]


def play(env, policy, mode: str, episodes: int, seed: int) -> dict:
    """The first episode of each of ``env``'s ``episodes`` rows under exploration ``mode``: team return, ``solved``
    (the share of episodes that ended with every food eaten), ``episode_steps`` (their mean length), stalled share
    and action shares."""
    env.set_seed(seed)  # the episodes marl_trl.evaluation.heldout_evaluation plays
    food = innermost(env).core.max_num_food  # the state: food (row, col, level) triples, then the agents'
    actions, idle = torch.zeros(len(ACTIONS)), torch.zeros(len(IDLE))
    team = torch.zeros(episodes)
    live = torch.ones(episodes, dtype=torch.bool)
    solved = torch.zeros(episodes, dtype=torch.bool)
    stalled = steps = 0
    with torch.random.fork_rng(devices=[]), set_exploration_type(exploration_type(mode)), torch.no_grad():
        torch.manual_seed(seed)
        td = env.reset()
        while live.any():
            td = policy(td)
            action = td["agents", "action"]
            action = action.argmax(-1) if action.dim() == td["agents", "observation"].dim() else action  # one-hot
            actions += torch.bincount(action[live].flatten(), minlength=len(ACTIONS)).float()
            td = env.step(td)
            same = (td["next", "state"] == td["state"]).all(-1)
            idle += idle_counts(td["state"], td["next", "state"], action, food, live)
            stalled += int((same & live).sum())
            steps += int(live.sum())
            team += torch.where(live, td["next", "agents", "reward"].sum((-2, -1)), 0.0)
            solved |= live & td["next", "terminated"].reshape(episodes)  # LBF terminates when no food is left
            live &= ~td["next", "done"].reshape(episodes)
            td = step_mdp(td)
    return {"return": float(team.mean()), "solved": float(solved.float().mean()), "episode_steps": steps / episodes,
            "stalled": stalled / steps,
            **{f"share_{a}": float(c) for a, c in zip(ACTIONS, actions / actions.sum())},
            **{f"stay_{k}": float(c) for k, c in zip(IDLE, idle / actions.sum())}}


def idle_counts(state: torch.Tensor, after: torch.Tensor, action: torch.Tensor, food: int,
                live: torch.Tensor) -> torch.Tensor:
    """Agent-steps of the ``live`` rows on which the agent stayed where it was and no food was eaten, by
    :data:`IDLE` kind, from the global states before and after the step (``[B, 3 * food + 3 * players]``) and the
    actions ``[B, players]``."""
    items = state[:, :3 * food].unflatten(-1, (food, 3))  # [B, F, (row, col, level)]
    pos, pos_after = (s[:, 3 * food:].unflatten(-1, (-1, 3))[..., :2] for s in (state, after))  # [B, n, 2]
    eaten = (after[:, 2:3 * food:3] == 0).sum(-1) > (state[:, 2:3 * food:3] == 0).sum(-1)  # [B]
    stayed = (pos == pos_after).all(-1) & (live & ~eaten)[:, None]  # [B, n]
    beside = ((items[:, None, :, :2] - pos[:, :, None]).abs().sum(-1) == 1) & (items[:, None, :, 2] > 0)
    load = action == LOAD
    kinds = (load & beside.any(-1), load & ~beside.any(-1), (action != LOAD) & (action != 0), action == 0)
    return torch.stack([(stayed & k).sum() for k in kinds]).float()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders (each with its checkpoint.pt)")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--note", default="", help="what else ran on the machine, kept in each row")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for run in args.runs:
        for row in stalls(run, args.episodes):
            row = {**row, "threads": torch.get_num_threads(), "note": args.note}
            add_run(NAME, row, key=KEY)
            print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), flush=True)


if __name__ == "__main__":
    main()
