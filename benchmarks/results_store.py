"""The results store: ``benchmarks/results/store.jsonl``, one JSON row per measured run, one schema for every benchmark.

Every row has exactly the fields of :data:`FIELDS` (``None`` where a run did not record one) plus ``current`` and
``extra``:

- ``benchmark``: the script that measured it (``presets``, ``preset_variants``, ``env_throughput``, ...);
- ``algorithm`` (a name, or ``{group: name}`` for a multi-team run), ``env``, ``env_kwargs``;
- ``preset``: the shipped preset the run measured (its settings as shipped then, or as shipped now), else ``None``;
  the preset a variant started from is ``extra["base_preset"]``;
- ``seed``, ``frames``, ``wall_s``; ``score`` (the normalized score where there is one), ``return``, and the paired
  baselines ``random`` / ``oracle`` (returns of those policies on the same episodes);
- ``torch_threads``, ``cpu``, ``cpu_capability``, ``versions`` (``{"python", "numpy", "torch", ...}``), ``commit``,
  ``date``, ``command``: what the figure depends on beside the code;
- ``current``: ``False`` once a later row measured the same thing (superseded rows stay, for the record);
- ``extra``: benchmark-specific fields (curves, throughput figures, the sweep's note, ...).

A new row supersedes the current rows with the same :func:`identity`: for a preset's run the (preset, seed), else the
benchmark, algorithm, env, env arguments, seed, frames and the fields of ``key`` that name a configuration (a label,
a variant, a batch size, ...). Writers append under a file lock, so sweeps side by side share the one store.

>>> row = make_row("demo", {"algorithm": "vdn", "seed": 0, "threads": 1, "normalized_score": 0.5}, live=False)
>>> row["score"], row["torch_threads"], row["current"], validate(row)
(0.5, 1, True, [])
"""

from __future__ import annotations

import datetime
import fcntl
import functools
import json
import numbers
import os
import platform
import re
import shlex
import subprocess
import sys
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
STORE = RESULTS / "store.jsonl"

_NUM = (numbers.Real, type(None))
#: field -> the types its value may have (besides the bools, ints and floats JSON gives back)
FIELDS: dict[str, tuple] = {
    "benchmark": (str,), "algorithm": (str, dict, type(None)), "env": (str, type(None)),
    "env_kwargs": (dict, type(None)), "preset": (str, type(None)), "seed": (int, type(None)),
    "frames": (int, type(None)), "wall_s": _NUM, "score": _NUM, "return": _NUM, "random": _NUM, "oracle": _NUM,
    "torch_threads": (int, type(None)), "cpu": (str, type(None)), "cpu_capability": (str, type(None)),
    "versions": (dict, type(None)), "commit": (str, type(None)), "date": (str, type(None)),
    "command": (str, type(None)), "current": (bool,), "extra": (dict,),
}
#: schema field <- the names benchmarks wrote it under, first found wins
ALIASES: dict[str, tuple[str, ...]] = {
    "algorithm": ("algorithm", "algo"), "env": ("env", "task"), "env_kwargs": ("env_kwargs",),
    "seed": ("seed",), "frames": ("frames",), "wall_s": ("wall_s",),
    "score": ("heldout_normalized_score", "normalized_score", "score", "trained_score"),
    "return": ("heldout_mean", "eval_return", "return", "team_return"),
    "random": ("heldout_random", "random"), "oracle": ("heldout_oracle", "oracle"),
    "torch_threads": ("threads", "torch_threads"), "cpu_capability": ("cpu_capability",),
    "commit": ("commit",), "date": ("date",), "command": ("command",),
}
#: the fields (top-level or in ``extra``) that name a configuration in our benchmarks, part of a row's identity
DEFAULT_KEY = ("table", "label", "run", "variant", "rule", "config", "kw", "args", "recipe", "threshold", "agent_net",
               "batch_size", "kind", "num_envs", "backend", "workers", "kwargs", "game")
