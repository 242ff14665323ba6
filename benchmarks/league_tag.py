"""League self-play on simple_tag against plain self-play, same learner, same frames per group.

    python benchmarks/league_tag.py --generations 4 --frames-per-generation 200000
    python benchmarks/league_tag.py --generations 4 --frames-per-generation 200000 --resume   # after a stop

1. ``marl_trl.league(env="simple_tag", generations=G, frames_per_generation=F)``: MAPPO main agents for both groups
   (the ``ppo_fast`` recipe), PFSP over the frozen pool, main exploiters from generation 1 (F / 2 frames each).
2. Plain self-play: ``marl_trl.train("mappo", env="simple_tag", total_frames=G * F)`` with the same recipe, both
   groups learning at once (each group sees G * F frames, as each league main does).
3. Cross-play on the league's evaluation episodes (200 greedy episodes, seed 4242): self-play's final adversaries
   and prey against each other and against the league's final mains.

One row of benchmark ``league_tag`` in the results store: the league's entries, payoff table and rating history
(``league.json`` of its run folder), the checks and cross-play beside them; the run folder (``--log-dir``) keeps the
checkpoints and the payoff / rating pictures; the summary is printed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from results_io import machine, save  # benchmarks/ is on sys.path

import marl_trl
from marl_trl.algorithms.groups import group_module
from marl_trl.algorithms.registry import group_policy_from_checkpoint
from marl_trl.presets import RECIPES
from marl_trl.selfplay.league_play import CATCH_REWARD, play_match


def catches(adversaries, prey, env, seed: int) -> float:
    return float(play_match([adversaries, prey], env, seed)["adversaries"].mean()) / CATCH_REWARD


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generations", type=int, default=4)
    ap.add_argument("--frames-per-generation", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--log-dir", default="runs/league-bench")
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default="league", help="the run's name in the store (one per seed)")
    args = ap.parse_args()
    start = time.perf_counter()
    out = marl_trl.league(env="simple_tag", generations=args.generations,
                          frames_per_generation=args.frames_per_generation, seed=args.seed, log_dir=args.log_dir,
                          resume=args.resume)
    league_s = time.perf_counter() - start
    recipe = {k: v for k, v in RECIPES["ppo_fast"].items() if k != "num_envs"}
    start = time.perf_counter()
    plain = marl_trl.train("mappo", env="simple_tag", total_frames=args.generations * args.frames_per_generation,
                           seed=args.seed, num_envs=out.args["num_envs"], progress=False, logger=None,
                           heldout_episodes=out.args["eval_episodes"], **recipe)
    plain_s = time.perf_counter() - start
    env = marl_trl.make_env("simple_tag", num_envs=out.args["eval_episodes"], seed=out.args["eval_seed"])
    seed = out.args["eval_seed"]
    sp = {g: group_module(plain.policy, g) for g in ("adversaries", "agents")}
    lg = {g: group_policy_from_checkpoint(f"{args.log_dir}/{out.entries[out.mains(g)[-1]]['checkpoint']}", env, g)
          for g in ("adversaries", "agents")}
    cross = {"selfplay_adv_vs_selfplay_prey": catches(sp["adversaries"], sp["agents"], env, seed),
             "league_adv_vs_league_prey": catches(lg["adversaries"], lg["agents"], env, seed),
             "league_adv_vs_selfplay_prey": catches(lg["adversaries"], sp["agents"], env, seed),
             "selfplay_adv_vs_league_prey": catches(sp["adversaries"], lg["agents"], env, seed)}
    summary = {"machine": machine(), "note": args.note, "generations": args.generations,
               "frames_per_generation": args.frames_per_generation, "league_wall_s": league_s,
               "selfplay_wall_s": plain_s, "threads": torch.get_num_threads(), "checks": out.checks, "cross": cross}
    league = json.loads(Path(args.log_dir, "league.json").read_text())
    summary.pop("league_wall_s")  # the row's wall_s
    save(args.out, {**summary, **league, "algorithm": league["args"]["learners"], "env": league["args"]["env"],
                    "env_kwargs": league["args"]["env_kwargs"], "seed": league["args"]["seed"], "wall_s": league_s},
         benchmark="league_tag")
    c = out.checks
    md = [f"`python benchmarks/league_tag.py --generations {args.generations} --frames-per-generation "
          f"{args.frames_per_generation} --seed {args.seed} --out {args.out}` ({machine()}, torch threads "
          f"{torch.get_num_threads()}). {args.note}",
          f"League {league_s:.0f} s, plain self-play {plain_s:.0f} s.", "",
          "| final league adversaries vs | catches | first-generation adversaries' catches |", "|---|---:|---:|"]
    md += [f"| {k} | {v['final']:.2f} | {v['first']:.2f} |" for k, v in c["final_main_vs_earlier"].items()]
    md += [f"\nNo forgetting (final ≥ first against every earlier prey): **{c['final_main_keeps_up']}**", "",
           "| adversaries | catches vs final league prey | catches vs first-generation prey |", "|---|---:|---:|"]
    md += [f"| {k} | {v['final']:.2f} | {v['first']:.2f} |" for k, v in c["final_prey_vs_every"].items()]
    md += [f"\nFinal prey caught less by every adversary than the first prey: **{c['final_prey_improves']}**", "",
           "| cross-play (200 episodes, seed 4242) | catches per episode |", "|---|---:|"]
    md += [f"| {k} | {v:.2f} |" for k, v in cross.items()]
    print("\n".join(md))


if __name__ == "__main__":
    main()
