"""One run of a shipped preset with ``CONFIG`` (JSON) overriding some of its settings, under the held-out protocol;
adds one row (held-out normalized score on 2,000 episodes, wall time, periodic scores, torch threads) to
benchmark ``preset_variants`` of the results store (a run of the preset itself when every setting ``CONFIG``
changes is the preset's own). How a preset's recipe is changed before the change ships: the same
seed, the preset with one thing different. ``TORCH_THREADS`` (default 1) sets torch's threads; ``RUN_NOTE`` says what
else ran on the machine (stored as the row's ``note``).

    TORCH_THREADS=2 python benchmarks/preset_variants.py mappo-navigation-observe_agents mb2400 \\
        '{"minibatch_size": 2400}' 0

Once the preset ships a variant's settings, ``--adopt PRESET LABEL`` makes that variant's rows the preset's runs
(:func:`results_store.adopt`: refused unless each row ran the preset as it ships now).
"""

from __future__ import annotations

import sys
from pathlib import Path

import results_store
from value_targets_navigation import main

from marl_trl.presets import get_preset

OUT = Path(__file__).resolve().parent / "results" / "preset_variants.jsonl"

if __name__ == "__main__":
    if sys.argv[1:2] == ["--adopt"] and len(sys.argv) == 4:
        adopted = results_store.adopt_in_store(*sys.argv[2:])
        print(f"{len(adopted)} rows of {sys.argv[3]} are now runs of {sys.argv[2]} (seeds "
              f"{sorted(r['seed'] for r in adopted)})")
        sys.exit(0)
    if len(sys.argv) not in (4, 5):
        sys.exit(__doc__)
    name, label, config, *seed = sys.argv[1:]
    p = get_preset(name)
    main(label, p.algorithm, config, *seed, base={}, out_path=OUT, env=p.env, env_kwargs=p.env_kwargs, preset=p.name)
