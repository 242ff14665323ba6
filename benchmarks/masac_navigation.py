"""One MASAC run on continuous navigation ``observe_agents=True`` from its shipped preset
(``masac-navigation-continuous-observe_agents``) with ``CONFIG`` (JSON) overriding it, under the held-out protocol;
appends one JSON line (held-out normalized score on 2,000 episodes, wall time, periodic scores) to
benchmark ``masac_navigation`` of the results store. For the issue-12 question: does MASAC reach 0.80 in 5 minutes?

    python benchmarks/masac_navigation.py b4096-u8 masac '{"batch_size": 4096, "updates_per_batch": 8}' 0
"""

from __future__ import annotations

import sys
from pathlib import Path

from value_targets_navigation import main

OUT = Path(__file__).resolve().parent / "results" / "masac_navigation.jsonl"

if __name__ == "__main__":
    main(*sys.argv[1:], base={}, out_path=OUT, env_kwargs={"continuous_actions": True, "observe_agents": True},
         preset="masac-navigation-continuous-observe_agents")
