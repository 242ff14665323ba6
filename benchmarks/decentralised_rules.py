"""How well can *decentralised* scripted rules do on navigation with the default (local) observation?

With the default observation an agent sees its own position and the landmarks, never the other agents, so any
policy is a per-agent rule ``landmark = f_i(own position, landmarks)``. This script scores a family of such rules on
the numpy core (normalized score against the random and oracle baselines of :mod:`marl_trl.evaluation.baselines`):

- ``nearest``: every agent heads for its nearest landmark (collisions of choices are not resolved);
- ``convention``: agent i heads for landmark i (the baseline named in the issue, ~0.70);
- ``biased(b)``: agent i heads for ``argmin_l dist(i, l) − b·[l = i]``: its own landmark unless another one is more
  than ``b`` closer. ``b = 0`` is ``nearest``, ``b → ∞`` the convention.

The best of them bounds from below what a learner with the local observation can be expected to reach, and shows why
0.75 sits at the edge of what decentralised agents get on this task.

    python benchmarks/decentralised_rules.py          # 4,000 episodes per rule, discrete and continuous actions

Each rule is a row of benchmark ``decentralised_rules`` in the results store; the table is printed.
"""

from __future__ import annotations

import numpy as np
from marl_trl.envs.core.navigation import MOVES, Navigation
from results_io import machine, save  # benchmarks/ is on sys.path

from marl_trl.evaluation.baselines import baseline_returns, normalized_score

BIASES = (0.5, 1.0, 1.5, 2.0, 3.0)


def episode_return(rule, continuous: bool, episodes: int = 4000, seed: int = 0) -> float:
    """Mean team episode return of ``rule(agent_pos [B, n, 2], landmark_pos [B, m, 2]) -> [B, n]`` (landmark ids)."""
    core = Navigation(num_envs=episodes, seed=seed, continuous_actions=continuous)
    core.reset()
    total = np.zeros(episodes)
    for _ in range(core.max_steps):
        pos, lm = core.agent_pos.copy(), core.landmark_pos.copy()
        target = np.take_along_axis(lm, rule(pos, lm)[..., None], axis=1)
        if continuous:
            action = np.clip(target - pos, -core.max_speed, core.max_speed)
        else:  # the move that lands closest to the target
            nxt = np.clip(pos[:, :, None, :] + MOVES * core.max_speed, -core.world_size, core.world_size)
            action = ((nxt - target[:, :, None, :]) ** 2).sum(-1).argmin(-1)
        total += core.step({"agents": action}).rewards["agents"][:, 0]
    return float(total.mean())


def biased(b: float):
    def rule(pos, lm):
        dist = np.sqrt(((pos[:, :, None] - lm[:, None]) ** 2).sum(-1))  # [B, n, m]
        n, m = dist.shape[1:]
        return (dist - b * np.eye(n, m)[None]).argmin(-1)

    return rule


def rules() -> dict:
    return {"nearest": biased(0.0), **{f"biased(b={b})": biased(b) for b in BIASES}, "convention": biased(1e9)}


def main() -> None:
    rows = []
    for continuous in (False, True):
        kw = {"continuous_actions": True} if continuous else {}
        base = baseline_returns("navigation", **kw)
        for name, rule in rules().items():
            ret = episode_return(rule, continuous)
            rows.append({"actions": "continuous" if continuous else "discrete", "rule": name, "return": ret,
                         "normalized_score": normalized_score("navigation", ret, **kw)})
            print(f"{rows[-1]['actions']:10s} {name:16s} return {ret:8.2f}  score {rows[-1]['normalized_score']:.3f}",
                  flush=True)
        rows.append({"actions": rows[-1]["actions"], "rule": "random / oracle", "return": base["random"],
                     "oracle": base["oracle"], "normalized_score": None})
    lines = ["Command: `python benchmarks/decentralised_rules.py` (4,000 episodes per rule, seed 0; baselines: 1,000 "
             f"episodes). Machine: {machine()}.", "",
             "| actions | rule | episode return | normalized score |", "|---|---|---:|---:|"]
    for r in rows:
        if r["normalized_score"] is None:
            lines.append(f"| {r['actions']} | random / oracle | {r['return']:.2f} / {r['oracle']:.2f} | 0 / 1 |")
        else:
            lines.append(f"| {r['actions']} | {r['rule']} | {r['return']:.2f} | {r['normalized_score']:.3f} |")
    md = "\n".join(lines) + "\n"
    save("decentralised_rules", {"rows": [{**r, "label": f"{r['actions']}/{r['rule']}"} for r in rows]})
    print(md)


if __name__ == "__main__":
    main()
