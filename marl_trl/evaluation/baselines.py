"""Scripted baselines (random and a centralised oracle) and the normalized score every result is reported in.

``normalized score = (R − R_random) / (R_oracle − R_random)``: 0 is the random policy, 1 the oracle, where ``R`` is
the mean episode return of the team (per-agent mean reward summed over the episode; see
:mod:`marl_trl.evaluation.episodes`).

The oracle (navigation and simple_spread) is centralised: each step it assigns agents to landmarks by the Hungarian
algorithm (minimum total distance; exact enumeration of assignments for small teams, ``scipy`` beyond) and moves
each agent towards its landmark with the best available action:

- navigation: the action whose move lands closest to the landmark (continuous: the clipped displacement);
- simple_spread: the action whose predicted *resting* point (after the step and free coasting under damping) is
  closest to the landmark, so it brakes instead of overshooting (continuous: the force that puts the resting point
  on the landmark, clipped). It ignores collisions, so it is a strong reference, not the optimum.

>>> import marl_trl
>>> env = marl_trl.make_env("navigation", num_envs=8, seed=0)
>>> td = env.rollout(25, make_policy("oracle", env))
>>> td["next", "agents", "reward"].shape
torch.Size([8, 25, 3, 1])
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase

import envs as _envs
from envs.core.mpe import DAMPING, DT
from envs.core.mpe import DEFAULT_SENSITIVITY as SENSITIVITY
from envs.core.mpe import DISCRETE_MOVES as MPE_MOVES
from envs.core.navigation import MOVES as NAV_MOVES

from ..nn import RandomActions
from .episodes import episode_returns, normalized

__all__ = ["ORACLE_ENVS", "baseline_returns", "make_policy", "normalized_score"]

#: envs with an oracle.
ORACLE_ENVS = ("navigation", "simple_spread")


def assign(agent_pos: np.ndarray, landmark_pos: np.ndarray) -> np.ndarray:
    """``[B, n]`` landmark index for each agent minimising the total distance.

    ``agent_pos [B, n, 2]``, ``landmark_pos [B, m, 2]``, ``m >= n``.

    >>> assign(np.array([[[0.0, 0.0], [1.0, 0.0]]]), np.array([[[1.1, 0.0], [0.1, 0.0]]])).tolist()
    [[1, 0]]
    """
    dist = np.sqrt(((agent_pos[:, :, None, :] - landmark_pos[:, None, :, :]) ** 2).sum(-1))  # [B, n, m]
    B, n, m = dist.shape
    if n > m:
        raise ValueError(f"the oracle needs at least as many landmarks as agents, got {n} agents and {m} landmarks.")
    if n <= 6:  # exact: enumerate every assignment at once
        perms = np.array(list(itertools.permutations(range(m), n)))  # [P, n]
        cost = dist[:, np.arange(n)[None, :], perms].sum(-1)  # [B, P]
        return perms[cost.argmin(-1)]
    from scipy.optimize import linear_sum_assignment

    return np.stack([linear_sum_assignment(d)[1] for d in dist])


class _NavigationOracle(nn.Module):
    def __init__(self, core) -> None:
        super().__init__()
        self.n, self.m = core.n_agents, core.n_landmarks
        self.world, self.speed, self.continuous = core.world_size, core.max_speed, core.continuous_actions

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        s = state.detach().cpu().numpy().astype(np.float64)
        lead = s.shape[:-1]
        s = s.reshape(-1, s.shape[-1])
        pos = s[:, : 2 * self.n].reshape(-1, self.n, 2)
        lm = s[:, 2 * self.n:].reshape(-1, self.m, 2)
        target = np.take_along_axis(lm, assign(pos, lm)[..., None], axis=1)  # [B, n, 2]
        if self.continuous:
            act = np.clip(target - pos, -self.speed, self.speed).astype(np.float32)
            return torch.from_numpy(act.reshape(*lead, self.n, 2))
        nxt = np.clip(pos[:, :, None, :] + NAV_MOVES * self.speed, -self.world, self.world)  # [B, n, 5, 2]
        act = ((nxt - target[:, :, None, :]) ** 2).sum(-1).argmin(-1)
        return torch.from_numpy(act.reshape(*lead, self.n))


class _NavigationConvention(_NavigationOracle):
    """Decentralised "agent i goes to landmark i": reads only each agent's own observation (no assignment)."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        o = observation.detach().cpu().numpy().astype(np.float64)  # [*B, n, obs_dim]
        lead = o.shape[:-2]
        o = o.reshape(-1, self.n, o.shape[-1])
        pos = o[:, :, :2]
        rel = o[:, :, 2: 2 + 2 * self.m].reshape(-1, self.n, self.m, 2)
        own = rel[:, np.arange(self.n), np.arange(self.n) % self.m]  # landmark i relative to agent i
        if self.continuous:
            return torch.from_numpy(np.clip(own, -self.speed, self.speed).astype(np.float32).reshape(*lead, self.n, 2))
        nxt = np.clip(pos[:, :, None, :] + NAV_MOVES * self.speed, -self.world, self.world) - pos[:, :, None, :]
        act = ((nxt - own[:, :, None, :]) ** 2).sum(-1).argmin(-1)
        return torch.from_numpy(act.reshape(*lead, self.n))


