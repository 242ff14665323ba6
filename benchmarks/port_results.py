"""One-off port (issue 38): every result file the benchmarks wrote before the store, as store rows.

    python benchmarks/port_results.py                 # writes benchmarks/results/store.jsonl from commit REV
    python benchmarks/port_results.py --check         # the store's ported rows are what the files give

The files are read from git (commit :data:`REV`, the last one that held them), so the port can be re-run and
checked after they left the tree. Each file's rows become store rows (:func:`results_store.make_row`, nothing
the files lack is filled in: no date, commit or command where a file did not record one); ``extra["table"]`` names
the file a row came from where it is not the benchmark's own. Files are taken in the order they were last
committed and each row supersedes the earlier rows that measured the same thing (:func:`results_store.supersede`).

Five choices are made here, by hand, once:

- a run copied from one file into another (``presets.json`` kept copies of ``preset_variants.jsonl`` runs and of the
  ``presets_*`` sweeps; ``communication_long.json`` one of ``communication.json``) is one row: the first file's,
  with the fields only the copy has (frames, the baselines) added;
- the rows behind each preset's figure in ``marl_trl/presets.toml`` (:data:`FIGURES`) are that preset's current
  rows, with the command that gives the row (its script and the arguments the row records; for ``presets.py``'s
  runs, which record none, the preset's ``command``); every other run of the preset is superseded;
- a preset's run that names only the preset (``presets.json``) gets the preset's algorithm and env;
- a variant of a preset (``preset_variants.jsonl``) is a run of the preset when every setting it changed is what
  the preset ships now; otherwise the preset it started from is ``extra["base_preset"]``;
- QPLEX's matrix-game runs in ``successors/`` are superseded by ``successors_qplex/`` (the mixer changed between).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys

import results_store as store

REV = "9fd513e3b39b8857cd50e50b746e1137c0abd313"
PREFIX = "benchmarks/results/"
#: preset -> (benchmark, label, seeds) of the runs behind its figure (label None: presets.py's runs); a label may
#: be {seed: label}
FIGURES = {
    "mappo-navigation-observe_agents": ("presets", None, range(5)),
    "mappo-navigation": ("presets", None, range(5)),
    "mappo-navigation-commnet": ("preset_variants", {0: "commnet-preset-240envs", 1: "commnet-preset-240envs-rerun",
                                                     2: "commnet-preset-240envs"}, range(3)),
    "mappo-navigation-tarmac": ("preset_variants", "tarmac-others-240envs-1.4M", range(3)),
    "ippo-navigation-observe_agents": ("presets", None, range(5)),
    "maddpg-navigation-continuous-observe_agents": ("presets", None, range(5)),
    "vdn-navigation-observe_agents": ("presets", None, range(5)),
    "mappo-simple_spread": ("presets", None, range(5)),
    "masac-navigation-continuous-observe_agents": ("preset_variants", "masac-500k-12upd", range(5)),
    "qmix-navigation-observe_agents": ("preset_variants", "qmix-hyper2", range(5)),
    "qmix-navigation": ("value_targets_navigation", "qmix-default-obs-hyper2-noshare", range(3)),
    "qplex-navigation-observe_agents": ("preset_variants", "qplex-preset", range(5)),
    "qmix-simple_spread": ("preset_variants", "qmix-spread-hyper2-best-4.4M", range(5)),
    "vdn-simple_spread": ("value_targets_navigation", "vdn-spread-value_fast-eval25k", range(5)),
    "coma-navigation-observe_agents": ("coma_navigation", "advret-ppo-lrend0-ep5-f2.4M-t2", range(3)),
}
#: the base recipes value_targets_navigation.py and coma_navigation.py put under a run's overrides
BASES = {"value_targets_navigation": dict(num_envs=64, frames_per_batch=1600, gamma=0.97, lr=1e-3, batch_size=512,
                                          hidden_sizes=[128, 128], total_frames=200_000),
         "coma_navigation": dict(num_envs=96, frames_per_batch=2400, minibatch_size=800, num_epochs=4, lr=1e-3,
                                 gamma=0.9, td_lambda=0.8, total_frames=600_000),
         "preset_variants": {}}
#: result file (under benchmarks/results/) -> benchmark, where the file is not the benchmark's own
BENCHMARK_OF = {"actor_critic_quick.json": "actor_critic", "actor_critic_sac.json": "actor_critic",
                "env_throughput_po.json": "env_throughput", "value_decomposition_alone.json": "value_decomposition",
                "value_decomposition_profile.json": "value_decomposition"}


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=store.ROOT, capture_output=True, text=True, check=True).stdout


def benchmark_of(name: str) -> str:
    stem = name.split("/")[0] if "/" in name else name.rsplit(".", 1)[0]
    if name in BENCHMARK_OF:
        return BENCHMARK_OF[name]
    for prefix in ("presets", "communication", "league"):
        if stem.startswith(prefix):
            return "league_tag" if prefix == "league" else prefix
    return "matrix_games" if name.endswith("matrix_games.json") else stem


def table_of(name: str, benchmark: str) -> dict:
    stem = name.split("/")[0] if "/" in name else name.rsplit(".", 1)[0]
    return {} if stem == benchmark else {"table": stem}


def rows_of(name: str, text: str) -> list[dict]:
    """The store rows of one result file (``name`` relative to benchmarks/results/)."""
    bench = benchmark_of(name)
    table = table_of(name, bench)

    def row(raw: dict, shared: dict | None = None, preset: str | None = None) -> dict:
        return store.make_row(bench, {**raw, **table}, shared, preset=preset, live=False)

    if name.endswith(".jsonl"):
        lines = [json.loads(line) for line in text.splitlines() if line.strip()]
        if bench == "qplex_tabular":  # one line per invocation of 10 seeds: one row per seed
            return [row(run, {**{k: v for k, v in line.items() if k != "runs"}, "args": line["args"]})
                    for line in lines for run in line["runs"]]
        return [row(r, preset=_preset_of(bench, r)) for r in lines]
    data = json.loads(text)
    if isinstance(data, list):  # value_decomposition_profile.json
        return [row({**r, "kind": "profile"}) for r in data]
    if bench == "matrix_games":
        meta = data["meta"]
        shared = {**{k: v for k, v in meta.items() if k != "timings"}, "total_seconds": meta["total_seconds"]}
        return [row({"game": game, "algorithm": algo, **run, "group_seconds": meta["timings"][f"{game}/{algo}"]},
                    shared) for game, algos in data["runs"].items() for algo, runs in algos.items() for run in runs]
    if bench == "pettingzoo_vs_ours":
        shared = {k: v for k, v in data.items() if k != "runs"}
        shared.update(random=data["baselines"]["random"], oracle=data["baselines"]["oracle"])
        return [row(r[c], shared) for r in data["runs"] for c in r]
    if bench == "level_based_foraging":
        out = [row({**r, "command": f"python benchmarks/level_based_foraging.py {r['command']}"})
               for r in data["rows"]]
        return out + [row({**s, "kind": "throughput"}, {"machine": data["throughput_machine"]})
                      for s in data["throughput"]]
    if bench == "collector_throughput":
        shared = {k: v for k, v in data.items() if k not in ("rows", "profile")}
        return [row(r, shared) for r in data["rows"]] + [row({**data["profile"], "kind": "profile"}, shared)]
    if bench == "decentralised_rules":
        return [row({**r, "label": f"{r['actions']}/{r['rule']}"}) for r in data["rows"]]
    if isinstance(data.get("rows"), list):
        shared = {k: v for k, v in data.items() if k not in ("rows", "summary", "meta")} | data.get("meta", {})
        return [row(r, shared, preset=r.get("preset") if bench == "presets" else None) for r in data["rows"]]
    return [row({k: v for k, v in data.items()})]  # one measurement (exploration_schedule, ray_two_nodes)


def _preset_of(bench: str, raw: dict) -> str | None:
    """The preset a variant row measured, if every setting it changed is the preset's own now."""
    if bench not in BASES or not raw.get("preset"):
        return None
    return raw["preset"] if store.measures_preset(raw["preset"], {**BASES[bench], **raw.get("kw", {})}) else None


