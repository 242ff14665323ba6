"""League self-play in AlphaStar's manner, on a two-group env (simple_tag: adversaries vs prey).

Every generation, for each group:

- its **main agent** keeps training (one :func:`marl_trl.train` run resumed from its checkpoint) against the pool of
  frozen checkpoints of the other group, each env row played by one of them (:class:`OpponentPool`), the opponents
  drawn by prioritised fictitious self-play: an opponent the main beats with probability ``p`` weighs
  ``(1 − p)²`` (``pfsp="hard"``), so the ones it still loses to come back most;
- its **main exploiter** is trained from scratch only against the other group's current main agent, to find what
  that main cannot handle;
- both are frozen into the pool, and every new checkpoint plays every checkpoint of the other group
  (``eval_episodes`` greedy episodes on seed ``eval_seed``): the payoff matrix, from which Elo ratings of every
  checkpoint are fitted (Bradley–Terry; :func:`marl_trl.selfplay.ratings.elo_ratings`).

Generation 0 trains the mains against uniformly random opponents (the pool's first entries). The league's state —
entries, payoff, ratings after every generation, its arguments — is ``log_dir/league.json``, written after every
generation; ``league(..., resume=True)`` continues from the last finished one.

>>> import tempfile
>>> out = league(generations=1, frames_per_generation=400, eval_episodes=8, log_dir=tempfile.mkdtemp(),
...              overrides={"frames_per_batch": 200, "minibatch_size": 100, "num_epochs": 1}, num_envs=8)
>>> sorted(out.entries)
['adversaries-main-g0', 'adversaries-random', 'agents-main-g0', 'agents-random']
>>> len(out.payoff), sorted(out.ratings_history[-1]) == sorted(out.entries)
(4, True)
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictSequential

from ..algorithms import list_algorithms
from ..algorithms.groups import OpponentPool, make_fixed_policy
from ..algorithms.registry import group_policy_from_checkpoint
from ..environments import group_map, make_env
from ..evaluation.episodes import episode_returns
from ..presets import RECIPES
from ..trainer.training import train
from .payoff import CATCH_REWARD, write_report
from .ratings import PFSP_KINDS, elo_ratings, pfsp_weights

__all__ = ["CATCH_REWARD", "LeagueResult", "league", "play_match", "tag_outcome"]

#: the measured recipe (presets.toml) each learner trains with unless ``overrides`` says otherwise
LEARNER_RECIPES = {"mappo": "ppo_fast", "ippo": "ppo_fast", "maddpg": "ddpg_fast", "iddpg": "ddpg_fast",
                   "masac": "sac_fast", "isac": "sac_fast"}


def tag_outcome(returns: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """simple_tag's result of each episode for the adversaries: 1 when they caught the prey at least once."""
    return (returns["adversaries"] >= CATCH_REWARD - 1e-6).float()


@dataclass
class LeagueResult:
    """What :func:`league` returns (and ``league.json`` holds).

    Attributes:
        entries: ``{name: {"group", "role" ("random" | "main" | "exploiter"), "generation", "checkpoint"}}``.
        payoff: one record per match-up: ``{"row", "col", "episodes", "wins" (of the row, first group), "returns":
            {group: mean episode return}}`` (simple_tag: ``returns["adversaries"] / 10`` is catches per episode).
        ratings_history: the Elo rating of every entry after each generation.
        log_dir: where the checkpoints, ``league.json``, ``payoff.md`` and the PNGs went.
    """

    entries: dict
    payoff: list
    ratings_history: list
    log_dir: str
    args: dict = field(default_factory=dict)
    #: :func:`marl_trl.selfplay.payoff.forgetting_checks` of the last generation (not stored in ``league.json``)
    checks: dict = field(default_factory=dict, repr=False)

    def mains(self, group: str) -> list[str]:
        """The main agent's checkpoints of ``group``, generation order."""
        return sorted((n for n, e in self.entries.items() if e["group"] == group and e["role"] == "main"),
                      key=lambda n: self.entries[n]["generation"])


def _entry_policy(entry: dict, env, root: Path, cache: dict):
    key = (entry["checkpoint"], entry["group"], id(env))
    if key not in cache:
        cache[key] = (make_fixed_policy(env, entry["group"]) if entry["checkpoint"] is None else
                      group_policy_from_checkpoint(root / entry["checkpoint"], env, entry["group"]))
    return cache[key]


def play_match(policies, env, seed: int) -> dict[str, torch.Tensor]:
    """One greedy episode per row of ``env`` (seeded ``seed``, torch's RNG too: random players) with every group
    played by its module of ``policies``; ``{group: returns [rows]}``."""
    torch.manual_seed(seed)
    return episode_returns(env, TensorDictSequential(*policies), env.batch_size[0], seed=seed, one_per_row=True)


