"""A run's one-page report, ``report.md`` in its folder: written at the end of ``marl_trl.train`` beside
``result.json``, and again by ``marl-trl report RUN_DIR`` (:func:`write_report`).

It reads the folder's own files only: ``config.json`` (the algorithm, env, config, run settings, preset, what the
caller set, versions, CPU, commit) and ``result.json`` (the held-out evaluation and, where the env has an oracle, the
random and oracle returns on the same episodes), and shows ``learning_curve.png``. The page: the held-out result
against random and oracle, the learning curve, the fields of the config and run settings that differ from their
defaults (who set them, what they mean), the full config folded away, the command that replays the run, and the
versions and machine.

>>> write_report("runs/no-such-run")
Traceback (most recent call last):
...
ValueError: run folder runs/no-such-run does not exist; give the folder marl_trl.train wrote (its log_dir, by default \
runs/<algorithm>-<env>-<time>-seed<s>/).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from ..algorithms import get_spec
from ..config import field_docs
from .runfolder import CONFIG_FILE, RESULT_FILE, plain, read_run_config, write_text_atomic
from .settings import RunConfig

__all__ = ["CURVE_FILE", "REPORT_FILE", "report_markdown", "write_report"]

REPORT_FILE = "report.md"
#: the learning curve ``train`` draws into the run folder
CURVE_FILE = "learning_curve.png"


def write_report(run_dir: str | os.PathLike) -> Path:
    """Write ``report.md`` into the run folder ``run_dir`` from its ``config.json`` and ``result.json``; returns its
    path. A folder that is not a finished run's (one of the two files missing) is a ``ValueError``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(f"run folder {run_dir} does not exist; give the folder marl_trl.train wrote (its log_dir, "
                         f"by default runs/<algorithm>-<env>-<time>-seed<s>/).")
    missing = [f for f in (CONFIG_FILE, RESULT_FILE) if not (run_dir / f).is_file()]
    if missing:
        raise ValueError(f"{run_dir} is not a finished run folder: it lacks {' and '.join(missing)} (marl_trl.train "
                         f"writes {CONFIG_FILE} when a run starts and {RESULT_FILE} when it ends; a run stopped "
                         f"before its end has no {RESULT_FILE}: resume it with marl-trl train --resume).")
    config = read_run_config(run_dir)
    try:
        result = json.loads((run_dir / RESULT_FILE).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{run_dir / RESULT_FILE} is not valid JSON ({exc}).") from None
    if not isinstance(result, dict) or "heldout" not in result:
        raise ValueError(f"{run_dir / RESULT_FILE} is not a marl-trl result (no 'heldout' entry).")
    return write_text_atomic(run_dir / REPORT_FILE, report_markdown(config, result, run_dir))


def report_markdown(config: dict, result: dict, run_dir: Path) -> str:
    """The page of a run: ``config`` and ``result`` as read from its ``config.json`` and ``result.json``."""
    algorithm, env, kwargs = config["algorithm"], config["env"], config.get("env_kwargs") or {}
    title = f"# {algorithm} on {env}" + "".join(f", {k}={v!r}" for k, v in kwargs.items())
    wall = result.get("wall_time")
    facts = [f"seed {config['run'].get('seed', result.get('seed'))}",
             f"{_count(result.get('frames'))} frames" + (f" in {wall:.1f} s" if isinstance(wall, (int, float)) else ""),
             f"preset `{config['preset']}`" if config.get("preset") else "no preset"]
    if config.get("resumed_from"):
        facts.append(f"resumed from `{config['resumed_from']}`")
    lines = [title, "", f"Run folder `{run_dir.name}`: " + ", ".join(facts) + ".", ""]
    lines += _heldout(algorithm, result)
    curve = (f"![learning curve]({CURVE_FILE})" if (run_dir / CURVE_FILE).is_file()
             else f"(no {CURVE_FILE} in this folder)")
    lines += ["## Learning curve", "", curve, ""]
    lines += _config(config)
    lines += ["## Replay", "", "The same algorithm, config, env and settings (the same history on the same kind of "
              "CPU):", "", "```", f"marl-trl train --config {run_dir / CONFIG_FILE}", "```", ""]
    lines += _machine(config)
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------ sections
def _count(value) -> str:
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else "?"


def _number(value, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if isinstance(value, (int, float)) and not isinstance(value, bool) else "–"


def _heldout(algorithm: str, result: dict) -> list[str]:
    held = result["heldout"]
    how = held.get("exploration", "deterministic")
    rows = [f"| **{algorithm}** ({'greedy' if how == 'deterministic' else how}) | {_number(held.get('mean'))} | "
            f"{_number(held.get('std'))} |"]
    rows += [f"| {kind} | {_number(held[kind])} | |" for kind in ("random", "oracle") if kind in held]
    out = ["## Held-out result", "", "| policy | mean return | std |", "|---|---:|---:|", *rows, ""]
    where = f"{_count(held.get('episodes'))} episodes on seed {held.get('seed', '?')}, never seen in training"
    score = held.get("normalized_score", result.get("normalized_score"))
    if score is not None:
        out.append(f"Normalized score **{score:.3f}** (0 = random, 1 = oracle, paired on the same episodes); {where}.")
    else:
        out.append(f"{where.capitalize()}; this env has no oracle, so no normalized score.")
    if result.get("selected_frames") is not None:
        out.append(f"The policy is that of the best periodic evaluation, at {_count(result['selected_frames'])} "
                   f"frames (keep_best).")
    if held.get("exploration_note"):
        out.append(f"Note: {held['exploration_note']}.")
    return [*out, ""]


def _value(value) -> str:
    return f"`{value!r}`".replace("|", "\\|")


def _doc(text: str) -> str:
    return text.replace("|", "\\|")


def _config(config: dict) -> list[str]:
    """What differs from the defaults (and who set it), then every field, folded away."""
    stored, run = config.get("config") or {}, config.get("run") or {}
    caller, preset = config.get("overrides") or {}, config.get("preset_fields") or {}
    try:
        spec = get_spec(config["algorithm"])
        cls_name, description = spec.config_cls.__name__, spec.description
        defaults = {f.name: plain(getattr(spec.config_cls(), f.name)) for f in dataclasses.fields(spec.config_cls)}
        docs = field_docs(spec.config_cls)
    except (ValueError, TypeError):  # an algorithm this marl-trl no longer has: no defaults to compare with
        cls_name, description, defaults, docs = "config", "not a registered algorithm here", {}, {}
    run_defaults = {f.name: plain(getattr(RunConfig(), f.name)) for f in dataclasses.fields(RunConfig)}
    run_docs = field_docs(RunConfig)

    def who(name: str) -> str:
        return "you" if name in caller else f"preset `{config['preset']}`" if name in preset else ""

    changed = [f"| {k} | {_value(v)} | {_value(defaults[k])} | {who(k)} | {_doc(docs.get(k, ''))} |"
               for k, v in stored.items() if k in defaults and v != defaults[k]]
    changed_run = [f"| {k} | {_value(v)} | {_value(run_defaults[k])} | {_doc(run_docs.get(k, ''))} |"
                   for k, v in run.items() if k in run_defaults and v != run_defaults[k]]
    out = ["## Config", "", f"`{config['algorithm']}` ({description}), {cls_name}.", ""]
    head = "| field | value | default | set by | meaning |\n|---|---|---|---|---|"
    out += [f"{cls_name} fields that differ from the defaults:", "", head, *changed, ""] if changed else \
        [f"Every {cls_name} field has its default value.", ""]
    if changed_run:
        out += ["Run settings that differ from RunConfig's defaults (a default of `None` means the preset's value, "
                "else the generic one; the value is what the run resolved it to):", "",
                "| setting | value | default | meaning |", "|---|---|---|---|", *changed_run, ""]
    full = [f"| {k} | {_value(v)} |" for k, v in stored.items()]
    full_run = [f"| {k} | {_value(v)} |" for k, v in run.items()]
    out += ["<details><summary>The full config and run settings</summary>", "",
            "| field | value |", "|---|---|", *full, "", "| setting | value |", "|---|---|", *full_run, "",
            "</details>", ""]
    return out


def _machine(config: dict) -> list[str]:
    versions = config.get("versions") or {}
    out = ["## Versions and machine", "", "| package | version |", "|---|---|",
           *[f"| {k} | {v if v is not None else '–'} |" for k, v in versions.items()], ""]
    cpu = config.get("cpu", "–") + (f" ({config['cpu_capability']})" if config.get("cpu_capability") else "")
    out.append(f"CPU {cpu}, {config.get('cores', '?')} cores, {config.get('torch_threads', '?')} torch threads; "
               f"commit `{config.get('commit') or 'unknown'}`; started {config.get('date', '–')}.")
    return [*out, ""]