def _league_rows(folder: str, summary: str, league: str) -> dict:
    s, lg = json.loads(summary), json.loads(league)
    raw = {**s, **lg, "algorithm": lg["args"]["learners"], "env": lg["args"]["env"],
           "env_kwargs": lg["args"]["env_kwargs"], "seed": lg["args"]["seed"], "wall_s": s["league_wall_s"]}
    raw.pop("league_wall_s")
    return store.make_row("league_tag", {**raw, "table": folder}, live=False)


def _same_run(a: dict, b: dict) -> bool:
    return (a["seed"] == b["seed"] and a["score"] == b["score"] and a["score"] is not None
            and a["wall_s"] is not None and b["wall_s"] is not None and abs(a["wall_s"] - b["wall_s"]) < 1e-6)


def _merge_copies(rows: list[dict]) -> list[dict]:
    """One row per run: a later row that records the same run (seed, score and wall time to the microsecond) adds
    only the schema fields the first one lacks."""
    out: list[dict] = []
    for r in rows:
        first = next((o for o in out if _same_run(o, r)), None)
        if first is None:
            out.append(r)
            continue
        if "source" in first["extra"] and "source" not in r["extra"]:  # the copy came first: the original leads
            out[out.index(first)], first, r = r, r, first
        for k in store.FIELDS:
            if first[k] is None and r[k] is not None:
                first[k] = r[k]
        for k, v in r["extra"].items():
            if k not in first["extra"] and k not in ("table", "source", "note"):
                first["extra"][k] = v
    return out


