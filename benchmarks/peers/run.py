"""BenchMARL's and TorchRL's own MAPPO and QMIX against ours, at equal frames and seed, on VMAS navigation and balance.

    .venv/bin/python benchmarks/peers/run.py --torchrl-source ~/src/rl               # 120,000 frames, seed 0, all
    .venv/bin/python benchmarks/peers/run.py --frames 6000 --systems benchmarl ours --tasks navigation
    .venv/bin/python benchmarks/peers/run.py --torchrl-source ~/src/rl --seed 1 --store  # rows of benchmark "peers"

Run it with our venv's python (it runs ``ours`` there). The peers cannot share our venv (BenchMARL 1.5.2 needs
torchrl < 0.12), so it builds one venv per peer under ``benchmarks/peers/.venvs/`` (ignored by git) on first use,
with the exact versions of :data:`VENVS` (torch: the CPU wheel; ``--torch-index`` names where to find it), and runs
every (system, algorithm, task) in its own process: ``systems.py`` says what each system runs and what it
overrides. TorchRL's ``sota-implementations/multiagent`` scripts come in the torchrl wheel but their yaml configs
do not, and PyPI has no torchrl sdist: ``--torchrl-source`` is a checkout of pytorch/rl (tag ``v0.15.0``) whose
configs the installed scripts read.

Each run prints one JSON line: wall time (building to the last evaluation, in its process), frames, frames/s, the
final greedy return (see ``systems.py``: the same evaluation episodes for BenchMARL and ours, TorchRL's own for its
scripts) and the versions it ran on. With ``--store`` it is also a row of benchmark ``peers`` in the results store
(``extra["system"]`` names the system; ``extra["peer_versions"]`` its versions, whereas the row's ``versions`` are
our venv's). Torch runs on ``--threads`` threads in every system.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
VENV_DIR, RUN_DIR = HERE / ".venvs", HERE / ".runs"
NAME = "peers"
TORCH = "torch==2.13.0"  # the CPU wheel (``pip install torch==2.13.0`` finds it here; elsewhere: --torch-index)
#: venv -> its exact pins; ``--no-deps`` ones are installed without their requirements: BenchMARL asks for
#: torchvision, which nothing it runs here imports and whose PyPI wheel does not import beside the CPU torch wheel
VENVS = {
    "benchmarl": {"pins": ["torchrl==0.11.1", "tensordict==0.11.0", "vmas==1.5.2", "hydra-core==1.3.8",
                           "omegaconf==2.3.1", "tqdm==4.70.1", "av==13.1.0", "numpy==2.4.6"],
                  "no_deps": ["benchmarl==1.5.2"]},
    "torchrl": {"pins": ["torchrl==0.15.0", "tensordict==0.15.7", "vmas==1.5.2", "hydra-core==1.3.8",
                         "omegaconf==2.3.1", "tqdm==4.70.1", "numpy==2.4.6"], "no_deps": []},
}
#: BenchMARL 1.5.2's conf/task/vmas/<task>.yaml: every system trains and evaluates on these scenario arguments
TASKS = {
    "navigation": {"max_steps": 100, "n_agents": 3, "collisions": True, "agents_with_same_goal": 1,
                   "observe_all_goals": False, "shared_rew": False, "split_goals": False, "lidar_range": 0.35,
                   "agent_radius": 0.1},
    "balance": {"max_steps": 100, "n_agents": 4, "random_package_pos_on_line": True, "package_mass": 5},
}


def venv_python(name: str, torch_index: str | None) -> Path:
    """The python of venv ``name``, built first if it is missing or was built with other pins."""
    spec = VENVS[name]
    root, stamp = VENV_DIR / name, json.dumps([TORCH, spec], sort_keys=True)
    python = root / "bin" / "python"
    if (root / "pins.json").exists() and (root / "pins.json").read_text() == stamp:
        return python
    print(f"peers: building {root}", file=sys.stderr, flush=True)
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(root)], check=True)
    pip = [str(python), "-m", "pip", "install", "--quiet"]
    subprocess.run([*pip, TORCH, *(["--index-url", torch_index] if torch_index else [])], check=True)
    subprocess.run([*pip, TORCH, *spec["pins"]], check=True)  # torch named again: pip keeps the CPU build
    if spec["no_deps"]:
        subprocess.run([*pip, "--no-deps", *spec["no_deps"]], check=True)
    (root / "pins.json").write_text(stamp)
    return python


def run_one(python: Path, system: str, algorithm: str, task: str, args) -> dict:
    """``systems.py`` in ``python`` for one (system, algorithm, task); its JSON result."""
    run_dir = RUN_DIR / f"{system}-{algorithm}-{task}-seed{args.seed}"
    shutil.rmtree(run_dir, ignore_errors=True)  # its logs are read back: none of an earlier run
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [str(python), str(HERE / "systems.py"), system, algorithm, task, "--frames", str(args.frames),
               "--seed", str(args.seed), "--eval-episodes", str(args.eval_episodes), "--threads", str(args.threads),
               "--task-kwargs", json.dumps(TASKS[task]), "--run-dir", str(run_dir), "--out", str(out)]
        if system == "torchrl":
            cmd += ["--torchrl-source", str(args.torchrl_source), "--torchrl-set", *args.torchrl_set]
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads)}
        subprocess.run(cmd, check=True, stdout=sys.stderr, env=env)  # stdout: our JSON lines only
        result = json.loads(out.read_text())
    return {"system": system, "algorithm": algorithm, "task": task, "env_kwargs": TASKS[task], "seed": args.seed,
            "threads": args.threads, **result, "fps": result["frames"] / result["wall_s"]}


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--algorithms", nargs="+", default=["mappo", "qmix"], choices=["mappo", "qmix"])
    ap.add_argument("--systems", nargs="+", default=["benchmarl", "torchrl", "ours"],
                    choices=["benchmarl", "torchrl", "ours"])
    ap.add_argument("--eval-episodes", type=int, default=200, help="episodes of every final evaluation")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (and OMP_NUM_THREADS) of every run")
    ap.add_argument("--torchrl-source", type=Path, help="a checkout of pytorch/rl (v0.15.0): the multiagent configs")
    ap.add_argument("--torchrl-set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="more hydra overrides for TorchRL's scripts, e.g. collector.frames_per_batch=6000")
    ap.add_argument("--torch-index", help="pip index of the CPU torch wheel, e.g. https://download.pytorch.org/whl/cpu")
    ap.add_argument("--store", action="store_true", help="add every run to the results store (benchmark 'peers')")
    args = ap.parse_args(argv)
    if "torchrl" in args.systems:
        if args.torchrl_source is None:
            ap.error("--systems torchrl needs --torchrl-source PATH, a checkout of pytorch/rl: the torchrl wheel has "
                     "the multiagent scripts but not their yaml configs, and PyPI has no torchrl sdist")
        version = args.torchrl_source / "version.txt"
        pinned = VENVS["torchrl"]["pins"][0].split("==")[1]
        if version.exists() and version.read_text().strip() != pinned:
            print(f"peers: {args.torchrl_source} is torchrl {version.read_text().strip()}, the venv runs {pinned}'s "
                  f"scripts with its configs", file=sys.stderr)
    missing = [m for m in ("marl_trl", "vmas") if importlib.util.find_spec(m) is None]
    if "ours" in args.systems and missing:
        ap.error(f"ours runs in this python, which lacks {missing}: run it with our venv's python, with the test "
                 f"or bench extra installed (pip install -e '.[bench]')")
    if args.store:
        sys.path.insert(0, str(HERE.parent))
        from results_io import add_run
    pythons = {s: Path(sys.executable) if s == "ours" else venv_python(s, args.torch_index) for s in args.systems}
    rows = []
    for task in args.tasks:
        for algorithm in args.algorithms:
            for system in args.systems:
                row = run_one(pythons[system], system, algorithm, task, args)
                print(json.dumps(row), flush=True)
                if args.store:
                    stored = {k: v for k, v in row.items() if k not in ("task", "versions")}
                    if "overrides" in stored:  # hydra's run dir, relative to the repository: no machine's paths
                        root = f"{HERE.parents[1]}/"
                        stored["overrides"] = [o.replace(root, "") for o in stored["overrides"]]
                    add_run(NAME, {**stored, "env": task, "peer_versions": row["versions"]},
                            key=("system", "overrides"))
                rows.append(row)
    return rows


if __name__ == "__main__":
    main()