_MACHINE = re.compile(r"^(?P<cpu>.*?)(?: \((?P<cap>[A-Z0-9_]+)\))?, (?P<cores>\d+) cores, (?P<rest>.*)$")


def validate(row: dict) -> list[str]:
    """What is wrong with ``row`` against the schema (an empty list when nothing is)."""
    problems = []
    if set(row) != set(FIELDS):
        problems.append(f"fields {sorted(set(row) ^ set(FIELDS))} missing or unexpected")
    for name, types in FIELDS.items():
        value = row.get(name)
        if name in row and not isinstance(value, types):
            problems.append(f"{name}={value!r} is not of {[t.__name__ for t in types]}")
        elif name in ("seed", "frames", "torch_threads") and isinstance(value, bool):
            problems.append(f"{name}={value!r} is a bool")
    if not row.get("benchmark"):
        problems.append("benchmark is empty")
    return problems


def parse_machine(text: str | None) -> dict:
    """``"AMD EPYC (AVX512), 2 cores, Python 3.11.7, numpy 2.4.6, torch 2.13.0+cpu"`` (``results_io.machine()``)
    -> ``{"cpu": "AMD EPYC, 2 cores", "cpu_capability": "AVX512", "versions": {"python": "3.11.7", ...}}``; the
    fields a string does not give stay ``None``; a string with more (``"..., torch 2.13.0+cpu (otherwise quiet)"``) is
    kept whole as ``"machine"``."""
    out = {"cpu": None, "cpu_capability": None, "versions": None}
    m = _MACHINE.match(text or "")
    if not m:
        return {**out, "cpu": text or None}
    versions = {}
    for part in m["rest"].split(", "):
        name, _, version = part.partition(" ")
        if version:
            versions[name.lower()] = version.split(" ")[0]
    lossless = all(len(part.split(" ")) == 2 for part in m["rest"].split(", "))
    return {"cpu": f"{m['cpu']}, {m['cores']} cores", "cpu_capability": m["cap"], "versions": versions or None,
            **({} if lossless else {"machine": text})}


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def context() -> dict:
    """What the running process measures on: CPU, torch's CPU capability, versions, commit (read once: the code the
    process runs), date, command and torch's threads."""
    import torch

    return {**_process_context(), "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "torch_threads": torch.get_num_threads()}


@functools.cache
def _process_context() -> dict:
    import numpy as np
    import torch

    versions = {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__}
    for name in ("torchrl", "tensordict", "marl_trl"):
        try:
            versions[name] = __import__(name).__version__
        except (ImportError, AttributeError):
            pass
    from marl_trl.trainer.runfolder import cpu_model

    cpu = cpu_model()
    commit = _git("rev-parse", "HEAD")
    if commit and _git("status", "--porcelain", "--untracked-files=no"):
        commit += "+dirty"  # the working tree differed from the commit
    script = Path(sys.argv[0]).resolve() if sys.argv and sys.argv[0] else None
    argv0 = str(script.relative_to(ROOT)) if script and script.is_relative_to(ROOT) else (sys.argv[0] or "python")
    return {"cpu": f"{cpu}, {os.cpu_count()} cores", "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "versions": versions, "commit": commit, "command": shlex.join(["python", argv0, *sys.argv[1:]])}


def make_row(benchmark: str, raw: dict, shared: dict | None = None, *, preset: str | None = None,
             live: bool = True) -> dict:
    """A store row from a benchmark's own row ``raw`` (and ``shared``, the fields of its whole table: machine,
    note, ...): the names of :data:`ALIASES` fill the schema, a ``machine`` string gives cpu and versions, the rest
    goes to ``extra`` (a ``preset`` a row names becomes ``extra["base_preset"]`` unless it is ``preset``, whose
    algorithm and env fill those fields where ``raw`` has none). With ``live`` the fields neither gives come from
    :func:`context` (a run of this process)."""
    src = {**(shared or {}), **raw}
    row = dict.fromkeys(FIELDS)
    row.update(benchmark=benchmark, preset=preset, current=True)
    used = set()
    for name, aliases in ALIASES.items():
        found = next((a for a in aliases if a in src and src[a] is not None), None)
        if found is not None:
            row[name], used = src[found], used | {found}
    if isinstance(src.get("machine"), str):
        parsed = parse_machine(src["machine"])
        for name in ("cpu", "cpu_capability", "versions"):
            row[name] = row[name] if row[name] is not None else parsed[name]
        used |= set() if "machine" in parsed else {"machine"}
    if preset is not None:  # a preset's run: its algorithm and env are the preset's
        from marl_trl.presets import get_preset

        p = get_preset(preset)
        for name, value in (("algorithm", p.algorithm), ("env", p.env), ("env_kwargs", p.env_kwargs)):
            row[name] = row[name] if row[name] is not None else value
    if live:
        for name, value in context().items():
            row[name] = row[name] if row[name] is not None else value
    for name in ("wall_s", "score", "return", "random", "oracle"):
        if isinstance(row[name], numbers.Real) and not isinstance(row[name], bool):
            row[name] = float(row[name])
    for name in ("seed", "frames", "torch_threads"):
        if isinstance(row[name], numbers.Integral) and not isinstance(row[name], bool):
            row[name] = int(row[name])
    extra = {k: v for k, v in src.items() if k not in used}
    if "preset" in extra:
        named = extra.pop("preset")
        if named is not None and named != preset:
            extra["base_preset"] = named
    row["extra"] = extra
    return row


def identity(row: dict, key: Iterable[str] = DEFAULT_KEY) -> str:
    """What a row measured: a later row with the same identity supersedes it (see the module docstring)."""
    if row["preset"] is not None:
        return json.dumps(["preset", row["preset"], row["seed"]])
    names = [row["benchmark"], row["algorithm"], row["env"], row["env_kwargs"], row["seed"], row["frames"]]
    names += [[k, row[k] if k in FIELDS else row["extra"].get(k)] for k in key
              if (row.get(k) if k in FIELDS else row["extra"].get(k)) is not None]
    return json.dumps(names, sort_keys=True, default=str)


_VOLATILE = ("current", "date", "commit", "command", "versions", "cpu", "cpu_capability")


def _same_measurement(a: dict, b: dict) -> bool:
    """Rows that record the same numbers (a table saved again after each run re-saves the rows it had)."""
    strip = ("note", "sweep", "header")
    return ({k: v for k, v in a.items() if k not in (*_VOLATILE, "extra")}
            == {k: v for k, v in b.items() if k not in (*_VOLATILE, "extra")}
            and {k: v for k, v in a["extra"].items() if k not in strip}
            == {k: v for k, v in b["extra"].items() if k not in strip})


def read(path: Path = STORE) -> list[dict]:
    """Every row of the store (an absent store has none)."""
    path = Path(path)
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def dumps(row: dict) -> str:
    """One store line: the schema's field order, ``extra`` last, no NaN."""
    return json.dumps({k: row[k] for k in FIELDS}, allow_nan=False, default=_plain)


def _plain(value):
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return value.tolist()
    if isinstance(value, (tuple, set)):
        return list(value)
    raise TypeError(f"a store row holds JSON values; got {type(value).__name__}: {value!r}")


def write(rows: list[dict], path: Path = STORE) -> None:
    """Replace the store's content with ``rows``, atomically (:func:`marl_trl.checkpoint.atomic_file`)."""
    from marl_trl.checkpoint import atomic_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as tmp:
        tmp.write_text("".join(dumps(r) + "\n" for r in rows))


@contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def supersede(rows: list[dict], new: list[dict], key: Iterable[str] = DEFAULT_KEY) -> tuple[list[dict], list[dict]]:
    """``rows`` with ``new`` added: a new row that records what a current row already records is skipped, and the
    current rows of the same identity as a new row are marked ``current: False``. Returns (all rows, rows added)."""
    key = tuple(key)
    rows, added = list(rows), []
    for row in new:
        problems = validate(row)
        if problems:
            raise ValueError(f"not a store row ({'; '.join(problems)}): {row}")
        ident = identity(row, key)
        same = [r for r in rows if r["current"] and identity(r, key) == ident]
        if any(_same_measurement(r, row) for r in same):
            continue
        for r in same:
            r["current"] = False
        rows.append(row)
        added.append(row)
    return rows, added


def add(new: list[dict], path: Path = STORE, key: Iterable[str] = DEFAULT_KEY) -> list[dict]:
    """Add ``new`` rows to the store at ``path`` (see :func:`supersede`), under a lock; returns the rows added."""
    path = Path(path)
    with _locked(path):
        rows, added = supersede(read(path), new, key)
        if added:
            write(rows, path)
    return added


def adopt(rows: list[dict], preset: str, label: str, benchmark: str = "preset_variants") -> list[dict]:
    """Make the current ``benchmark`` rows of variant ``label`` of ``preset`` that preset's runs, once the preset
    ships the variant's settings: each becomes a run of ``preset`` (``extra["base_preset"]`` dropped) and
    supersedes the preset's current row of its seed. A row that trained another preset's settings on a task
    (``preset_variants.py --on``: ``extra["settings_from"]``) is adopted by a new preset of that task, env arguments
    and those settings. Raises a ``ValueError`` when there are none, or when one of them did not run the preset as
    it ships now (:func:`measures_preset`). Returns the adopted rows."""
    from marl_trl.presets import PRESETS, get_preset

    p = get_preset(preset)
    shipped = {q.name: q for q in PRESETS}

    def on_its_task(r: dict) -> bool:  # a --on row of this preset's task and env arguments, with its settings
        src = shipped.get(r["extra"].get("settings_from"))  # None too for settings no shipped preset has now
        return (src is not None and r["env"] == p.env and r["env_kwargs"] == p.env_kwargs
                and r["algorithm"] == p.algorithm and src.settings == p.settings)

    mine = [r for r in current(rows, benchmark)
            if (r["extra"].get("base_preset") == preset or on_its_task(r)) and r["extra"].get("label") == label]
    if not mine:
        raise ValueError(f"no current {benchmark} row of preset {preset!r} with label {label!r}.")
    for r in mine:
        if not measures_preset(preset, r["extra"].get("kw") or {}, r["frames"]):
            raise ValueError(f"the {label!r} row of seed {r['seed']} ran {r['extra'].get('kw')} for {r['frames']} "
                             f"frames, which is not preset {preset!r} as it ships now: change the preset first.")
    seeds = {r["seed"] for r in mine}
    for r in rows:
        if r["current"] and r["preset"] == preset and r["seed"] in seeds:
            r["current"] = False
    for r in mine:
        r["preset"] = preset
        r["extra"].pop("base_preset", None)
        r["extra"].pop("settings_from", None)
    return mine


def adopt_in_store(preset: str, label: str, path: Path = STORE) -> list[dict]:
    """:func:`adopt` on the store at ``path``, under its lock; returns the adopted rows."""
    path = Path(path)
    with _locked(path):
        rows = read(path)
        adopted = adopt(rows, preset, label)
        write(rows, path)
    return adopted


def current(rows: list[dict], benchmark: str | None = None) -> list[dict]:
    """The current rows (of ``benchmark``)."""
    return [r for r in rows if r["current"] and benchmark in (None, r["benchmark"])]


def measures_preset(name: str | None, overrides: dict, frames: int | None = None) -> bool:
    """Whether a run from preset ``name`` with ``overrides`` ran the preset as it ships now: every override is one
    of the preset's own settings, and ``frames`` (when given) its budget to the batch."""
    if name is None:
        return False
    from marl_trl import default_config
    from marl_trl.presets import get_preset

    p = get_preset(name)
    settings = p.settings
    plain = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    if any(k not in settings or settings[k] != v for k, v in plain.items()):
        return False
    if frames is not None:  # collectors stop at the first whole batch past the budget
        batch = settings.get("frames_per_batch") or getattr(default_config(p.algorithm), "frames_per_batch", 1)
        return abs(frames - settings.get("total_frames", frames)) < batch
    return True
