"""What a league shows: its payoff matrix as a table and a heatmap, the ratings over generations, and the checks
that training did not forget (:func:`forgetting_checks`). Reads a league's state (``league.json``'s dict: entries,
payoff, ratings_history, args); trains and plays nothing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["CATCH_REWARD", "forgetting_checks", "payoff_markdown", "payoff_matrix", "plot_payoff", "plot_ratings",
           "write_report"]

#: simple_tag: every adversary gets +10 per adversary/prey contact per step, so its return / 10 counts catches
CATCH_REWARD = 10.0


def _value_name(state: dict) -> tuple[str, float]:
    first = state["args"]["groups"][0]
    return ("catches per episode", CATCH_REWARD) if state["args"]["env"] == "simple_tag" else (f"{first} return", 1.0)


def _order(state: dict, group: str) -> list[str]:
    """A group's entries: random first, then by generation, mains before exploiters."""
    e = state["entries"]
    return sorted((n for n in e if e[n]["group"] == group),
                  key=lambda n: (e[n]["generation"], {"random": 0, "main": 1, "exploiter": 2}[e[n]["role"]]))


def payoff_matrix(state: dict) -> tuple[list[str], list[str], np.ndarray]:
    """``(rows, cols, value [rows, cols])``: the first group's mean return per match-up (simple_tag: catches per
    episode); ``nan`` where a pair never played."""
    g0, g1 = state["args"]["groups"]
    rows, cols = _order(state, g0), _order(state, g1)
    _, scale = _value_name(state)
    m = np.full((len(rows), len(cols)), np.nan)
    for rec in state["payoff"]:
        m[rows.index(rec["row"]), cols.index(rec["col"])] = rec["returns"][g0] / scale
    return rows, cols, m


def payoff_markdown(state: dict) -> str:
    rows, cols, m = payoff_matrix(state)
    name, _ = _value_name(state)
    ratings = state["ratings_history"][-1]
    lines = [f"Payoff: {name} of the row ({state['args']['groups'][0]}) against the column "
             f"({state['args']['groups'][1]}), {state['args']['eval_episodes']} greedy episodes each on seed "
             f"{state['args']['eval_seed']}; Elo in brackets.", "",
             "| | " + " | ".join(f"{c} ({ratings[c]:.0f})" for c in cols) + " |",
             "|---|" + "---:|" * len(cols)]
    for i, r in enumerate(rows):
        lines.append(f"| {r} ({ratings[r]:.0f}) | " + " | ".join(f"{v:.2f}" for v in m[i]) + " |")
    return "\n".join(lines) + "\n"


def forgetting_checks(state: dict) -> dict:
    """The league's two promises on a pursuit game, read off the payoff (first group = pursuers):

    - ``final_main_vs_earlier``: against every earlier main of the other group (and its random entry), the final
      main of the first group scores at least as much as the first-generation main did;
    - ``final_prey_vs_every``: every entry of the first group scores less against the other group's final main
      than against its first-generation main.
    """
    g0, g1 = state["args"]["groups"]
    rows, cols, m = payoff_matrix(state)
    e = state["entries"]
    mains0 = [n for n in rows if e[n]["role"] == "main"]
    mains1 = [n for n in cols if e[n]["role"] == "main"]
    first0, last0, first1, last1 = mains0[0], mains0[-1], mains1[0], mains1[-1]
    earlier = [c for c in cols if c != last1 and e[c]["role"] in ("main", "random")]
    a = {c: (m[rows.index(last0), cols.index(c)], m[rows.index(first0), cols.index(c)]) for c in earlier}
    b = {r: (m[rows.index(r), cols.index(last1)], m[rows.index(r), cols.index(first1)]) for r in rows}
    return {"final_main_vs_earlier": {c: {"final": f, "first": s} for c, (f, s) in a.items()},
            "final_main_keeps_up": all(f >= s for f, s in a.values()),
            "final_prey_vs_every": {r: {"final": f, "first": s} for r, (f, s) in b.items()},
            "final_prey_improves": all(f < s for f, s in b.values()),
            "final_vs_final": float(m[rows.index(last0), cols.index(last1)])}


def plot_payoff(state: dict, path: Path) -> Path:
    from matplotlib.figure import Figure

    rows, cols, m = payoff_matrix(state)
    name, _ = _value_name(state)
    fig = Figure(figsize=(1.2 + 0.9 * len(cols), 1.0 + 0.6 * len(rows)))
    ax = fig.add_subplot()
    im = ax.imshow(m, cmap="viridis")
    for i in range(len(rows)):
        for j in range(len(cols)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xticks(range(len(cols)), cols, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(rows)), rows, fontsize=7)
    ax.set_title(f"{name}: row vs column")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def plot_ratings(state: dict, path: Path) -> Path:
    """Every checkpoint's Elo after each generation (a line from the generation it joined)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    history = state["ratings_history"]
    for name, entry in state["entries"].items():
        xs = [k - 1 for k, h in enumerate(history) if name in h]
        style = {"random": ":", "main": "-o", "exploiter": "--x"}[entry["role"]]
        colour = "tab:red" if entry["group"] == state["args"]["groups"][0] else "tab:blue"
        ax.plot(xs, [history[k + 1][name] for k in xs], style, color=colour, ms=3, lw=1,
                alpha=0.4 + 0.6 * (entry["role"] == "main"), label=name if entry["role"] != "exploiter" else None)
    ax.set_xlabel("after generation (-1: random vs random)")
    ax.set_ylabel("Elo")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def write_report(state: dict, log_dir: Path) -> dict:
    """``payoff.md``, ``payoff.png`` and ``ratings.png`` under ``log_dir``; returns :func:`forgetting_checks`."""
    log_dir = Path(log_dir)
    (log_dir / "payoff.md").write_text(payoff_markdown(state))
    plot_payoff(state, log_dir / "payoff.png")
    plot_ratings(state, log_dir / "ratings.png")
    return forgetting_checks(state)
