"""Value decomposition on matrix games: the QMIX paper's two-step game and QTRAN's non-monotonic matrix game.

Every run trains offline on uniformly random data (epsilon 1, as in the QMIX paper's two-step experiment), with the
recipe of ``tests/test_two_step.py`` (:data:`RECIPE`, which that test imports): 1,000 random episodes, a shared
64-unit agent network with a one-hot agent id, ``QMixer(mixing_embed_dim=8)``, TD(0) with gamma 0.99, RMSprop lr 3e-3,
batch 256, hard target copy every 25 updates. Then it reports, per seed, the greedy policy's joint action and return,
and the learnt ``Q_tot`` over every joint action, computed as ``QMixerLoss`` computes it: the agent Q-network on the
observations, the chosen action's ``Q_i`` gathered, and the mixer (with the state, for QMIX) on top.

1. Two-step game (Rashid et al. 2018, Fig. 3 / Table 2): QMIX should play the optimum (return 8) and learn
   ``Q_tot(2B, (1, 1)) ~ 8``; VDN's ``Q_1 + Q_2`` cannot represent 2B's payoff ``[[0, 1], [1, 8]]`` and goes to 2A
   (return 7). IQL (for reference) also goes to 2A.
2. QTRAN's matrix game (Son et al. 2019, Table 1): payoff ``[[8, -12, -12], [-12, 0, 0], [-12, 0, 0]]``; VDN and
   QMIX, both monotonic in the ``Q_i``, are expected to miss the optimum 8 and play a 0 entry. Climbing
   (Claus & Boutilier 1998) and penalty (k = -100) are reported too.

Reference columns: for VDN, the exact least-squares additive fit ``u_a + v_b`` of the payoff weighted by the joint
action counts of the same data (the fixed point of VDN's regression; for the two-step state 1, of its TD targets);
for QMIX, the true ``Q*`` where it is monotonic (two-step game).

The two-step game uses the test's recipe unchanged (200 updates). On the matrix games that recipe ends at its
constant-step noise floor (VDN up to ~0.9 off its least-squares fixed point, which is enough to flip QTRAN's greedy
row in some seeds), so they use the whole data set as the minibatch (1,000, sampled with replacement) and a learning
rate decayed linearly to 0 over the 200 updates (VDN then ends within ~0.5 of the fit on QTRAN's and the climbing
game, within ~5 on the penalty game's +-100 scale); ``--matrix-batch-size 256 --no-matrix-lr-decay`` gives the
test's recipe there too.

    python benchmarks/matrix_games.py                  # 10 seeds, all games
    python benchmarks/matrix_games.py --seeds 3 --games two_step qtran

Each (game, algorithm, seed) is a row of benchmark ``matrix_games`` in the results store (the sweep's settings beside
it; ``--out NAME`` names the sweep, as ``successors``), and the report is printed.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from marl_trl.envs.core.matrix import TwoStepGame, resolve_payoff
from results_io import RESULTS, machine, save  # benchmarks/ is on sys.path
from tensordict import TensorDict

from marl_trl import envs
from marl_trl.algorithms import build, config_fields
from marl_trl.trainer.offline import fit_offline, uniform_data

GROUP = "agents"
EPISODES = 1_000
GAMMA = 0.99
#: the two-step recipe, which tests/test_two_step.py imports (epsilon stays 1: uniformly random actions)
RECIPE = dict(gamma=GAMMA, lr=3e-3, optimizer="rmsprop", batch_size=256, buffer_size=2 * EPISODES, target_update=25,
              hidden_sizes=(64,), share_params=True, agent_id=True, mixing_embed_dim=8, max_grad_norm=10.0,
              eps_init=1.0, eps_end=1.0, n_steps=1, double_q=False)  # the papers' TD(0) targets, no double Q
SUCCESSORS = ("qplex", "qtran", "ow_qmix", "cw_qmix")
ALGOS = ("qmix", "vdn", "iql", *SUCCESSORS)
MATRIX_GAMES = {"qtran": {}, "qplex": {}, "climbing": {}, "penalty": {"k": -100.0}}
ALL_GAMES = ("two_step", *MATRIX_GAMES)
TWO_STEP_STATES = {"1": 0, "2A": 1, "2B": 2}  # state name -> one-hot index (the env's observation and state)


# ---------------------------------------------------------------------------------------------------- training
def make_game(game: str, num_envs: int, seed: int):
    if game == "two_step":
        return envs.make_env("two_step", num_envs=num_envs, seed=seed)
    return envs.make_env("matrix", preset=game, num_envs=num_envs, seed=seed, **MATRIX_GAMES[game])


def horizon(game: str) -> int:
    return 2 if game == "two_step" else 1


def train(name: str, game: str, seed: int, updates: int, lr_decay: bool = False, **overrides):
    """Train ``name`` offline on ``EPISODES`` uniformly random episodes of ``game``; return (parts, data).

    ``overrides`` change :data:`RECIPE`; ``lr_decay`` decays the learning rate linearly to 0 over the updates (so the
    last updates average out the minibatch noise instead of ending at its constant-step noise floor).
    """
    torch.manual_seed(seed)
    env = make_game(game, EPISODES, seed)
    parts = build(name, env, **{k: v for k, v in {**RECIPE, **overrides}.items() if k in config_fields(name)})
    data = uniform_data(parts, env, horizon(game))
    fit_offline(parts, data, updates, lr_decay=lr_decay)
    return parts, data


def greedy_episode(parts, game: str, seed: int) -> dict:
    """One greedy episode: the joint action of every step and the team return (agent 0's reward; both are equal)."""
    with torch.no_grad():
        ep = make_game(game, 1, seed).rollout(horizon(game), parts.policy)
    actions = ep[GROUP, "action"][0].tolist()  # [T, 2]
    ret = ep["next", GROUP, "reward"][0, :, 0, 0].sum().item()
    return {"actions": actions, "return": ret}


# ------------------------------------------------------------------------------------------------- Q-value probes
def _probe_td(obs: torch.Tensor, state: torch.Tensor, batch: int) -> TensorDict:
    """A batch of ``batch`` copies of one situation: per-agent ``obs [2, d]`` and global ``state [s]``."""
    return TensorDict({GROUP: TensorDict({"observation": obs.expand(batch, *obs.shape).clone()}, [batch, 2]),
                       "state": state.expand(batch, *state.shape).clone()}, [batch])


@torch.no_grad()
def agent_q_values(parts, obs: torch.Tensor, state: torch.Tensor) -> np.ndarray:
    """``Q_i(o_i, .)`` of both agents, ``[2, A]``, through the trained policy network."""
    td = parts.policy(_probe_td(obs, state, 1))
    return td[GROUP, "action_value"][0].numpy()


@torch.no_grad()
def q_tot_table(parts, obs: torch.Tensor, state: torch.Tensor, n_actions: int) -> np.ndarray:
    """``Q_tot(s, (a0, a1))`` for every joint action, ``[A, A]`` (row = agent 0), as ``QMixerLoss.forward`` does it.

    The local value network runs under the loss's (trained) parameters, the chosen ``Q_i`` are gathered with the
    joint action, then the mixer module (``loss.mixer_network``: ``VDNMixer``, or ``QMixer`` reading ``"state"``)
    runs under its parameters and writes the root ``"chosen_action_value"``.
    """
    loss = parts.loss
    joint = torch.cartesian_prod(torch.arange(n_actions), torch.arange(n_actions))  # [A*A, 2]
    td = _probe_td(obs, state, joint.shape[0])
    if hasattr(loss, "joint_q"):  # QPLEX, QTRAN (its Q_jt), Weighted QMIX
        return loss.joint_q(td, joint).reshape(n_actions, n_actions).numpy()
    with loss.local_value_network_params.to_module(loss.local_value_network):
        loss.local_value_network(td)
    q = td.get(loss.tensor_keys.action_value)  # [A*A, 2, A]
    td.set(loss.tensor_keys.local_value, torch.gather(q, -1, joint.unsqueeze(-1)))  # [A*A, 2, 1]
    with loss.mixer_network_params.to_module(loss.mixer_network):
        loss.mixer_network(td)
    return td.get(loss.tensor_keys.global_value).reshape(n_actions, n_actions).numpy()


def additive_fit(targets: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Least-squares ``u_a + v_b`` fit of ``targets [A, A]`` weighted by ``counts [A, A]`` (VDN's projection)."""
    n = targets.shape[0]
    rows = [(a, b) for a in range(n) for b in range(n)]
    x = np.zeros((len(rows), 2 * n))
    for i, (a, b) in enumerate(rows):
        x[i, a] = x[i, n + b] = 1.0
    w = np.sqrt(np.array([counts[a, b] for a, b in rows], dtype=np.float64))
    y = np.array([targets[a, b] for a, b in rows])
    coef, *_ = np.linalg.lstsq(x * w[:, None], y * w, rcond=None)
    return (x @ coef).reshape(n, n)


def joint_counts(data, n_actions: int, mask: torch.Tensor | None = None) -> np.ndarray:
    a = data[GROUP, "action"]  # [N, 2]
    if mask is not None:
        a = a[mask]
    counts = np.zeros((n_actions, n_actions))
    np.add.at(counts, (a[:, 0].numpy(), a[:, 1].numpy()), 1.0)
    return counts


# ------------------------------------------------------------------------------------------------------- games
def run_two_step(name: str, seed: int, updates: int) -> dict:
    parts, data = train(name, "two_step", seed, updates)
    out = {"seed": seed, **greedy_episode(parts, "two_step", seed)}
    out["path"] = "2B" if out["actions"][0][0] == 1 else "2A"
    eye = torch.eye(3)
    probes = {s: (eye[i].expand(2, 3), eye[i]) for s, i in TWO_STEP_STATES.items()}  # (obs [2, 3], state [3])
    out["agent_q"] = {s: agent_q_values(parts, *probes[s]).tolist() for s in probes}
    if name != "iql":
        out["q_tot"] = {s: q_tot_table(parts, *probes[s], 2).tolist() for s in probes}
    if name == "vdn":  # the additive fit on this data: 2A, 2B regressions, then state 1's TD targets
        stage = data[GROUP, "observation"][:, 0].argmax(-1)
        fits = {"2A": additive_fit(TwoStepGame.PAYOFF_2A, joint_counts(data, 2, stage == 1)),
                "2B": additive_fit(TwoStepGame.PAYOFF_2B, joint_counts(data, 2, stage == 2))}
        targets_1 = GAMMA * np.array([[fits["2A"].max()] * 2, [fits["2B"].max()] * 2])
        fits["1"] = additive_fit(targets_1, joint_counts(data, 2, stage == 0))
        out["additive_fit"] = {s: fits[s].tolist() for s in TWO_STEP_STATES}
    return out


def run_matrix(name: str, game: str, seed: int, updates: int, **train_kw) -> dict:
    parts, data = train(name, game, seed, updates, **train_kw)
    payoff = resolve_payoff(preset=game, **MATRIX_GAMES[game])
    n = payoff.shape[0]
    ep = greedy_episode(parts, game, seed)
    out = {"seed": seed, "action": ep["actions"][0], "payoff": ep["return"]}
    obs, state = torch.ones(2, 1), torch.ones(1)
    out["agent_q"] = agent_q_values(parts, obs, state).tolist()
    if name != "iql":
        out["q_tot"] = q_tot_table(parts, obs, state, n).tolist()
    if name == "vdn":
        out["additive_fit"] = additive_fit(payoff, joint_counts(data, n)).tolist()
    return out


# ------------------------------------------------------------------------------------------------------ report
def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=10, help="seeds per (game, algorithm): 0 .. seeds-1")
    p.add_argument("--games", nargs="+", default=list(ALL_GAMES), choices=ALL_GAMES)
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--updates", type=int, default=200, help="gradient updates on the two-step game")
    p.add_argument("--matrix-updates", type=int, default=200, help="gradient updates on the matrix games")
    p.add_argument("--matrix-batch-size", type=int, default=1000,
                   help="minibatch on the matrix games (1000 = the size of the data set, sampled with replacement)")
    p.add_argument("--matrix-lr-decay", action=argparse.BooleanOptionalAction, default=True,
                   help="decay the learning rate linearly to 0 on the matrix games")
    p.add_argument("--out", type=Path, default=None,
                   help="the sweep's name in the store (a path's last part: the folder such a sweep wrote before)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # one "Initialized LazyTensorStorage" line per run

    seeds = list(range(args.seeds))
    table = args.out.name if args.out is not None else None
    results, timings = {}, {}
    start = time.perf_counter()
    for game in args.games:
        results[game] = {}
        for name in args.algos:
            t0 = time.perf_counter()
            if game == "two_step":
                runs = [run_two_step(name, s, args.updates) for s in seeds]
            else:
                runs = [run_matrix(name, game, s, args.matrix_updates, lr_decay=args.matrix_lr_decay,
                                   batch_size=args.matrix_batch_size) for s in seeds]
            results[game][name] = runs
            timings[(game, name)] = time.perf_counter() - t0
            print(f"{game:9s} {name:5s} {timings[(game, name)]:6.1f} s", flush=True)
            RESULTS.mkdir(parents=True, exist_ok=True)  # the raw runs so far, should the report fail (git ignores it)
            (RESULTS / f"matrix_games{'_' + table if table else ''}.partial.json").write_text(json.dumps(results))
    total = time.perf_counter() - start

    recipe_text = ", ".join(f"{k}={v}" for k, v in RECIPE.items() if k not in ("eps_init", "eps_end"))
    import torchrl
    meta = {"command": "python benchmarks/matrix_games.py" + ("" if argv is None and len(sys.argv) == 1 else
                                                                " " + " ".join(sys.argv[1:] if argv is None else argv)),
            "machine": f"{machine()}, torchrl {torchrl.__version__}",
            "recipe": {k: list(v) if isinstance(v, tuple) else v for k, v in RECIPE.items()},
            "recipe_text": recipe_text, "episodes": EPISODES, "seeds": seeds, "updates_two_step": args.updates,
            "updates_matrix": args.matrix_updates, "matrix_batch_size": args.matrix_batch_size,
            "matrix_lr_decay": args.matrix_lr_decay, "timings": timings, "total_seconds": total}
    from matrix_games_report import markdown, summarise  # the report reads this module's constants

    summary = summarise(results)
    md = markdown(meta, summary)
    rows = [{"game": game, "algorithm": name, **run, "group_seconds": timings[(game, name)]}
            for game, algos in results.items() for name, runs in algos.items() for run in runs]
    shared = {k: v for k, v in meta.items() if k != "timings"}
    save(table or "matrix_games", {**shared, "rows": rows}, benchmark="matrix_games")
    print(md)
    return summary


if __name__ == "__main__":
    main()