def _play(state: LeagueResult, env, row: str, col: str, outcome: Callable, seed: int, cache: dict) -> dict:
    root, groups = Path(state.log_dir), state.args["groups"]
    returns = play_match([_entry_policy(state.entries[n], env, root, cache) for n in (row, col)], env, seed)
    return {"row": row, "col": col, "episodes": int(env.batch_size[0]), "wins": float(outcome(returns).sum()),
            "returns": {g: float(returns[g].mean()) for g in groups}}


def _evaluate_new(state: LeagueResult, env, outcome: Callable, cache: dict) -> None:
    """Play every match-up of the pool not played yet; then rate every entry."""
    groups, seed = state.args["groups"], state.args["eval_seed"]
    done = {(r["row"], r["col"]) for r in state.payoff}
    rows = [n for n, e in state.entries.items() if e["group"] == groups[0]]
    cols = [n for n, e in state.entries.items() if e["group"] == groups[1]]
    state.payoff += [_play(state, env, r, c, outcome, seed, cache) for r in rows for c in cols if (r, c) not in done]
    wins, games = np.zeros((len(rows), len(cols))), np.zeros((len(rows), len(cols)))
    for rec in state.payoff:
        i, j = rows.index(rec["row"]), cols.index(rec["col"])
        wins[i, j], games[i, j] = rec["wins"], rec["episodes"]
    r_elo, c_elo = elo_ratings(wins, games)
    state.ratings_history.append({**dict(zip(rows, r_elo.tolist())), **dict(zip(cols, c_elo.tolist()))})


def _win_rate(state: LeagueResult, me: str, opponent: str) -> float:
    """P(``me`` wins) against ``opponent`` from the payoff (nan when they never played)."""
    first = state.entries[me]["group"] == state.args["groups"][0]
    row, col = (me, opponent) if first else (opponent, me)
    rec = next((r for r in state.payoff if r["row"] == row and r["col"] == col), None)
    if rec is None:
        return float("nan")
    p = rec["wins"] / rec["episodes"]
    return p if first else 1.0 - p


def _run(state: LeagueResult, group: str, opponent_module, name: str, frames: int, seed: int, resume: bool) -> Path:
    a = state.args
    other = next(g for g in a["groups"] if g != group)
    run_dir = Path(state.log_dir) / "runs" / name
    algorithm = a["learners"][group]
    overrides = {} if resume else {**{k: v for k, v in RECIPES.get(LEARNER_RECIPES.get(algorithm), {}).items()
                                      if k != "num_envs"}, **a["overrides"]}
    train({group: algorithm, other: opponent_module}, env=a["env"], total_frames=frames, progress=a["progress"],
          logger=None, eval_episodes=a["eval_episodes"], heldout_episodes=a["eval_episodes"], log_dir=run_dir,
          **({"resume": run_dir / "checkpoint.pt"} if resume else
             {"env_kwargs": a["env_kwargs"], "seed": seed, "num_envs": a["num_envs"]}), **overrides)
    return run_dir / "checkpoint.pt"


def _freeze(state: LeagueResult, ckpt: Path, group: str, role: str, generation: int) -> None:
    name = f"{group}-{role}-g{generation}"
    rel = Path("pool") / f"{name}.pt"
    (Path(state.log_dir) / "pool").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ckpt, Path(state.log_dir) / rel)
    state.entries[name] = {"group": group, "role": role, "generation": generation, "checkpoint": str(rel)}


def _generation(state: LeagueResult, g: int, env, cache: dict) -> None:
    a, root = state.args, Path(state.log_dir)
    frozen = []
    for k, group in enumerate(a["groups"]):
        other = a["groups"][1 - k]
        pool = [n for n, e in state.entries.items() if e["group"] == other]
        main = state.mains(group)[-1] if state.mains(group) else None
        weights = pfsp_weights([_win_rate(state, main, o) if main else 0.5 for o in pool], a["pfsp"])
        opponents = OpponentPool([_entry_policy(state.entries[o], env, root, cache) for o in pool], other,
                                 weights=weights, rows=a["num_envs"], seed=a["seed"] * 1000 + 10 * g + k)
        ckpt = _run(state, group, opponents, f"{group}-main", (g + 1) * a["frames_per_generation"],
                    a["seed"] + k, resume=g > 0)
        frozen.append((ckpt, group, "main"))
        if g > 0 and a["exploiter_frames"]:
            target = _entry_policy(state.entries[state.mains(other)[-1]], env, root, cache)
            ckpt = _run(state, group, target, f"{group}-exploiter-g{g}", a["exploiter_frames"],
                        a["seed"] * 1000 + 10 * g + k + 2, resume=False)
            frozen.append((ckpt, group, "exploiter"))
    for ckpt, group, role in frozen:  # the mains of this generation trained against the same pools
        _freeze(state, ckpt, group, role, g)


