"""What every benchmark shares: the machine line and writing ``<name>.json`` + ``<name>.md`` under results/."""

from __future__ import annotations

import datetime
import json
import os
import platform
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

RESULTS = Path(__file__).resolve().parent / "results"


def cpu_capability() -> str:
    """The vector instruction set torch's CPU kernels dispatch to here (``"AVX512"``, ``"AVX2"``, ...; the
    ``ATEN_CPU_CAPABILITY`` environment variable lowers it). A few kernels (softplus, atanh, sigmoid) round the last
    bit differently under AVX2 and AVX-512, so a continuous-action run (MASAC's ``TanhNormal`` actors) reproduces to
    the digit only on hosts with the same capability; the README's reproducibility notes give the measurement."""
    return torch.backends.cpu.get_cpu_capability()


def machine() -> str:
    """CPU model, core count, torch's CPU capability and the versions that matter for the timings."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return (f"{cpu} ({cpu_capability()}), {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numpy {np.__version__}, torch {torch.__version__}")


def save(name: str, data: dict, md: str | None = None, out: Path = RESULTS) -> Path:
    """Write ``out/name.json`` (and ``out/name.md`` when ``md`` is given); returns the JSON path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps(data, indent=2))
    if md is not None:
        (out / f"{name}.md").write_text(md)
    return path


def append_line(path: Path, row: dict, echo: bool = False) -> dict:
    """Append ``row`` as one JSON line to ``path`` (a sweep interrupted keeps what finished); print it too with
    ``echo``. The line also records the day and :func:`cpu_capability` (unless ``row`` has them), the two things a
    wall time or a continuous-action score depends on beside the code. Returns the row written."""
    row = {**row, "date": row.get("date", datetime.date.today().isoformat()),
           "cpu_capability": row.get("cpu_capability", cpu_capability())}
    line = json.dumps(row)
    if echo:
        print(line, flush=True)
    with Path(path).open("a") as f:
        f.write(line + "\n")
    return row


def load_rows(names: list[str], out: Path = RESULTS) -> list[dict]:
    """The ``"rows"`` of ``out/<name>.json`` for every name, in order (to merge runs split over processes)."""
    return [row for name in names for row in json.loads((Path(out) / f"{name}.json").read_text())["rows"]]


@contextmanager
def patched(replacements):
    """Set ``owner.attr = value`` for every ``(owner, attr, value)`` (timers around a run's calls) and put every
    original back on exit, also when the run raises."""
    saved = [(owner, attr, owner.__dict__.get(attr)) for owner, attr, _ in replacements]
    try:
        for owner, attr, value in replacements:
            setattr(owner, attr, value)
        yield
    finally:
        for owner, attr, original in reversed(saved):
            if original is None:
                delattr(owner, attr)
            else:
                setattr(owner, attr, original)
