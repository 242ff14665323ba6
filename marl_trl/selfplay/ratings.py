"""Ratings and opponent sampling for league play: Elo ratings fitted to match results (Bradley–Terry), and the
prioritised fictitious self-play (PFSP) weights AlphaStar samples opponents with.

>>> wins = np.array([[9.0, 1.0]]); games = np.array([[10.0, 10.0]])   # row player 0 vs column players 0, 1
>>> rows, cols = elo_ratings(wins, games)
>>> bool(cols[0] < rows[0] < cols[1])
True
>>> pfsp_weights([0.9, 0.5, 0.1]).round(3).tolist()   # "hard": opponents the learner loses to weigh most
[0.013, 0.235, 0.753]
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["ELO_BASE", "ELO_SCALE", "PFSP_KINDS", "elo_ratings", "pfsp_weights"]

#: Elo points per natural-log unit of odds (400 points = 10:1 odds), and the mean rating
ELO_SCALE, ELO_BASE = 400.0 / math.log(10.0), 1000.0
#: PFSP weightings of an opponent the learner beats with probability p (AlphaStar's f_hard, f_var, and uniform)
PFSP_KINDS = ("hard", "variance", "uniform")


def pfsp_weights(win_rates, kind: str = "hard", power: float = 2.0, floor: float = 1e-2) -> np.ndarray:
    """Sampling probabilities of opponents the learner beats with probabilities ``win_rates``.

    ``"hard"``: ``(1 − p) ** power`` (the opponents the learner struggles with); ``"variance"``: ``p (1 − p)`` (the
    even matches); ``"uniform"``: plain fictitious self-play. ``floor`` (a share of the uniform weight) keeps every
    opponent in the sample, so a beaten one can still remind the learner. An opponent never evaluated yet (``nan``)
    counts as ``p = 0.5``.
    """
    if kind not in PFSP_KINDS:
        raise ValueError(f"pfsp must be one of {list(PFSP_KINDS)}, got {kind!r}.")
    p = np.nan_to_num(np.asarray(win_rates, dtype=np.float64), nan=0.5)
    if p.ndim != 1 or p.size == 0 or ((p < 0) | (p > 1)).any():
        raise ValueError(f"win_rates must be a non-empty 1-d sequence of probabilities, got {win_rates!r}.")
    w = {"hard": (1 - p) ** power, "variance": p * (1 - p), "uniform": np.ones_like(p)}[kind]
    w = w / w.sum() if w.sum() > 0 else np.full_like(p, 1 / p.size)
    return (1 - floor) * w + floor / p.size


def elo_ratings(wins: np.ndarray, games: np.ndarray, prior_sd: float = 800.0) -> tuple[np.ndarray, np.ndarray]:
    """Elo ratings of the row and column players of a bipartite set of matches (rows play columns only).

    ``wins[i, j]`` of ``games[i, j]`` went to row player ``i`` (draws count half). The Bradley–Terry model
    ``P(i beats j) = 1 / (1 + 10 ** ((R_j − R_i) / 400))`` is fitted by maximum likelihood with a Gaussian prior of
    standard deviation ``prior_sd`` Elo on every rating (which keeps an unbeaten player finite); ratings are
    centred on :data:`ELO_BASE`. Unplayed pairs have ``games = 0``.
    """
    wins, games = np.asarray(wins, dtype=np.float64), np.asarray(games, dtype=np.float64)
    if wins.shape != games.shape or wins.ndim != 2 or (wins < 0).any() or (wins > games).any():
        raise ValueError(f"wins and games must be matching 2-d arrays with 0 <= wins <= games, got shapes "
                         f"{wins.shape} and {games.shape}.")
    w, g = torch.as_tensor(wins), torch.as_tensor(games)
    r = torch.zeros(sum(wins.shape), dtype=torch.float64, requires_grad=True)
    prior = (ELO_SCALE / prior_sd) ** 2
    opt = torch.optim.LBFGS([r], max_iter=500, tolerance_grad=1e-10, line_search_fn="strong_wolfe")

    def nll():
        opt.zero_grad()
        d = r[: wins.shape[0], None] - r[None, wins.shape[0]:]
        loss = -(w * torch.nn.functional.logsigmoid(d) + (g - w) * torch.nn.functional.logsigmoid(-d)).sum()
        loss = loss + 0.5 * prior * (r ** 2).sum()
        loss.backward()
        return loss

    opt.step(nll)
    elo = r.detach().numpy() * ELO_SCALE
    elo = elo - elo.mean() + ELO_BASE
    return elo[: wins.shape[0]], elo[wins.shape[0]:]
