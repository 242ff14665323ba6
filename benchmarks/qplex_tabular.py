"""QPLEX's mixer on a matrix game with *tabular* utilities and the whole payoff as the batch: what the dueling
structure can fit, without replay noise, network generalisation or TD targets in the way.

Each seed fits ``Q_tot = QPLEXMixer(Q_1(u_1), Q_2(u_2))`` (free 2 x 3 utility tables, the mixer of
``marl_trl.nn.mixers``, a constant state) to the 9 payoff entries by full-batch least squares with Adam, then reports
the agents' greedy joint action, the final loss, the transformation weights ``w_i`` and the largest ``λ_i``.
``--stop-gradient`` on / off compares QPLEX's code (advantages detached under λ) with the gradient through λ.

    python benchmarks/qplex_tabular.py --game qtran --seeds 10 --steps 3000
    python benchmarks/qplex_tabular.py --game qtran --no-stop-gradient

Each seed is a row of benchmark ``qplex_tabular`` in the results store (the invocation's arguments, seconds and
seeds at the optimum beside it).
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch
from marl_trl.envs.core.matrix import resolve_payoff
from results_io import machine, save  # benchmarks/ is on sys.path

from marl_trl.nn.mixers import QPLEXMixer


def fit(payoff: torch.Tensor, seed: int, steps: int, lr: float, embed: int, heads: int, stop_gradient: bool) -> dict:
    n = payoff.shape[0]
    joint = torch.tensor(list(itertools.product(range(n), repeat=2)))  # every joint action once: uniform data
    target = payoff[joint[:, 0], joint[:, 1]].unsqueeze(-1)
    torch.manual_seed(seed)
    utilities = torch.nn.Parameter(0.1 * torch.randn(2, n))
    mixer = QPLEXMixer(1, 2, n, embed_dim=embed, heads=heads, stop_gradient=stop_gradient)
    optimiser = torch.optim.Adam([utilities, *mixer.parameters()], lr=lr)
    state, one_hot = torch.ones(len(joint), 1), torch.eye(n)[joint]
    for _ in range(steps):
        q = utilities.expand(len(joint), 2, n)
        taken = q.gather(-1, joint.unsqueeze(-1)).squeeze(-1)
        q_tot = mixer(taken, q.max(-1).values.detach(), one_hot, state)  # V_i detached, as QPLEX's code
        loss = (q_tot - target).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        w = mixer.weights(state[:1]).squeeze(0)
        lam = mixer.lambdas(one_hot, state)
    greedy = utilities.argmax(-1).tolist()
    return {"seed": seed, "greedy": greedy, "payoff": float(payoff[greedy[0], greedy[1]]), "loss": float(loss.detach()),
            "w": [round(float(x), 4) for x in w], "lambda_max": float(lam.max()),
            "q_tot": [[round(float(x), 2) for x in row] for row in q_tot.detach().view(n, n)]}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--game", default="qtran", help="a matrix preset of envs.core.matrix (qtran, qplex, climbing)")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--lr", type=float, default=0.01)
    p.add_argument("--embed", type=int, default=8)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--stop-gradient", action=argparse.BooleanOptionalAction, default=True)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    payoff = torch.as_tensor(resolve_payoff(preset=args.game), dtype=torch.float32)
    optimum = float(payoff.max())
    start = time.time()
    runs = [fit(payoff, s, args.steps, args.lr, args.embed, args.heads, args.stop_gradient) for s in range(args.seeds)]
    out = {"args": vars(args), "machine": machine(), "seconds": round(time.time() - start, 1),
           "at_optimum": sum(r["payoff"] == optimum for r in runs), "runs": runs}
    for r in runs:
        print(f"seed {r['seed']}: greedy {r['greedy']} payoff {r['payoff']:g} loss {r['loss']:.3f} w {r['w']} "
              f"max λ {r['lambda_max']:.3g}")
    print(f"{args.game}, stop_gradient={args.stop_gradient}: optimum {optimum:g} in {out['at_optimum']}/{args.seeds}")
    save("qplex_tabular", {**{k: v for k, v in out.items() if k != "runs"}, "rows": runs})
    return out


if __name__ == "__main__":
    main()
