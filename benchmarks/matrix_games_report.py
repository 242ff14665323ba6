"""The report of a ``benchmarks/matrix_games.py`` sweep: per (game, algorithm) the greedy actions and returns over
seeds, the mean learnt ``Q_tot`` tables beside the payoff, VDN's additive least-squares fit and the true ``Q*``, as
Markdown (printed by the sweep; its rows are in the results store, where ``benchmarks/report.py`` renders them).
"""

from __future__ import annotations

import numpy as np
from marl_trl.envs.core.matrix import TwoStepGame, resolve_payoff
from matrix_games import EPISODES, GAMMA, MATRIX_GAMES, SUCCESSORS, TWO_STEP_STATES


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
