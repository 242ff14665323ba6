"""What a run keeps: its folder (``runs/<algorithm>-<env>-<YYYYmmdd-HHMMSS>-seed<s>/`` by default), the
``config.json`` that replays it and the ``result.json`` of its held-out evaluation.

A run folder holds ``config.json`` (written before training starts: the algorithm, its resolved config, the run
settings, the preset applied and what the caller overrode, the env and its arguments, versions, CPU, torch threads
and the git commit), ``checkpoint.pt``, the logger's files, ``learning_curve.png`` and ``result.json``.
``marl_trl.train(config="<run>/config.json")`` (``marl-trl train --config <run>/config.json``) trains the same run
again: same seed, same history on the same kind of CPU.

The root of the default folders is ``runs/`` under the working directory, or ``$MARL_TRL_RUNS`` where set.

>>> run_dir_name("qmix", "navigation", 0, stamp="20261222-101500")
'qmix-navigation-20261222-101500-seed0'
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from ..checkpoint import atomic_file, config_dict

__all__ = ["CONFIG_FILE", "FORMAT", "RESULT_FILE", "claim_run_dir", "cpu_model", "default_run_dir",
           "environment_record", "plain", "read_run_config", "run_dir_name", "write_json", "write_run_config",
           "write_text_atomic"]

CONFIG_FILE, RESULT_FILE = "config.json", "result.json"
#: the tag of a run's ``config.json``
FORMAT = "marl-trl-run-config"


def run_dir_name(algorithm: str, env: str, seed: int, stamp: str | None = None) -> str:
    """``<algorithm>-<env>-<YYYYmmdd-HHMMSS>-seed<seed>``."""
    stamp = stamp or datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return f"{algorithm}-{env}-{stamp}-seed{seed}"


def default_run_dir(algorithm: str, env: str, seed: int) -> Path:
    """The folder a run without ``log_dir=`` would take under ``$MARL_TRL_RUNS`` (default ``runs``); the run takes
    it with :func:`claim_run_dir` once it is built."""
    return Path(os.environ.get("MARL_TRL_RUNS", "runs")) / run_dir_name(algorithm, env, seed)


def claim_run_dir(path: Path) -> Path:
    """Create ``path`` for a new run, atomically: a name another run already holds (two runs started in the same
    second, e.g. a sweep's seeds side by side) gets ``-2``, ``-3``, ... so no two runs share a folder."""
    candidate, n = path, 1
    while True:
        try:
            candidate.mkdir(parents=True, exist_ok=False)
            return candidate
        except FileExistsError:
            n += 1
            candidate = path.with_name(f"{path.name}-{n}")


def plain(value: Any) -> Any:
    """``value`` as JSON: tuples and paths become lists and strings, modules and functions their names."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, torch.device):
        return str(value)
    return f"<{type(value).__name__}>"


def _git_commit() -> str | None:
    """The commit of the git tree marl_trl runs from, if it is one (``+dirty`` with uncommitted changes)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if commit.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit.stdout.strip() + ("+dirty" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` says."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return cpu


def environment_record() -> dict:
    """Versions, CPU, torch threads and the git commit: what a figure needs to be reproduced."""
    from importlib.metadata import PackageNotFoundError, version

    import numpy
    import tensordict
    import torchrl

    try:
        marl_trl_version = version("marl-trl")
    except PackageNotFoundError:  # running from a source tree that was not installed
        marl_trl_version = None

    return {"versions": {"marl_trl": marl_trl_version, "python": platform.python_version(), "torch": torch.__version__,
                         "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
                         "numpy": numpy.__version__},
            "cpu": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(), "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads(), "commit": _git_commit(),
            "date": datetime.datetime.now().isoformat(timespec="seconds")}


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``text`` at ``path``, written whole to a temporary file of this process and renamed into place: a reader (or
    another writer) never sees half a file."""
    path = Path(path)
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path: Path, data: dict) -> Path:
    """``data`` as indented JSON at ``path``, written atomically."""
    return write_text_atomic(path, json.dumps(plain(data), indent=2) + "\n")


def write_run_config(path: Path, *, algorithm: str, config: Any, settings: Any, env_name: str | None, env: Any,
                     preset: Any, overrides: Mapping) -> Path:
    """``config.json`` of a run: what :func:`read_run_config` reads back to replay it."""
    run = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
           if f.name not in ("eval_env", "callback", "resume", "log_dir", "env_kwargs")}
    if not isinstance(run["logger"], (str, type(None))):  # a Logger object: a replay logs to CSV
        run["logger"] = "csv"
    fields = config_dict(config)
    return write_json(path, {
        "format": FORMAT, "algorithm": algorithm, "env": env_name or type(env).__name__,
        "registered_env": env_name is not None, "env_kwargs": dict(settings.env_kwargs), "config": fields,
        "run": run, "preset": preset.name if preset is not None else None,
        "preset_fields": preset.config_overrides(list(fields)) if preset is not None else {},
        "overrides": dict(overrides), "resumed_from": settings.resume, **environment_record()})


def read_run_config(path: str | os.PathLike) -> dict:
    """The ``config.json`` of a run (a file, or the run folder holding one); a file that is not one is a
    ``ValueError``."""
    path = Path(path)
    if path.is_dir():
        path = path / CONFIG_FILE
    if not path.is_file():
        raise ValueError(f"{path} does not exist (expected a run's {CONFIG_FILE}, written by marl_trl.train).")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}).") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a marl-trl run config (no 'format': '{FORMAT}').")
    return data
