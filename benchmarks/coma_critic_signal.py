"""How much signal COMA's counterfactual critic carries about an agent's own action, after training.

Trains COMA on navigation ``observe_agents=True`` (the ``benchmarks/coma_navigation.py`` base recipe, ``CONFIG``
JSON overriding it), then, on 4,800 fresh frames collected with the trained (stochastic) actors, compares

* the critic's spread over an agent's own actions, ``std_u' Q(s, (u_−a, u'))`` (what the advantage is made of),
* the critic's error, the RMS of ``Q(s, u)[u_a] − G_t`` against the TD(λ) targets the critic is trained on,
* and the mean ``|A_a|``.

When the spread is small against the error, the advantage is mostly the critic's noise or bias.

    python benchmarks/coma_critic_signal.py '{}' 0
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
from coma_navigation import BASE
from results_io import append_line

import marl_trl
from marl_trl import envs

OUT = Path(__file__).resolve().parent / "results" / "coma_critic_signal.jsonl"


def main(config: str = "{}", seed: str = "0") -> dict:
    torch.set_num_threads(1)
    overrides = json.loads(config)
    r = marl_trl.train("coma", env="navigation", env_kwargs={"observe_agents": True}, seed=int(seed),
                       progress=False, logger=None, preset=None, **{**BASE, **overrides})
    parts, loss = r.parts, r.parts.loss
    env = envs.make_env("navigation", num_envs=96, seed=4242, observe_agents=True)
    with torch.no_grad():
        batch = parts.process_batch(env.rollout(50, parts.exploration_policy, break_when_any_done=False))
        action = batch["agents", "action"]
        q = loss.q_values(batch, action)  # [B, T, n, A]
        targets = loss.value_targets(batch)
        loss(batch)
        adv = batch["agents", "advantage"]
    out = {"config": overrides, "seed": int(seed), "trained_score": r.normalized_score,
           "own_action_spread": q.std(-1).mean().item(),
           "critic_rmse": (loss.gather(q, action) - targets).pow(2).mean().sqrt().item(),
           "target_std": targets.std().item(), "mean_abs_advantage": adv.abs().mean().item()}
    return append_line(OUT, out, echo=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
