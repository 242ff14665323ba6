"""``marl_trl.describe``: an algorithm's config fields — type, default, the value the preset of (algorithm, env,
env_kwargs) sets, and one line of meaning (``marl-trl config ALGORITHM [--env ENV]`` prints the same).

>>> rows = config_table("qmix", env="navigation")
>>> row = next(r for r in rows if r["field"] == "gamma")
>>> row["default"], row["preset"], row["doc"]
(0.97, 0.8, 'discount of the TD target')
"""

from __future__ import annotations

import dataclasses
import json

from ..config import field_docs
from .registry import get_spec, resolve_preset

__all__ = ["config_table", "describe"]

def config_table(name: str, env: str | None = None, env_kwargs: dict | None = None) -> list[dict]:
    """One row per config field of algorithm ``name``: ``field``, ``type``, ``default``, ``preset`` (the value the
    preset of (``name``, ``env``, ``env_kwargs``) sets, else ``None``) and ``doc``."""
    spec = get_spec(name)
    preset = resolve_preset(spec.name, env, env_kwargs) if env is not None else None
    fields = [f.name for f in dataclasses.fields(spec.config_cls)]
    set_by_preset = preset.config_overrides(fields) if preset is not None else {}
    docs = field_docs(spec.config_cls)
    defaults = spec.config_cls()
    return [{"field": f.name, "type": str(f.type), "default": getattr(defaults, f.name),
             "preset": set_by_preset.get(f.name), "doc": docs.get(f.name, "")}
            for f in dataclasses.fields(spec.config_cls)]


def describe(name: str, env: str | None = None, env_kwargs: dict | None = None, *, as_json: bool = False) -> str:
    """The fields of algorithm ``name``'s config as text (or JSON): what ``marl_trl.train(name, env=env, ...)``
    trains with, and what each field means.

    >>> print(describe("vdn").splitlines()[0])
    vdn: VDNConfig (value decomposition networks (QMixerLoss + VDNMixer)); no env given: generic defaults
    """
    spec = get_spec(name)
    rows = config_table(spec.name, env, env_kwargs)
    preset = resolve_preset(spec.name, env, env_kwargs) if env is not None else None
    if as_json:
        return json.dumps({"algorithm": spec.name, "config": spec.config_cls.__name__,
                           "preset": preset.name if preset is not None else None, "fields": rows},
                          indent=2, default=list)
    where = (f"preset {preset.name} on {env}" if preset is not None else
             f"no preset for {env}{' ' + str(env_kwargs) if env_kwargs else ''}: generic defaults" if env is not None
             else "no env given: generic defaults")
    lines = [f"{spec.name}: {spec.config_cls.__name__} ({spec.description}); {where}"]
    width = max(len(r["field"]) for r in rows)
    for r in rows:
        value = f"{r['default']!r}" + (f" -> preset {r['preset']!r}" if r["preset"] is not None else "")
        lines.append(f"  {r['field']:<{width}}  {r['type']:<22} {value}")
        if r["doc"]:
            lines.append(f"  {'':<{width}}  {r['doc']}")
    return "\n".join(lines)

