"""MAPPO, IPPO and MADDPG on navigation (discrete, observe_agents, continuous), simple_spread, simple_tag (adversaries
against random prey, and self-play) and the prisoner's dilemma: returns, normalized scores, catches, action
frequencies, mean ± std over seeds, wall time, learning curves.

    python benchmarks/train_actor_critic.py                  # full table: 3 seeds, each run under 5 minutes (2 cores)
    python benchmarks/train_actor_critic.py --quick          # one seed, small budgets (a smoke run, ~5 minutes in all)
    python benchmarks/train_actor_critic.py --only nav-mappo tag-mappo-vs-random --seeds 0 1

Each run is ``marl_trl.train(...)`` with the algorithm, env, budget and overrides in :data:`RUNS`, and a row of
benchmark ``actor_critic`` in the results store (sweep ``actor_critic_quick`` with ``--quick``; its eval curve in the
row); the sweep's table is printed at the end; the curve pictures go to
``runs/curves/actor_critic/<run>-seed<k>.png`` (the trainer's eval curve; for several groups also every group's
training return; ``runs/`` stays out of git).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch
from results_io import save  # benchmarks/ is on sys.path
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

import marl_trl
from marl_trl.algorithms.groups import make_fixed_policy
from marl_trl.evaluation.protocol import episode_returns
from marl_trl.presets import RECIPES
from marl_trl.selfplay.payoff import CATCH_REWARD  # simple_tag: +10 per adversary/prey contact per step

CURVES = Path(__file__).resolve().parents[1] / "runs" / "curves" / "actor_critic"

#: the measured recipes (marl_trl/presets.py says what each setting bought)
PPO_FAST, DDPG_FAST, SAC_FAST = RECIPES["ppo_fast"], RECIPES["ddpg_fast"], RECIPES["sac_fast"]
#: independent learners on the one-shot prisoner's dilemma: separate networks, no agent id, one step per episode
PD = dict(num_envs=500, frames_per_batch=500, minibatch_size=500, num_epochs=10, share_params=False, agent_id=False,
          lr=1e-3)

#: name -> (algorithm or per-group plan, env, env kwargs, overrides, frames (quick, full))
RUNS: dict[str, tuple] = {
    "nav-mappo": ("mappo", "navigation", {}, PPO_FAST, (144_000, 1_200_000)),
    "nav-ippo": ("ippo", "navigation", {}, PPO_FAST, (144_000, 1_200_000)),
    "nav-obs-mappo": ("mappo", "navigation", {"observe_agents": True}, PPO_FAST, (144_000, 1_200_000)),
    "nav-obs-ippo": ("ippo", "navigation", {"observe_agents": True}, PPO_FAST, (144_000, 1_200_000)),
    "navc-mappo": ("mappo", "navigation", {"continuous_actions": True}, PPO_FAST, (144_000, 1_200_000)),
    "navc-maddpg": ("maddpg", "navigation", {"continuous_actions": True}, DDPG_FAST, (40_000, 500_000)),
    "navc-obs-mappo": ("mappo", "navigation", {"continuous_actions": True, "observe_agents": True}, PPO_FAST,
                       (144_000, 1_200_000)),
    "navc-obs-maddpg": ("maddpg", "navigation", {"continuous_actions": True, "observe_agents": True}, DDPG_FAST,
                        (40_000, 500_000)),
    "spread-mappo": ("mappo", "simple_spread", {}, PPO_FAST, (96_000, 1_000_000)),
    "tag-mappo-vs-random": ({"adversaries": "mappo", "agents": "random"}, "simple_tag", {}, PPO_FAST,
                            (96_000, 1_000_000)),
    "tag-mappo-selfplay": ("mappo", "simple_tag", {}, PPO_FAST, (96_000, 1_000_000)),
    "tag-maddpg-vs-random": ({"adversaries": "maddpg", "agents": "random"}, "simple_tag", {}, DDPG_FAST,
                             (40_000, 400_000)),
    "navc-obs-masac": ("masac", "navigation", {"continuous_actions": True, "observe_agents": True}, SAC_FAST,
                       (40_000, 400_000)),
    "tag-masac-vs-random": ({"adversaries": "masac", "agents": "random"}, "simple_tag", {}, SAC_FAST,
                            (40_000, 400_000)),
    "pd-ippo": ("ippo", "matrix", {"preset": "prisoners_dilemma"}, PD, (25_000, 200_000)),
}


def _group_policy(result, env, group: str):
    """The trained module of ``group`` inside the greedy policy (one module per group, in env order)."""
    return result.parts.policy.module[list(env.group_map).index(group)]


def tag_extras(result, env_kwargs: dict, episodes: int = 200) -> dict:
    """simple_tag: catches per episode (adversary return / 10) of trained vs random adversaries, against random prey,
    and of random adversaries against the trained prey (self-play runs)."""
    env = marl_trl.make_env("simple_tag", num_envs=episodes, seed=7, **env_kwargs)
    rand = {g: make_fixed_policy(env, g) for g in env.group_map}
    trained_adv = _group_policy(result, env, "adversaries")
    out = {}
    torch.manual_seed(7)
    base = episode_returns(env, TensorDictSequential(rand["adversaries"], rand["agents"]), episodes, seed=7)
    out["random_vs_random_catches"] = float(base["adversaries"].mean()) / CATCH_REWARD
    out["random_vs_random_prey_return"] = float(base["agents"].mean())
    torch.manual_seed(7)
    vs = episode_returns(env, TensorDictSequential(trained_adv, rand["agents"]), episodes, seed=7)
    out["trained_vs_random_catches"] = float(vs["adversaries"].mean()) / CATCH_REWARD
    if isinstance(result.parts.loss, dict) and "agents" in result.parts.loss:  # the prey learned too
        torch.manual_seed(7)
        prey = episode_returns(env, TensorDictSequential(rand["adversaries"], _group_policy(result, env, "agents")),
                               episodes, seed=7)
        out["random_vs_trained_prey_catches"] = float(prey["adversaries"].mean()) / CATCH_REWARD
        out["random_vs_trained_prey_return"] = float(prey["agents"].mean())
        out["selfplay_catches"] = result.eval_returns_by_group["adversaries"] / CATCH_REWARD
    return out


def pd_extras(result, env_kwargs: dict, n: int = 2000) -> dict:
    """Prisoner's dilemma: joint action frequencies (0 = cooperate, 1 = defect) of the stochastic and greedy policy."""
    env = marl_trl.make_env("matrix", num_envs=n, seed=7, **env_kwargs)
    out = {}
    for mode, kind in (("stochastic", ExplorationType.RANDOM), ("greedy", ExplorationType.DETERMINISTIC)):
        with torch.no_grad(), set_exploration_type(kind):
            a = result.policy(env.reset())["agents", "action"]  # [n, 2]
        joint = a[:, 0] * 2 + a[:, 1]
        freq = torch.bincount(joint, minlength=4).float() / n
        out[mode] = {"CC": float(freq[0]), "CD": float(freq[1]), "DC": float(freq[2]), "DD": float(freq[3])}
    return out


