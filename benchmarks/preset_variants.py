"""One run of a shipped preset with ``CONFIG`` (JSON) overriding some of its settings, under the held-out protocol;
adds one row (held-out normalized score on 2,000 episodes, wall time, periodic scores, torch threads) to
benchmark ``preset_variants`` of the results store (a run of the preset itself when every setting ``CONFIG``
changes is the preset's own). How a preset's recipe is changed before the change ships: the same
seed, the preset with one thing different. ``TORCH_THREADS`` (default 1) sets torch's threads; ``RUN_NOTE`` says what
else ran on the machine (stored as the row's ``note``).

    TORCH_THREADS=2 python benchmarks/preset_variants.py mappo-navigation-observe_agents mb2400 \\
        '{"minibatch_size": 2400}' 0

``--on ENV [ENV_KWARGS]`` trains the preset's settings on another task (``ENV_KWARGS``: the env's arguments as JSON,
default none), one the preset's algorithm has no preset for: how a new task's preset is found. Its row names the
preset as ``settings_from`` and is no run of it.

    python benchmarks/preset_variants.py --on Foraging-10x10-3p-3f-v3 qmix-Foraging-8x8-2p-2f-coop gru \\
        '{"agent_net": "gru"}' 0

Once the preset ships a variant's settings, ``--adopt PRESET LABEL`` makes that variant's rows the preset's runs
(:func:`results_store.adopt`: refused unless each row ran the preset as it ships now).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import results_store
from value_targets_navigation import main

from marl_trl.presets import find_preset, get_preset

OUT = Path(__file__).resolve().parent / "results" / "preset_variants.jsonl"

if __name__ == "__main__":
    if sys.argv[1:2] == ["--adopt"] and len(sys.argv) == 4:
        adopted = results_store.adopt_in_store(*sys.argv[2:])
        print(f"{len(adopted)} rows of {sys.argv[3]} are now runs of {sys.argv[2]} (seeds "
              f"{sorted(r['seed'] for r in adopted)})")
        sys.exit(0)
    args = sys.argv[1:]
    on, on_kwargs = None, {}
    if args[:1] == ["--on"] and len(args) > 1:  # --on ENV [ENV_KWARGS as JSON] PRESET LABEL CONFIG [SEED]
        on, args = args[1], args[2:]
        if args[:1] and args[0].startswith("{"):
            on_kwargs, args = json.loads(args[0]), args[1:]
    if len(args) not in (3, 4):
        sys.exit(__doc__)
    name, label, config, *seed = args
    p = get_preset(name)
    if on is None:
        main(label, p.algorithm, config, *seed, base={}, out_path=OUT, env=p.env, env_kwargs=p.env_kwargs,
             preset=p.name)
    elif (own := find_preset(p.algorithm, on, on_kwargs)) is not None:
        sys.exit(f"--on {on} {json.dumps(on_kwargs)}: {p.algorithm} has the preset {own.name!r} there; run its "
                 f"variants without --on")
    else:
        main(label, p.algorithm, config, *seed, base=dict(p.settings), out_path=OUT, env=on, env_kwargs=on_kwargs,
             extra={"settings_from": p.name})
