"""Learned communication on default-observation navigation: MAPPO with no messages, CommNet or TarMAC.

    python benchmarks/communication.py --variants none tarmac-1 commnet-1 --seeds 0 1 2
    python benchmarks/communication.py --variants tarmac-2 commnet-2 --seeds 0
    python benchmarks/communication.py --picture            # the attention PNG of the last tarmac-1 seed-0 run
    python benchmarks/communication.py --picture --policy runs/policies/mappo-navigation-tarmac-seed0.pt

With the default observation an agent sees its own position and the landmarks, never the other agents, so no
per-agent rule beats 0.741 normalized (``benchmarks/decentralised_rules.py``): covering distinct landmarks needs
knowing where the others are heading. Messages can carry that. Every run is
``marl_trl.train("mappo", env="navigation", seed=s, total_frames=F, comm=..., comm_rounds=K)`` (the preset
``mappo-navigation``'s recipe plus the communication fields); its score is the held-out protocol of
:func:`marl_trl.evaluation.protocol.heldout_evaluation` (2,000 unseen episodes, random and oracle on the same episodes).

Each run is a row of benchmark ``communication`` in the results store, added as it finishes (the sweep's table is
printed at the end; ``benchmarks/report.py`` renders the page). ``--picture`` retrains nothing: it reruns a saved
TarMAC policy (``--policy``; default the last tarmac-1 seed-0 run's, ``runs/communication/tarmac-1-seed0.pt``, or one
``benchmarks/presets.py --save-policies`` kept) on one held-out episode and draws, per step, who attends to whom
(``docs/results/figures/communication_attention.png``; another policy's picture is
``communication_attention_<policy file stem>.png`` beside it). Policies stay out of git (``runs/`` is ignored).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from results_io import add_run, machine  # benchmarks/ is on sys.path
from results_store import DEFAULT_KEY as KEY

import marl_trl
from marl_trl.evaluation.stats import aggregate
from marl_trl.nn.communication import CommAgentNet

NAME = "communication"
ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "runs" / "communication" / "tarmac-1-seed0.pt"
FIGURES = ROOT / "docs" / "results" / "figures"  # the pictures the communication results page shows


def parse_variant(name: str) -> dict:
    """``"none"`` / ``"commnet-2"`` / ``"tarmac-1"`` -> the config overrides."""
    if name == "none":
        return {}
    kind, _, rounds = name.partition("-")
    return {"comm": kind, "comm_rounds": int(rounds or 1)}


def run_one(variant: str, seed: int, frames: int, minibatch_size: int = 800) -> tuple[dict, marl_trl.TrainResult]:
    start = time.perf_counter()
    result = marl_trl.train("mappo", env="navigation", seed=seed, total_frames=frames, progress=False, logger=None,
                            minibatch_size=minibatch_size, **parse_variant(variant))
    wall = time.perf_counter() - start
    h = result.heldout
    return {"variant": variant, "seed": seed, "frames": result.history[-1]["frames"], "wall_s": wall,
            "threads": torch.get_num_threads(), "preset": result.preset, "minibatch_size": minibatch_size,
            "heldout_mean": h["mean"], "heldout_normalized_score": h["normalized_score"],
            "heldout_random": h["random"], "heldout_oracle": h["oracle"]}, result


def table(rows: list[dict], note: str = "") -> str:
    lines = [f"Command: `python benchmarks/communication.py --variants <v> --seeds <s> --frames <F>` ({machine()}; "
             f"torch threads {sorted({r['threads'] for r in rows})}). {note} MAPPO on navigation, default "
             f"observation (agents cannot see each other; best per-agent rule 0.741), the `mappo-navigation` "
             f"preset's recipe plus `comm` / `comm_rounds`. Held-out: 2,000 episodes on seed "
             f"{marl_trl.evaluation.protocol.HELDOUT_SEED}, random and oracle on the same episodes.", "",
             "| variant | frames | seeds | normalized per seed | normalized mean ± std | IQM [95% CI] "
             "| wall s per run (mean / max) |", "|---|---:|---:|---|---:|---:|---:|"]
    keys = sorted({(r["variant"], r["frames"]) for r in rows}, key=lambda k: (k[1], k[0]))
    for variant, frames in keys:
        rs = sorted((r for r in rows if (r["variant"], r["frames"]) == (variant, frames)), key=lambda r: r["seed"])
        s = aggregate([r["heldout_normalized_score"] for r in rs])
        per = " / ".join(f"{r['heldout_normalized_score']:.3f}" for r in rs)
        walls = [r["wall_s"] for r in rs]
        ci = f"{s['iqm']:.3f} [{s['ci_low']:.3f}, {s['ci_high']:.3f}]" if len(rs) > 1 else "—"
        lines.append(f"| {variant} | {frames:,} | {len(rs)} ({', '.join(str(r['seed']) for r in rs)}) | {per} | "
                     f"{s['mean']:.3f} ± {s['std']:.3f} | {ci} | {sum(walls) / len(walls):.0f} / {max(walls):.0f} |")
    return "\n".join(lines) + "\n"


def picture(policy_path=POLICY, episode_seed: int = marl_trl.evaluation.protocol.HELDOUT_SEED) -> None:
    """Rerun a saved TarMAC policy on one held-out episode; draw the paths and the attention of every step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    policy = torch.load(policy_path, weights_only=False)
    net = next(m for m in policy.modules() if isinstance(m, CommAgentNet))
    env = marl_trl.make_env("navigation", num_envs=1, seed=episode_seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(25, policy, break_when_any_done=False)
    obs = td["agents", "observation"][0]  # [T, n, d]
    attn = net.attention(obs)[0].numpy()  # first round, [T, n(receiver), n(sender)]
    pos = obs[..., :2].numpy()
    landmarks = pos[0][:, None] + obs[0, :, 2:].reshape(3, -1, 2).numpy()  # landmark_j - pos_i + pos_i
    n, T = pos.shape[1], pos.shape[0]
    fig, axes = plt.subplots(1, 1 + n, figsize=(4 * (1 + n), 4))
    colours = plt.cm.tab10(np.arange(n))
    ax = axes[0]
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-o", ms=2, color=colours[i], label=f"agent {i}")
    ax.scatter(landmarks[0, :, 0], landmarks[0, :, 1], marker="x", s=80, c="k", label="landmarks")
    ax.set_title(f"one held-out episode (seed {episode_seed})\n{Path(policy_path).name}", fontsize=9)
    ax.legend(fontsize=7)
    ax.set_aspect("equal")
    for j in range(n):
        ax = axes[1 + j]
        for i in range(n):
            ax.plot(range(T), attn[:, j, i], color=colours[i], label=f"from agent {i}" + (" (self)" if i == j else ""))
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("step")
        ax.set_title(f"agent {j} listens to (attention, round 1)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    # the default policy's picture keeps its name; another policy's is named after it
    FIGURES.mkdir(parents=True, exist_ok=True)
    out = FIGURES / ("communication_attention.png" if Path(policy_path) == POLICY
                     else f"communication_attention_{Path(policy_path).stem}.png")
    fig.savefig(out, dpi=90)
    print(f"wrote {out}; mean attention receiver x sender:\n{attn.mean(0).round(3)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=[], help="none, commnet-K, tarmac-K")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=600_000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--minibatch-size", type=int, default=800,
                    help="frames per PPO step (800: the table's runs; the mappo-navigation preset now uses 2400)")
    ap.add_argument("--picture", action="store_true")
    ap.add_argument("--policy", type=Path, default=POLICY, help="with --picture: the saved TarMAC policy to draw")
    ap.add_argument("--note", default="", help="how the sweep ran (load), kept in each row")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.picture:
        picture(args.policy if args.policy.is_absolute() else ROOT / args.policy)
        return
    rows = []
    for variant in args.variants:
        parse_variant(variant)
        for seed in args.seeds:
            row, result = run_one(variant, seed, args.frames, args.minibatch_size)
            rows.append(add_run(NAME, {**row, "note": args.note}, key=(*KEY, "minibatch_size")))
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
            if variant == "tarmac-1" and seed == 0:
                POLICY.parent.mkdir(parents=True, exist_ok=True)
                torch.save(result.policy, POLICY)
    if rows:
        print(table(rows, args.note))


if __name__ == "__main__":
    main()
