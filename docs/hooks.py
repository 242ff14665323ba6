"""mkdocs hook: the pages that are generated from the code, so they cannot drift from it.

- ``<!-- algorithm: NAME -->``: the algorithm's page — its module docstring, how to train it, its presets, its config
  fields (type, default, meaning: ``marl_trl.algorithms.describe.config_table``) and the loss terms it logs.
- ``<!-- env: NAME -->``: the env's card (its core's module docstring) and its arguments.
- ``<!-- algorithm-list -->`` / ``<!-- env-list -->``: links to every algorithm / env page.
"""

from __future__ import annotations

import importlib
import inspect
import re

MARKER = re.compile(r"<!--\s*(algorithm|env|algorithm-list|env-list)(?::\s*([\w-]+))?\s*-->")


def rst_to_markdown(text: str) -> str:
    """Our docstrings' reST-flavoured markup as Markdown: ``code`` literals, :role:`~a.b.c` references, ``>>>``
    examples in fenced blocks, ``Args:``-style headings as bold."""
    text = re.sub(r":(?:class|func|mod|meth|attr|data):`~?([\w.]+)`", lambda m: f"`{m.group(1).split('.')[-1]}`"
                  if m.group(0).split("`")[1].startswith("~") else f"`{m.group(1)}`", text)
    text = re.sub(r"``([^`]+)``", r"`\1`", text)
    out, in_example = [], False
    for line in text.splitlines():
        is_example = line.startswith((">>>", "...")) or (in_example and line.strip() and not line.startswith(" "))
        if line.startswith(">>>") and not in_example:
            out.append("```pycon")
            in_example = True
        elif in_example and not line.strip():
            out.append("```")
            in_example = False
        elif in_example and not is_example:
            out.append("```")
            in_example = False
        if re.fullmatch(r"[A-Z][\w ]+:", line.strip()) and not in_example:
            line = f"**{line.strip()[:-1]}**"
        out.append(line)
    if in_example:
        out.append("```")
    return "\n".join(out)


def algorithm_page(name: str) -> str:
    from marl_trl.envs import make_env

    from marl_trl.algorithms import build, get_spec, list_algorithms
    from marl_trl.algorithms.describe import config_table
    from marl_trl.presets import list_presets

    if name not in list_algorithms():
        raise ValueError(f"docs: unknown algorithm {name!r} in an algorithm marker")
    spec = get_spec(name)
    module = importlib.import_module(spec.builder.__module__)
    env = make_env("navigation", num_envs=2, seed=0, **({"continuous_actions": True} if "discrete" not in
                                                        spec.action_spaces else {}))
    parts = build(name, env, hidden_sizes=(8,))
    presets = list_presets(name)
    rows = "\n".join(f"| `{r['field']}` | `{r['type']}` | `{r['default']!r}` | {r['doc']} |"
                     for r in config_table(name))
    preset_rows = "\n".join(f"| `{p['name']}` | `{p['env']}` | `{p['env_kwargs'] or {}}` | "
                            f"`{p['result'].get('command', '')}` |" for p in presets) or "| — | | | |"
    return f"""# `{name}`

{spec.description}. Actions: {", ".join(sorted(spec.action_spaces))}; {"several groups" if spec.multi_group else
"one group"}; {"on-policy" if spec.on_policy else "off-policy (replay)"}. Code: `{spec.builder.__module__}`.

{rst_to_markdown(inspect.cleandoc(module.__doc__ or ""))}

## Usage

```python
import marl_trl

result = marl_trl.train("{name}", env="navigation")          # the shipped preset where one exists
print(marl_trl.describe("{name}", env="navigation"))          # what that run uses, field by field
```

```bash
marl-trl train {name} --env navigation --set lr=1e-3
```

## Shipped presets

What `train("{name}", env=...)` runs by default on these (algorithm, env, env arguments); their measured figures are
on the [results page](../results/index.md).

| preset | env | env arguments | measured by |
|---|---|---|---|
{preset_rows}

## Config fields

`{spec.config_cls.__name__}` (`marl_trl.default_config("{name}")`):

| field | type | default | meaning |
|---|---|---|---|
{rows}

## Logged metrics

Every iteration logs `loss/<term>` for the loss terms {", ".join(f"`{k}`" for k in parts.loss_keys)} (their sum is
what the optimiser minimises), `train/episode_return`, `eval/episode_return` (and `eval/normalized_score` where the
env has an oracle), `perf/fps`, and for the exploring algorithms `train/epsilon`.
"""


def env_page(name: str) -> str:
    from marl_trl.envs import core_class, list_envs

    if name not in list_envs():
        raise ValueError(f"docs: unknown env {name!r} in an env marker")
    cls = core_class(name)
    module = importlib.import_module(cls.__module__)
    params = [p for p in inspect.signature(cls.__init__).parameters.values() if p.name != "self"]
    rows = "\n".join(f"| `{p.name}` | `{p.default!r}` |" for p in params if p.default is not inspect.Parameter.empty)
    return f"""# `{name}`

{rst_to_markdown(inspect.cleandoc(module.__doc__ or ""))}

## Arguments

`marl_trl.make_env("{name}", num_envs=..., seed=..., **kwargs)` (TorchRL `EnvBase`),
`marl_trl.envs.make_core("{name}", ...)` (the numpy core), `marl_trl.envs.parallel_env("{name}", ...)` (PettingZoo).

| argument | default |
|---|---|
{rows}
"""


def _list(kind: str) -> str:
    from marl_trl.envs import list_envs

    from marl_trl.algorithms import get_spec, list_algorithms

    if kind == "algorithm-list":
        return "\n".join(f"- [`{n}`]({n}.md) — {get_spec(n).description}" for n in list_algorithms())
    return "\n".join(f"- [`{n}`]({n}.md)" for n in list_envs())


def on_page_markdown(markdown: str, page=None, config=None, files=None) -> str:
    def expand(match: re.Match) -> str:
        kind, name = match.group(1), match.group(2)
        if kind == "algorithm":
            return algorithm_page(name)
        if kind == "env":
            return env_page(name)
        return _list(kind)

    return MARKER.sub(expand, markdown)
