"""QMIX's successors on the matrix games, uniform exploration data (the papers' protocol; ``benchmarks/matrix_games.py``
runs 10 seeds and prints every learnt table, README "Matrix games").

- two-step game: each successor plays the optimum (return 8), where VDN plays 7;
- QTRAN's game ``[[8, -12, -12], [-12, 0, 0], [-12, 0, 0]]``: QTRAN, OW-QMIX and CW-QMIX play the optimum (0, 0),
  where VDN and QMIX play a 0 entry (``tests/test_matrix_games.py``). QPLEX does not here (see the README).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import matrix_games  # noqa: E402

SEEDS = range(2)  # the benchmark checks 10; two keep the default suite short
#: gradient updates on the QTRAN game (the benchmark's --matrix-updates 600; QTRAN's agents follow Q_jt slowly)
UPDATES = {"qtran": 600, "ow_qmix": 200, "cw_qmix": 200}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cw_qmix", "ow_qmix", "qplex", "qtran"])
def test_successors_play_the_two_step_optimum(name):
    for seed in SEEDS:
        r = matrix_games.run_two_step(name, seed, updates=200)
        assert r["return"] == 8.0 and r["path"] == "2B", f"{name} seed {seed}: {r['actions']}"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(UPDATES))
def test_successors_play_the_qtran_optimum(name):
    for seed in SEEDS:
        r = matrix_games.run_matrix(name, "qtran", seed, updates=UPDATES[name], batch_size=1000, lr_decay=True)
        q = np.array(r["q_tot"])
        assert r["action"] == [0, 0] and r["payoff"] == 8.0, f"{name} seed {seed}: {r['action']}, {q.round(2)}"
        # the learnt joint value ranks the optimum first (QTRAN: Q_jt; Weighted QMIX: its Q_tot)
        assert np.unravel_index(q.argmax(), q.shape) == (0, 0), f"{name} seed {seed}: {q.round(2)}"