class _SpreadOracle(nn.Module):
    def __init__(self, core) -> None:
        super().__init__()
        self.n, self.continuous = core.N, core.continuous_actions
        self.obs_dim = core.groups["agents"].obs_dim
        # resting point = p + v·dt + v'·dt·Σ_k (1−damping)^k, with v' the velocity after this step's force
        self.coast = DT / DAMPING

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        s = state.detach().cpu().numpy().astype(np.float64)
        lead = s.shape[:-1]
        obs = s.reshape(-1, self.n, self.obs_dim)  # global state = every agent's observation
        vel, pos = obs[:, :, 0:2], obs[:, :, 2:4]
        lm = obs[:, 0, 4: 4 + 2 * self.n].reshape(-1, self.n, 2) + pos[:, :1, :]  # landmark absolute positions
        target = np.take_along_axis(lm, assign(pos, lm)[..., None], axis=1)
        drift = pos + vel * DT + vel * (1 - DAMPING) * self.coast  # resting point with no force
        if self.continuous:
            u = np.clip((target - drift) / (SENSITIVITY * DT * self.coast), -1.0, 1.0)  # [B, n, 2]
            act = np.zeros(u.shape[:-1] + (5,))
            act[..., 1], act[..., 2] = np.maximum(-u[..., 0], 0), np.maximum(u[..., 0], 0)
            act[..., 3], act[..., 4] = np.maximum(-u[..., 1], 0), np.maximum(u[..., 1], 0)
            return torch.from_numpy(act.astype(np.float32).reshape(*lead, self.n, 5))
        rest = drift[:, :, None, :] + MPE_MOVES * SENSITIVITY * DT * self.coast  # [B, n, 5, 2]
        act = ((rest - target[:, :, None, :]) ** 2).sum(-1).argmin(-1)
        return torch.from_numpy(act.reshape(*lead, self.n))


def _core(env: EnvBase):
    core = getattr(env, "core", None)
    if core is None:
        base = getattr(env, "base_env", None)
        core = getattr(base, "core", None)
    return core


def make_policy(kind: str, env: EnvBase, seed: int | None = 0) -> TensorDictModule:
    """A scripted TorchRL policy for ``env``: ``"random"`` (any env), ``"oracle"`` (navigation, simple_spread), or
    ``"convention"`` (navigation: the decentralised rule "agent i goes to landmark i", from local observations).

    The random policy reads each group's observation (for the batch shape) and writes ``(group, "action")``;
    the oracle reads the root ``"state"`` and writes ``("agents", "action")``.
    """
    if kind == "random":  # one generator, drawn group by group in the env's order
        gen = torch.Generator().manual_seed(0 if seed is None else seed)
        modules = [TensorDictModule(RandomActions(env.full_action_spec_unbatched[key], gen),
                                    in_keys=[(key[0], "observation")], out_keys=[key]) for key in env.action_keys]
        return modules[0] if len(modules) == 1 else TensorDictSequential(*modules)
    if kind == "oracle":
        core = _core(env)
        name = getattr(core, "name", None)
        if name not in ORACLE_ENVS:
            raise ValueError(f"the oracle exists for {list(ORACLE_ENVS)} (our own envs), "
                             f"got {name or type(env).__name__}.")
        module = _NavigationOracle(core) if name == "navigation" else _SpreadOracle(core)
        return TensorDictModule(module, in_keys=["state"], out_keys=[("agents", "action")])
    if kind == "convention":
        core = _core(env)
        if getattr(core, "name", None) != "navigation":
            raise ValueError("the 'convention' baseline (agent i goes to landmark i) exists for navigation only.")
        return TensorDictModule(_NavigationConvention(core), in_keys=[("agents", "observation")],
                                out_keys=[("agents", "action")])
    raise ValueError(f"unknown baseline kind {kind!r}; valid kinds are ['convention', 'oracle', 'random'].")


@functools.lru_cache(maxsize=64)
def _baseline_returns(env_name: str, episodes: int, seed: int, kwargs: tuple) -> dict[str, float]:
    out = {}
    for kind in ("random", "oracle"):
        env = _envs.make_env(env_name, num_envs=episodes, seed=seed, **dict(kwargs))
        r = episode_returns(env, make_policy(kind, env, seed=seed), episodes, seed=seed, one_per_row=True)["agents"]
        out[kind], out[f"{kind}_std"] = float(r.mean()), float(r.std(unbiased=False))
    return out


def baseline_returns(env_name: str, episodes: int = 1000, seed: int = 0, **env_kwargs) -> dict[str, float]:
    """Mean (and std) episode return of the random and oracle policies on ``env_name`` (cached per arguments).

    The episodes are the first episode of every row of ``make_env(env_name, num_envs=episodes, seed=seed,
    **env_kwargs)``: exactly the episodes a policy faces in :func:`marl_trl.evaluation.heldout_evaluation` (and in
    ``marl_trl.evaluate`` of a registered env name) with the same ``episodes`` and ``seed``, so a normalized score
    computed from them is a paired comparison.

    >>> r = baseline_returns("navigation", episodes=200)
    >>> r["oracle"] > r["random"]
    True
    """
    if env_name not in ORACLE_ENVS:
        raise ValueError(f"baselines exist for {list(ORACLE_ENVS)}, got {env_name!r}.")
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
