"""One COMA run on navigation ``observe_agents=True`` under the held-out protocol (issue 12's COMA ablations).

The base recipe (96 envs, 2,400-frame batches in 3 minibatches x 4 epochs, lr 1e-3, gamma 0.9, lambda 0.8, 600k
frames) is the first one measured; ``CONFIG`` (JSON) overrides it. Appends one JSON line (held-out normalized score on
2,000 episodes, return, wall time, the periodic evaluations' scores) to benchmark ``coma_navigation`` of the results
store.

    python benchmarks/coma_navigation.py clip-norm coma '{"clip_epsilon": 0.2, "normalize_advantage": true}' 0
"""

from __future__ import annotations

import sys
from pathlib import Path

from value_targets_navigation import main

OUT = Path(__file__).resolve().parent / "results" / "coma_navigation.jsonl"
BASE = dict(num_envs=96, frames_per_batch=2400, minibatch_size=800, num_epochs=4, lr=1e-3, gamma=0.9, td_lambda=0.8,
            total_frames=600_000)

if __name__ == "__main__":
    main(*sys.argv[1:], base=BASE, out_path=OUT)
