"""Scripted baselines (random and a centralised oracle) and the normalized score every result is reported in.

``normalized score = (R − R_random) / (R_oracle − R_random)``: 0 is the random policy, 1 the oracle, where ``R`` is
the mean episode return of the team (per-agent mean reward summed over the episode; see
:mod:`marl_trl.evaluation.episodes`).

The oracle (navigation and simple_spread) is centralised: each step it assigns agents to landmarks by the Hungarian
algorithm (minimum total distance) and moves each agent towards its landmark with the best available action; the
"convention" (navigation) is the decentralised rule "agent i goes to landmark i"; the "planner" (Level-Based
Foraging) sends the nearest team whose levels suffice to each food and loads when all are beside it (a reference
for learners, reported beside their scores; not the normalized score's oracle, as LBF figures are team returns).
Their numpy logic lives beside each env's core (:func:`envs.core.navigation.oracle_actions`,
:func:`envs.core.navigation.convention_actions`, :func:`envs.core.simple_spread.oracle_actions`,
:func:`envs.core.lbf.planner_actions`, which document the rules); this module wraps them as TorchRL policies.

>>> import marl_trl
>>> env = marl_trl.make_env("navigation", num_envs=8, seed=0)
>>> td = env.rollout(25, make_policy("oracle", env))
>>> td["next", "agents", "reward"].shape
torch.Size([8, 25, 3, 1])
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase

from .. import envs as _envs
from ..environments import action_mask_key
from ..envs.core import lbf as _lbf
from ..envs.core import navigation as _navigation
from ..envs.core import simple_spread as _spread
from ..nn import RandomActions
from .episodes import episode_returns, normalized, win_rate

__all__ = ["ORACLE_ENVS", "baseline_returns", "make_policy", "normalized_score"]

#: envs with an oracle.
ORACLE_ENVS = ("navigation", "simple_spread")


class _NumpyPolicy(nn.Module):
    """Calls the numpy function ``fn(x, **kwargs)`` of an env core on the tensor ``x`` (read on the CPU)."""

    def __init__(self, fn, **kwargs) -> None:
        super().__init__()
        self.fn, self.kwargs = fn, kwargs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.fn(x.detach().cpu().numpy(), **self.kwargs))


def _oracle(core) -> _NumpyPolicy:
    if core.name == "navigation":
        return _NumpyPolicy(_navigation.oracle_actions, n_agents=core.n_agents, n_landmarks=core.n_landmarks,
                            world_size=core.world_size, max_speed=core.max_speed,
                            continuous_actions=core.continuous_actions)
    return _NumpyPolicy(_spread.oracle_actions, n_agents=core.N, continuous_actions=core.continuous_actions)


def _convention(core) -> _NumpyPolicy:
    return _NumpyPolicy(_navigation.convention_actions, n_landmarks=core.n_landmarks, world_size=core.world_size,
                        max_speed=core.max_speed, continuous_actions=core.continuous_actions)


def _core(env: EnvBase):
    core = getattr(env, "core", None)
    if core is None:
        base = getattr(env, "base_env", None)
        core = getattr(base, "core", None)
    return core


def make_policy(kind: str, env: EnvBase, seed: int | None = 0) -> TensorDictModule:
    """A scripted TorchRL policy for ``env``: ``"random"`` (any env), ``"oracle"`` (navigation, simple_spread),
    ``"convention"`` (navigation: the decentralised rule "agent i goes to landmark i", from local observations), or
    ``"planner"`` (Level-Based Foraging: the centralised scripted team of :func:`envs.core.lbf.planner_actions`, from
    the root ``"state"``; its random side steps draw from a generator seeded ``seed``).

    The random policy reads each group's observation (for the batch shape) and, where the env has one, its action
    mask (it draws among the available actions), and writes ``(group, "action")``;
    the oracle and the planner read the root ``"state"`` and write ``("agents", "action")``.
    """
    if kind == "random":  # one generator, drawn group by group in the env's order
        gen = torch.Generator().manual_seed(0 if seed is None else seed)
        modules = [TensorDictModule(RandomActions(env.full_action_spec_unbatched[key], gen),
                                    in_keys=[(key[0], "observation"), *filter(None, [action_mask_key(env, key[0])])],
                                    out_keys=[key]) for key in env.action_keys]
        return modules[0] if len(modules) == 1 else TensorDictSequential(*modules)
    if kind == "oracle":
        core = _core(env)
        name = getattr(core, "name", None)
        if name not in ORACLE_ENVS:
            raise ValueError(f"the oracle exists for {list(ORACLE_ENVS)} (our own envs), "
                             f"got {name or type(env).__name__}.")
        return TensorDictModule(_oracle(core), in_keys=["state"], out_keys=[("agents", "action")])
    if kind == "planner":
        core = _core(env)
        if getattr(core, "name", None) != "lbf":
            got = getattr(core, "name", None) or type(env).__name__
            raise ValueError(f"the 'planner' baseline (a centralised scripted team) exists for Level-Based Foraging "
                             f"('lbf' and lbforaging's task ids) only, got {got}.")
        fn = _NumpyPolicy(_lbf.planner_actions, players=core.players, max_num_food=core.max_num_food,
                          field_size=core.field_size, rng=np.random.default_rng(0 if seed is None else seed))
        return TensorDictModule(fn, in_keys=["state"], out_keys=[("agents", "action")])
    if kind == "convention":
        core = _core(env)
        if getattr(core, "name", None) != "navigation":
            raise ValueError("the 'convention' baseline (agent i goes to landmark i) exists for navigation only.")
        return TensorDictModule(_convention(core), in_keys=[("agents", "observation")],
                                out_keys=[("agents", "action")])
    raise ValueError(f"unknown baseline kind {kind!r}; valid kinds are ['convention', 'oracle', 'planner', 'random'].")


@functools.lru_cache(maxsize=64)
def _baseline_returns(env_name: str, episodes: int, seed: int, kwargs: tuple) -> dict[str, float]:
    out = {}
    for kind in ("random", "oracle") if env_name in ORACLE_ENVS else ("random",):
        env = _envs.make_env(env_name, num_envs=episodes, seed=seed, **dict(kwargs))
        returns = episode_returns(env, make_policy(kind, env, seed=seed), episodes, seed=seed, one_per_row=True)
        r = returns["agents"]
        out[kind], out[f"{kind}_std"] = float(r.mean()), float(r.std(unbiased=False))
        wins = win_rate(env, returns)
        if wins is not None:
            out[f"{kind}_win_rate"] = wins
    return out


def baseline_returns(env_name: str, episodes: int = 1000, seed: int = 0, **env_kwargs) -> dict[str, float]:
    """Mean (and std) episode return of the random and (where one exists, :data:`ORACLE_ENVS`) oracle policies on
    the group ``"agents"`` of the registered env ``env_name`` (cached per arguments).

    The episodes are the first episode of every row of ``make_env(env_name, num_envs=episodes, seed=seed,
    **env_kwargs)``: exactly the episodes a policy faces in :func:`marl_trl.evaluation.heldout_evaluation` (and in
    ``marl_trl.evaluate`` of a registered env name) with the same ``episodes`` and ``seed``, so a normalized score
    computed from them is a paired comparison.

    >>> r = baseline_returns("navigation", episodes=200)
    >>> r["oracle"] > r["random"]
    True
    """
    if not _envs.is_env_name(env_name):
        raise ValueError(f"baselines exist for the registered envs {_envs.list_envs()} and task ids, got "
                         f"{env_name!r}.")
    return dict(_baseline_returns(env_name, episodes, seed, tuple(sorted(env_kwargs.items()))))


def normalized_score(env_name: str, episode_return: float, **env_kwargs) -> float | None:
    """``(R − R_random) / (R_oracle − R_random)`` with the baselines of ``env_name`` (1000 episodes, seed 0).

    Returns ``None`` for envs without an oracle. ``observe_agents`` does not change the dynamics, so it is ignored.

    >>> b = baseline_returns("navigation")
    >>> normalized_score("navigation", b["oracle"]), normalized_score("navigation", b["random"])
    (1.0, 0.0)
    """
    if env_name not in ORACLE_ENVS:
        return None
    env_kwargs.pop("observe_agents", None)
    b = baseline_returns(env_name, **env_kwargs)
    return normalized(episode_return, b["random"], b["oracle"])
