"""Value decomposition on matrix games: the QMIX paper's two-step game and QTRAN's non-monotonic matrix game.

Every run trains offline on uniformly random data (epsilon 1, as in the QMIX paper's two-step experiment), with the
recipe of ``tests/test_two_step.py`` (copied below as :data:`RECIPE`): 1,000 random episodes, a shared 64-unit agent
network with a one-hot agent id, ``QMixer(mixing_embed_dim=8)``, TD(0) with gamma 0.99, RMSprop lr 3e-3, batch 256,
hard target copy every 25 updates. Then it reports, per seed, the greedy policy's joint action and return, and the
learnt ``Q_tot`` over every joint action, computed as ``QMixerLoss`` computes it: the agent Q-network on the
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

Writes benchmarks/results/matrix_games.json and .md.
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
from results_io import machine  # benchmarks/ is on sys.path
from tensordict import TensorDict

from marl_trl import envs
from marl_trl.algorithms import build, config_fields
from marl_trl.trainer.offline import fit_offline, uniform_data

RESULTS = Path(__file__).resolve().parent / "results"
GROUP = "agents"
EPISODES = 1_000
GAMMA = 0.99
#: the recipe of tests/test_two_step.py (epsilon stays 1: uniformly random actions)
RECIPE = dict(gamma=GAMMA, lr=3e-3, optimizer="rmsprop", batch_size=256, buffer_size=2 * EPISODES, target_update=25,
              hidden_sizes=(64,), share_params=True, agent_id=True, mixing_embed_dim=8, max_grad_norm=10.0,
              eps_init=1.0, eps_end=1.0)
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
def mean_std(tables: list) -> tuple[np.ndarray, np.ndarray]:
    arr = np.asarray(tables, dtype=np.float64)
    return arr.mean(0), arr.std(0)


def md_matrix(columns: list[tuple[str, np.ndarray]], row_label: str = "a0 \\ a1") -> list[str]:
    """Several ``[A, A]`` tables side by side in one markdown table (blank column between them)."""
    n = columns[0][1].shape[0]
    header, sep = [], []
    for title, _ in columns:
        header += [f"**{title}** {row_label}"] + [f"a1={b}" for b in range(n)]
        sep += ["---"] + ["---:"] * n
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(sep) + "|"]
    for a in range(n):
        cells = []
        for _, t in columns:
            cells += [f"a0={a}"] + [f"{t[a, b]:.2f}" for b in range(n)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def summarise(results: dict) -> dict:
    summary = {}
    if "two_step" in results:
        s = summary["two_step"] = {}
        for name, runs in results["two_step"].items():
            rets = [r["return"] for r in runs]
            entry = {"returns": rets, "reach_8": sum(r == 8.0 for r in rets), "reach_7": sum(r == 7.0 for r in rets),
                     "seeds": len(runs)}
            if "additive_fit" in runs[0]:
                entry["max_abs_q_tot_minus_fit"] = [
                    max(float(np.abs(np.subtract(r["q_tot"][st], r["additive_fit"][st])).max()) for st in r["q_tot"])
                    for r in runs]
            for key in ("q_tot", "additive_fit", "agent_q"):
                if key in runs[0]:
                    entry[key + "_mean"], entry[key + "_std"] = {}, {}
                    for st in TWO_STEP_STATES:
                        m, sd = mean_std([r[key][st] for r in runs])
                        entry[key + "_mean"][st], entry[key + "_std"][st] = m.tolist(), sd.tolist()
            s[name] = entry
    for game in MATRIX_GAMES:
        if game not in results:
            continue
        s = summary[game] = {}
        payoff = resolve_payoff(preset=game, **MATRIX_GAMES[game])
        for name, runs in results[game].items():
            pays = [r["payoff"] for r in runs]
            entry = {"actions": [r["action"] for r in runs], "payoffs": pays, "seeds": len(runs),
                     "optimum": float(payoff.max()), "reach_optimum": int(sum(p == payoff.max() for p in pays))}
            if "additive_fit" in runs[0]:
                entry["max_abs_q_tot_minus_fit"] = [
                    float(np.abs(np.subtract(r["q_tot"], r["additive_fit"])).max()) for r in runs]
            for key in ("q_tot", "additive_fit", "agent_q"):
                if key in runs[0]:
                    m, sd = mean_std([r[key] for r in runs])
                    entry[key + "_mean"], entry[key + "_std"] = m.tolist(), sd.tolist()
            s[name] = entry
    return summary


def vdn_fit_line(entry: dict) -> str:
    errs = entry["max_abs_q_tot_minus_fit"]
    return (f"VDN's max |Q_tot - additive LS fit| over joint actions (and states), per seed: "
            f"{', '.join(f'{x:.2f}' for x in errs)} (worst {max(errs):.2f}).")


def markdown(meta: dict, summary: dict) -> str:
    L = ["# Value decomposition on matrix games", "",
         f"Command: `{meta['command']}`", "",
         f"Machine: {meta['machine']}; torch threads 1. Offline training on {EPISODES} uniformly random episodes "
         f"(epsilon 1) per seed, recipe of `tests/test_two_step.py` ({meta['recipe_text']}); "
         f"two-step game: {meta['updates_two_step']} updates, as in the test; matrix games: "
         f"{meta['updates_matrix']} updates with batch {meta['matrix_batch_size']}"
         f"{' and the learning rate decayed linearly to 0' if meta['matrix_lr_decay'] else ''} "
         f"(so that VDN ends near its least-squares fixed point; see the per-seed gaps below). "
         f"Seeds {meta['seeds']}. Q tables are means over seeds (max std over cells given). Row = agent 0's action.",
         ""]
    if "two_step" in summary:
        ts = summary["two_step"]
        L += ["## Two-step game (QMIX paper, Rashid et al. 2018, Fig. 3 / Table 2)", "",
              "Greedy return per seed; the optimum is 8 (agent 0 picks 2B, then both play 1), 2A gives 7.", "",
              "| algorithm | greedy return per seed | seeds at 8 | seeds at 7 | paper |", "|---|---|---:|---:|---|"]
        paper = {"qmix": "8 (Q_tot(2B,(1,1)) ~ 8)", "vdn": "7", "iql": "—"}
        for name, e in ts.items():
            rets = ", ".join(f"{r:g}" for r in e["returns"])
            L.append(f"| {name.upper()} | {rets} | {e['reach_8']}/{e['seeds']} | {e['reach_7']}/{e['seeds']} | "
                     f"{paper.get(name, '')} |")
        L.append("")
        ideal = {"1": np.array([[GAMMA * 7] * 2, [GAMMA * 8] * 2]), "2A": TwoStepGame.PAYOFF_2A,
                 "2B": TwoStepGame.PAYOFF_2B}
        for name in ("qmix", "vdn"):
            if name not in ts:
                continue
            e = ts[name]
            L += [f"### {name.upper()}: learnt Q_tot (mean over {e['seeds']} seeds)", ""]
            for st in TWO_STEP_STATES:
                cols = [(f"{name.upper()} state {st}", np.array(e["q_tot_mean"][st]))]
                if name == "vdn":
                    cols.append(("additive LS fit", np.array(e["additive_fit_mean"][st])))
                cols.append(("true Q*", ideal[st]))
                L += md_matrix(cols)
                L += ["", f"max std over cells: {np.max(e['q_tot_std'][st]):.3f}", ""]
            if "max_abs_q_tot_minus_fit" in e:
                L += [vdn_fit_line(e), ""]
        L += ["Compare with the QMIX paper's Table 2 (learnt Q_tot of VDN and QMIX on the two-step game, uniform "
              "exploration): QMIX's Q_tot of the optimal joint action in 2B ~ 8 (and ~ 0.99 * 8 = 7.92 for "
              "agent 0's action 1 in state 1), VDN's greedy return 7. "
              "`true Q*`: the game's action values with gamma 0.99; `additive LS fit`: the count-weighted "
              "least-squares `u_a0 + v_a1` of the payoff on the same data (state 1: of the TD targets "
              "0.99 * max of the fits of 2A / 2B), the value VDN's regression converges to.", ""]
        if "iql" in ts:
            e = ts["iql"]
            L += ["### IQL: per-agent Q_i (mean over seeds; rows agent 0 / agent 1, columns actions 0 / 1)", "",
                  "| state | Q_0(.) | Q_1(.) |", "|---|---|---|"]
            for st in TWO_STEP_STATES:
                q = np.array(e["agent_q_mean"][st])
                L.append(f"| {st} | {q[0, 0]:.2f}, {q[0, 1]:.2f} | {q[1, 0]:.2f}, {q[1, 1]:.2f} |")
            L.append("")
    titles = {"qtran": "QTRAN's non-monotonic matrix game (Son et al. 2019, Table 1)",
              "qplex": "QPLEX's harder matrix game (Wang et al. 2021: two decoy optima of 6)",
              "climbing": "Climbing game (Claus & Boutilier 1998)", "penalty": "Penalty game (k = -100)"}
    for game in MATRIX_GAMES:
        if game not in summary:
            continue
        payoff = resolve_payoff(preset=game, **MATRIX_GAMES[game])
        g = summary[game]
        L += [f"## {titles[game]}", "", f"Payoff `{payoff.astype(int).tolist()}`, optimum {payoff.max():g}.", "",
              "| algorithm | greedy joint action (payoff) per seed | seeds at optimum |", "|---|---|---:|"]
        for name, e in g.items():
            per = ", ".join(f"({a[0]},{a[1]}) {p:g}" for a, p in zip(e["actions"], e["payoffs"], strict=True))
            L.append(f"| {name.upper()} | {per} | {e['reach_optimum']}/{e['seeds']} |")
        L.append("")
        cols = [("payoff", payoff)]
        for name in ("vdn", "qmix", *SUCCESSORS):
            if name in g:
                label = "Q_jt" if name == "qtran" else "Q_tot"
                cols.append((f"{name.upper()} {label}", np.array(g[name]["q_tot_mean"])))
        if "vdn" in g:
            cols.append(("additive LS fit", np.array(g["vdn"]["additive_fit_mean"])))
        L += md_matrix(cols)
        stds = ", ".join(f"{n.upper()} {np.max(g[n]['q_tot_std']):.3f}" for n in ("vdn", "qmix") if n in g)
        L += ["", f"Learnt Q_tot, mean over seeds; max std over cells: {stds}.", ""]
        if "vdn" in g:
            L += [vdn_fit_line(g["vdn"]), ""]
        if "iql" in g:
            q = np.array(g["iql"]["agent_q_mean"])
            L += [f"IQL per-agent Q_i (mean): agent 0 {np.round(q[0], 2).tolist()}, "
                  f"agent 1 {np.round(q[1], 2).tolist()}.", ""]
    L += ["## Timings", "", "| game | algorithm | seconds (all seeds) |", "|---|---|---:|"]
    for (game, name), t in meta["timings"].items():
        L.append(f"| {game} | {name.upper()} | {t:.1f} |")
    L += ["", f"Total: {meta['total_seconds']:.1f} s.", ""]
    return "\n".join(L)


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
    p.add_argument("--out", type=Path, default=RESULTS, help="folder for matrix_games.json / .md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # one "Initialized LazyTensorStorage" line per run

    seeds = list(range(args.seeds))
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
            args.out.mkdir(parents=True, exist_ok=True)  # the raw runs so far, should the report fail
            (args.out / "matrix_games.partial.json").write_text(json.dumps(results))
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
    summary = summarise(results)
    md = markdown(meta, summary)
    args.out.mkdir(parents=True, exist_ok=True)
    json_meta = {**meta, "timings": {f"{g}/{n}": t for (g, n), t in timings.items()}}
    (args.out / "matrix_games.json").write_text(json.dumps({"meta": json_meta, "summary": summary,
                                                            "runs": results}, indent=1))
    (args.out / "matrix_games.md").write_text(md)
    print(md)
    return summary


if __name__ == "__main__":
    main()