def league(env: str = "simple_tag", learners: Mapping[str, str] | None = None, generations: int = 4,
           frames_per_generation: int = 200_000, exploiter_frames: int | None = None, pfsp: str = "hard",
           eval_episodes: int = 200, eval_seed: int = 4242, seed: int = 0, num_envs: int = 96,
           env_kwargs: dict | None = None, outcome: Callable | None = None, log_dir: str | os.PathLike = "runs/league",
           resume: bool = False, overrides: dict | None = None, progress: bool = False) -> LeagueResult:
    """Train a league on a two-group env; return its entries, payoff and ratings (see the module docstring).

    Args:
        env: a registered env with two agent groups (default ``"simple_tag"``).
        learners: ``{group: algorithm}`` of the multi-group actor-critic family (default MAPPO for both groups);
            each learns with its measured recipe (``LEARNER_RECIPES``) plus ``overrides``.
        generations: generations to train (with ``resume``: in all).
        frames_per_generation: frames each main agent trains per generation.
        exploiter_frames: frames of each main exploiter (from generation 1; default half a generation; 0: none).
        pfsp: opponent weighting, ``"hard"`` (AlphaStar's ``(1 − p)²``), ``"variance"`` or ``"uniform"``.
        eval_episodes / eval_seed: the greedy episodes of every match-up (one per env row) and their seed.
        outcome: ``returns -> [episodes]`` wins of the first group (default for simple_tag: :func:`tag_outcome`).
        resume: continue the league in ``log_dir`` from its last finished generation.
    """
    groups = list(group_map(make_env(env, num_envs=1, **(env_kwargs or {}))))
    learners = dict(learners or {g: "mappo" for g in groups})
    if len(groups) != 2 or sorted(learners) != sorted(groups):
        raise ValueError(f"league needs an env with two agent groups and one learner per group; {env!r} has "
                         f"groups {groups}, learners given for {sorted(learners)}.")
    bad = [a for a in learners.values() if a not in list_algorithms() or a not in LEARNER_RECIPES]
    if bad:
        raise ValueError(f"league learners must be per-group actor-critic algorithms {sorted(LEARNER_RECIPES)}, "
                         f"got {bad}.")
    if outcome is None and env != "simple_tag":
        raise ValueError(f"league needs to know who won an episode of {env!r}: pass outcome=fn(returns) -> "
                         f"[episodes] wins of group {groups[0]!r} (simple_tag has a default, catches >= 1).")
    if pfsp not in PFSP_KINDS:
        raise ValueError(f"pfsp must be one of {list(PFSP_KINDS)}, got {pfsp!r}.")
    for arg, v in (("generations", generations), ("frames_per_generation", frames_per_generation),
                   ("eval_episodes", eval_episodes), ("num_envs", num_envs)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{arg} must be an int >= 1, got {v!r}.")
    args = {"env": env, "env_kwargs": dict(env_kwargs or {}), "groups": groups, "learners": learners,
            "frames_per_generation": frames_per_generation, "pfsp": pfsp, "eval_episodes": eval_episodes,
            "eval_seed": eval_seed, "seed": seed, "num_envs": num_envs, "overrides": dict(overrides or {}),
            "exploiter_frames": frames_per_generation // 2 if exploiter_frames is None else int(exploiter_frames),
            "progress": progress}
    args = json.loads(json.dumps(args))  # as league.json will hold them (tuples become lists)
    root = Path(log_dir)
    state_file = root / "league.json"
    if resume:
        if not state_file.is_file():
            raise ValueError(f"resume=True, but {state_file} does not exist; start the league without resume.")
        state = LeagueResult(**{k: v for k, v in json.loads(state_file.read_text()).items() if k != "checks"})
        if {k: v for k, v in state.args.items() if k != "progress"} != {k: v for k, v in args.items()
                                                                        if k != "progress"}:
            raise ValueError(f"resume=True with other arguments than the league in {root} was started with "
                             f"({state.args}); pass the same ones.")
        state.log_dir = str(root)
    else:
        state = LeagueResult({f"{g}-random": {"group": g, "role": "random", "generation": -1, "checkpoint": None}
                              for g in groups}, [], [], str(root), args)
    root.mkdir(parents=True, exist_ok=True)
    eval_env = make_env(env, num_envs=eval_episodes, seed=eval_seed, **args["env_kwargs"])
    outcome, cache = outcome or tag_outcome, {}
    if not state.ratings_history:
        _evaluate_new(state, eval_env, outcome, cache)  # random vs random: where the ratings start
    for g in range(len(state.ratings_history) - 1, generations):
        _generation(state, g, eval_env, cache)
        _evaluate_new(state, eval_env, outcome, cache)
        state_file.write_text(json.dumps({k: v for k, v in state.__dict__.items() if k != "checks"}, indent=1))
        state.checks = write_report(state.__dict__, root)
    return state