def port(rev: str = REV) -> list[dict]:
    """Every store row the result files of ``rev`` give, with ``current`` decided (see the module docstring)."""
    names = [n[len(PREFIX):] for n in git("ls-tree", "-r", "--name-only", rev, PREFIX).split()
             if n.endswith((".json", ".jsonl")) and not n.endswith("store.jsonl")]
    when = {n: int(git("log", "-1", "--format=%ct", rev, "--", PREFIX + n) or 0) for n in names}
    rows: list[dict] = []
    for name in sorted(names, key=lambda n: (when[n], n)):
        text = git("show", f"{rev}:{PREFIX}{name}")
        if name.endswith("league.json"):
            folder = name.split("/")[0]
            rows.append(_league_rows(folder, git("show", f"{rev}:{PREFIX}{folder}/summary.json"), text))
        elif not name.endswith("summary.json"):
            rows += rows_of(name, text)
    rows = _merge_copies(rows)
    for r in rows:
        r["current"] = True
    rows, _ = store.supersede([], rows)
    for r in rows:  # QPLEX re-measured with the advantages detached (successors_qplex/): the earlier mixer's runs
        if r["benchmark"] == "matrix_games" and r["extra"].get("table") == "successors" and r["algorithm"] == "qplex":
            r["current"] = False
    return _mark_figures(rows)


def _mark_figures(rows: list[dict]) -> list[dict]:
    from marl_trl.presets import get_preset

    for name, (bench, label, seeds) in FIGURES.items():
        command = get_preset(name).result["command"]
        for seed in seeds:
            want = label.get(seed) if isinstance(label, dict) else label
            found = [r for r in rows if r["benchmark"] == bench and r["seed"] == seed
                     and r["extra"].get("label") == want and (r["preset"] == name if want is None else True)]
            if not found:
                raise LookupError(f"no {bench} row of {name} seed {seed} ({want})")
            figure = found[-1]
            figure["preset"], figure["command"] = name, _command(figure) or command.replace("<seed>", str(seed))
            figure["extra"].pop("base_preset", None)
        for r in rows:
            if r["preset"] == name:
                r["current"] = False
        for seed in seeds:
            want = label.get(seed) if isinstance(label, dict) else label
            [r for r in rows if r["benchmark"] == bench and r["seed"] == seed and r["preset"] == name
             and r["extra"].get("label") == want][-1]["current"] = True
    return rows


def _command(row: dict) -> str | None:
    """The command that gives a one-run benchmark's row, from what the row records (its script's arguments)."""
    e, script = row["extra"], f"python benchmarks/{row['benchmark']}.py"
    if row["benchmark"] == "preset_variants":
        args = [e.get("base_preset") or row["preset"], e["label"], json.dumps(e["kw"]), str(row["seed"])]
    elif row["benchmark"] in ("value_targets_navigation", "coma_navigation"):
        args = [e["label"], row["algorithm"], json.dumps(e["kw"]), str(row["seed"])]
        if row["benchmark"] == "value_targets_navigation" and row["env"] is not None:
            args += [row["env"], json.dumps(row["env_kwargs"])]
    else:
        return None
    return shlex.join([*script.split(), *args])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", default=REV, help="the commit whose benchmarks/results/ files are ported")
    ap.add_argument("--check", action="store_true", help="compare with the store instead of writing it")
    args = ap.parse_args(argv)
    rows = port(args.rev)
    if args.check:  # rows added since may have superseded ported ones: `current` is not compared
        def plain(r):
            return store.dumps({**r, "current": None})
        ok = [plain(r) for r in rows] == [plain(r) for r in store.read()[:len(rows)]]
        print(f"{len(rows)} ported rows; the store {'begins with them' if ok else 'differs'}")
        return 0 if ok else 1
    store.write(rows)
    n_current = sum(r["current"] for r in rows)
    print(f"wrote {len(rows)} rows ({n_current} current, {len(rows) - n_current} superseded) to {store.STORE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