def plot_groups(history: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    groups = sorted({k.rsplit("/", 1)[1] for h in history for k in h if k.startswith("train/episode_return/")})
    for g in groups:
        pts = [(h["frames"], h[f"train/episode_return/{g}"]) for h in history if f"train/episode_return/{g}" in h]
        ax.plot([f for f, _ in pts], [r for _, r in pts], label=f"{g} (train, exploring)")
    ax.set_xlabel("frames")
    ax.set_ylabel("episode return (group mean)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_one(key: str, seed: int, quick: bool) -> dict:
    algorithm, env_name, env_kwargs, overrides, (quick_frames, full_frames) = RUNS[key]
    frames = quick_frames if quick else full_frames
    log_dir = Path(tempfile.mkdtemp(prefix="marl-trl-ac-"))
    start = time.perf_counter()
    result = marl_trl.train(algorithm, env=env_name, seed=seed, env_kwargs=env_kwargs, total_frames=frames,
                            log_dir=log_dir, progress=False, eval_episodes=200, **overrides)
    wall = time.perf_counter() - start
    CURVES.mkdir(parents=True, exist_ok=True)
    stem = f"{key}-seed{seed}{'-quick' if quick else ''}"
    shutil.copy(log_dir / "learning_curve.png", CURVES / f"{stem}.png")
    if len(result.eval_returns_by_group) > 1:
        plot_groups(result.history, CURVES / f"{stem}-groups.png", f"{key} (seed {seed})")
    shutil.rmtree(log_dir, ignore_errors=True)
    row = {"run": key, "seed": seed, "algorithm": algorithm, "env": env_name, "env_kwargs": env_kwargs,
           "frames": result.history[-1]["frames"], "wall_s": wall, "eval_return": result.eval_return,
           "eval_std": result.eval_std, "returns_by_group": result.eval_returns_by_group,
           "normalized_score": result.normalized_score,
           "curve": [(h["frames"], h.get("eval/normalized_score", h["eval/episode_return"]))
                     for h in result.history if "eval/episode_return" in h]}
    if env_name == "simple_tag":
        row["tag"] = tag_extras(result, env_kwargs)
    if env_name == "matrix":
        row["actions"] = pd_extras(result, env_kwargs)
    return row


def _mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.mean(values), statistics.pstdev(values)


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for key in dict.fromkeys(r["run"] for r in rows):
        rs = [r for r in rows if r["run"] == key]
        s = {"run": key, "seeds": len(rs), "frames": rs[0]["frames"],
             "return": _mean_std([r["eval_return"] for r in rs]),
             "wall_s_mean": statistics.mean(r["wall_s"] for r in rs), "wall_s_max": max(r["wall_s"] for r in rs)}
        scores = [r["normalized_score"] for r in rs if r["normalized_score"] is not None]
        s["score"] = _mean_std(scores) if scores else None
        groups = rs[0]["returns_by_group"]
        if len(groups) > 1:
            s["returns_by_group"] = {g: _mean_std([r["returns_by_group"][g] for r in rs]) for g in groups}
        if "tag" in rs[0]:
            s["tag"] = {k: _mean_std([r["tag"][k] for r in rs]) for k in rs[0]["tag"]}
        if "actions" in rs[0]:
            s["actions"] = {m: {a: _mean_std([r["actions"][m][a] for r in rs]) for a in rs[0]["actions"][m]}
                            for m in rs[0]["actions"]}
        out.append(s)
    return out


def _pm(ms, digits: int = 2) -> str:
    return "n/a" if ms is None else f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def markdown(summary: list[dict], command: str) -> str:
    nav = marl_trl.evaluation.baselines.baseline_returns("navigation")
    navc = marl_trl.evaluation.baselines.baseline_returns("navigation", continuous_actions=True)
    spread = marl_trl.evaluation.baselines.baseline_returns("simple_spread")
    lines = [f"Command: `{command}` (2-core CPU shared with other jobs, torch threads 1). Final greedy eval: 200 "
             f"episodes, eval seed 123. Normalized score: 0 = random, 1 = oracle. Baseline returns (1000 episodes): "
             f"navigation random {nav['random']:.1f} / oracle {nav['oracle']:.1f}; continuous {navc['random']:.1f} / "
             f"{navc['oracle']:.1f}; simple_spread (per-agent) {spread['random']:.1f} / {spread['oracle']:.1f}.", "",
             "| run | seeds | frames | eval return (first group) | normalized score | wall s (mean / max) |",
             "|---|---:|---:|---:|---:|---:|"]
    for s in summary:
        lines.append(f"| {s['run']} | {s['seeds']} | {s['frames']:,} | {_pm(s['return'])} | {_pm(s['score'], 3)} | "
                     f"{s['wall_s_mean']:.0f} / {s['wall_s_max']:.0f} |")
    tag = [s for s in summary if "tag" in s]
    if tag:
        lines += ["", "simple_tag, catches per episode (adversary/prey contact-steps; adversary return / 10), 200 "
                  "episodes against the named opponent:", "",
                  "| run | random adv. vs random prey | trained adv. vs random prey | random adv. vs trained prey | "
                  "trained vs trained | returns by group (self-play eval) |", "|---|---:|---:|---:|---:|---|"]
        for s in tag:
            t = s["tag"]
            by_group = ", ".join(f"{g} {_pm(v)}" for g, v in s.get("returns_by_group", {}).items())
            lines.append(f"| {s['run']} | {_pm(t['random_vs_random_catches'])} | {_pm(t['trained_vs_random_catches'])} "
                         f"| {_pm(t.get('random_vs_trained_prey_catches'))} | {_pm(t.get('selfplay_catches'))} | "
                         f"{by_group} |")
    pd = [s for s in summary if "actions" in s]
    if pd:
        lines += ["", "Prisoner's dilemma (0 = cooperate C, 1 = defect D; payoffs CC 3/3, CD 0/5, DC 5/0, DD 1/1): "
                  "joint action frequencies of 2,000 one-shot games at the end of training.", "",
                  "| run | policy | CC | CD | DC | DD |", "|---|---|---:|---:|---:|---:|"]
        for s in pd:
            for mode, freq in s["actions"].items():
                lines.append(f"| {s['run']} | {mode} | " + " | ".join(_pm(freq[a]) for a in ("CC", "CD", "DC", "DD"))
                             + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--only", nargs="+", default=list(RUNS), choices=list(RUNS))
    parser.add_argument("--quick", action="store_true", help="one seed, the small budget of every run")
    parser.add_argument("--out", default=None, help="sweep name (default actor_critic, actor_critic_quick)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = args.seeds[:1] if args.quick else args.seeds
    out = args.out or ("actor_critic_quick" if args.quick else "actor_critic")
    rows = []
    for key in args.only:
        for seed in seeds:
            row = run_one(key, seed, args.quick)
            rows.append(row)
            score = row["normalized_score"]
            print(f"{key:22s} seed {seed}: return {row['eval_return']:8.2f}  score "
                  f"{'n/a' if score is None else f'{score:.3f}'}  {row['frames']:,} frames in {row['wall_s']:.0f}s"
                  + (f"  {row['tag']}" if "tag" in row else "") + (f"  {row['actions']}" if "actions" in row else ""),
                  flush=True)
            save(out, {"rows": rows}, benchmark="actor_critic")  # the store keeps each run as it finishes
    command = ("python benchmarks/train_actor_critic.py " + " ".join(argv or [])).strip()
    print(markdown(summarize(rows), command))


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
