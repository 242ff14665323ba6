"""Transforms between our envs' multi-agent layout and what TorchRL's losses read.

:class:`TeamReward` turns a group's per-agent reward ``("next", g, "reward") [*B, n_agents, 1]`` into one team
reward ``("next", "reward") [*B, 1]``, the layout :class:`torchrl.objectives.multiagent.QMixerLoss` reads (it mixes
per-agent values into one team value, so its TD target needs one team reward). It works both appended to an env
(``TransformedEnv(env, TeamReward("agents"))``, the root reward then shows up in every rollout and in the reward
spec) and offline on collected data (``TeamReward("agents")(batch)``), which is how the value-decomposition
builders in :mod:`marl_trl.algorithms.qlearning` use it.

>>> from marl_trl import envs
>>> from torchrl.envs import TransformedEnv
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=2, seed=0), TeamReward("agents"))
>>> td = env.rollout(3)
>>> td["next", "reward"].shape, td["next", "agents", "reward"].shape
(torch.Size([2, 3, 1]), torch.Size([2, 3, 3, 1]))
>>> bool((td["next", "reward"] == td["next", "agents", "reward"].mean(-2)).all())
True
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.data.postprocs import MultiStep
from torchrl.envs.transforms import Transform

__all__ = ["GroupDoneFlags", "NStepReturns", "StandardiseRewards", "TeamReward"]

_REDUCTIONS = ("mean", "sum")


class TeamReward(Transform):
    """Team reward of one group: the mean (or sum) of its agents' rewards.

    Reads: ``(group, "reward")`` ``[*B, n_agents, 1]`` (under ``"next"`` in collected data).
    Writes: ``out_key`` (default ``"reward"``, at the root) ``[*B, 1]``.

    In an env (``TransformedEnv(env, TeamReward(g))``) it runs on every step and adds ``out_key`` to the reward spec.
    Called directly on a tensordict it works on ``tensordict["next"]`` when there is a ``"next"`` entry (collected
    transitions) and on the tensordict itself otherwise; it adds the entry in place and returns the tensordict.

    The mean keeps the team reward on the scale of one agent's reward; with our cooperative envs, where every agent
    carries the same team reward, the mean *is* that team reward.

    Args:
        group: the agent group whose rewards are reduced, e.g. ``"agents"``.
        reduction: ``"mean"`` (default) or ``"sum"`` over the agent dimension (``-2``).
        out_key: where the team reward goes; ``"reward"`` is what ``QMixerLoss`` reads by default.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("next", "agents", "reward"): torch.tensor([[[1.0], [3.0]]])}, batch_size=[1])
        >>> TeamReward("agents")(td)["next", "reward"]
        tensor([[2.]])
        >>> TeamReward("agents", reduction="sum", out_key="team_reward")(td)["next", "team_reward"]
        tensor([[4.]])
    """

    def __init__(self, group: str, *, reduction: Literal["mean", "sum"] = "mean", out_key: NestedKey = "reward"):
        if not isinstance(group, str) or not group:
            raise TypeError(f"group must be a non-empty group name (str), got {group!r}.")
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {list(_REDUCTIONS)}, got {reduction!r}.")
        super().__init__(in_keys=[(group, "reward")], out_keys=[out_key])
        self.group = group
        self.reduction = reduction

    def _apply_transform(self, reward: torch.Tensor) -> torch.Tensor:
        if reward.ndim < 2 or reward.shape[-1] != 1:
            raise ValueError(f"TeamReward expected ({self.group!r}, 'reward') with last 2 dimensions (n_agents, 1), "
                             f"got shape {tuple(reward.shape)}.")
        return reward.mean(-2) if self.reduction == "mean" else reward.sum(-2)  # [*B, 1]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get("next") if "next" in tensordict.keys() else tensordict
        self._call(target)
        return tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        in_spec = reward_spec[self.in_keys[0]]
        reward_spec[self.out_keys[0]] = Unbounded(shape=(*reward_spec.shape, 1), dtype=in_spec.dtype,
                                                  device=in_spec.device)
        return reward_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(group={self.group!r}, reduction={self.reduction!r}, "
                f"out_key={self.out_keys[0]!r})")


class GroupDoneFlags(Transform):
    """Per-group done flags from the root ones, for envs that only report the root (VMAS, LBForaging, ...).

    For each group ``g`` and each of ``"done"``, ``"terminated"``, ``"truncated"`` that the data has at the root
    (``[*B, 1]``) but not as ``(g, key)``, writes ``(g, key)`` as the root flag expanded to ``[*B, n_agents, 1]``, the
    shape of the group's reward, which per-agent losses (``DQNLoss``, ``DDPGLoss``) read. Like :class:`TeamReward`,
    called on collected data it works on ``"next"``.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({("next", "done"): torch.tensor([[True], [False]]),
    ...                  ("next", "agents", "reward"): torch.zeros(2, 3, 1)}, batch_size=[2])
    >>> GroupDoneFlags(["agents"])(td)["next", "agents", "done"].shape
    torch.Size([2, 3, 1])
    """

    KEYS = ("done", "terminated", "truncated")

    def __init__(self, groups) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.groups = list(groups)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        for g in self.groups:
            group_td = td.get(g)
            n = group_td.shape[-1] if group_td.batch_dims > td.batch_dims else group_td.get("reward").shape[-2]
            for key in self.KEYS:
                root = td.get(key, None)
                if root is not None and (g, key) not in td.keys(True):
                    td.set((g, key), root.unsqueeze(-2).expand(*root.shape[:-1], n, root.shape[-1]))
        return td

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get("next") if "next" in tensordict.keys() else tensordict
        self._call(target)
        return tensordict


class NStepReturns(Transform):
    """n-step TD data from a collected ``[*B, T]`` batch, with TorchRL's :class:`~torchrl.data.postprocs.MultiStep`.

    Each transition's ``("next", reward_key)`` becomes the discounted sum of up to ``n_steps`` rewards within its
    episode (and within the batch), its ``"next"`` entries those of the step it bootstraps from, and
    ``"steps_to_next_obs"`` how many steps that is: TorchRL's ``TD0`` estimator raises ``gamma`` to it, so the target
    is ``r_t + γ r_{t+1} + … + γ^k Q(s_{t+k})``. The ``"terminated"`` flags are shifted with ``"next"`` (a
    trajectory that terminates within the window does not bootstrap); only the root ``"done"`` stays, it splits the
    trajectories. ``MultiStep``'s bookkeeping (``"gamma"``, ``"nonterminal"``, ``("next", "original_reward")``) is
    dropped. ``n_steps=1`` returns the batch unchanged.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"next": {"reward": torch.ones(1, 4, 1), "done": torch.tensor([[0, 0, 1, 0]]).bool()[..., None],
    ...                           "terminated": torch.zeros(1, 4, 1, dtype=torch.bool), "obs": torch.arange(4.)[None]}},
    ...                 batch_size=[1, 4])
    >>> out = NStepReturns(3, gamma=0.5)(td)
    >>> out["next", "reward"].flatten().tolist(), out["steps_to_next_obs"].flatten().tolist()  # [1, 4, 1] each
    ([1.75, 1.5, 1.0, 1.0], [3, 2, 1, 1])
    >>> out["next", "obs"].flatten().tolist()  # the episode ends at t=2: steps 0-2 bootstrap from its last state
    [2.0, 2.0, 2.0, 3.0]
    """

    def __init__(self, n_steps: int, gamma: float, reward_key: NestedKey = "reward") -> None:
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
            raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}.")
        super().__init__()
        self.n_steps, self.gamma, self.reward_key = n_steps, float(gamma), reward_key
        self.multistep = MultiStep(gamma=float(gamma), n_steps=n_steps) if n_steps > 1 else None
        if self.multistep is not None:
            self.multistep.reward_keys = (reward_key,)
            self.multistep.done_keys = ("done",)  # every other flag moves with "next"

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.multistep is None:
            return tensordict
        out = self.multistep(tensordict)
        steps, reward = out.get("steps_to_next_obs"), out.get(("next", self.reward_key))
        # at the reward's shape (e.g. [*B, T, n_agents, 1] for per-agent rewards), as the TD estimators index it
        out.set("steps_to_next_obs", steps.reshape(*steps.shape, *[1] * (reward.ndim - steps.ndim)).expand_as(reward))
        return out.exclude("gamma", "nonterminal", ("next", "original_reward"))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_steps={self.n_steps}, gamma={self.gamma}, reward_key={self.reward_key!r})"


class StandardiseRewards(Transform):
    """Rewards of collected data standardised with running statistics (pymarl's ``standardise_rewards``).

    Every call first folds the batch's ``("next", reward_key)`` into a running mean and variance (Chan et al.'s
    parallel update, so the result does not depend on how the data was batched), then writes
    ``(r − mean) / sqrt(var + eps)``. The statistics are buffers (``state_dict`` saves them).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> t = StandardiseRewards()
    >>> out = t(TensorDict({("next", "reward"): torch.tensor([[1.0], [3.0]])}, batch_size=[2]))
    >>> out["next", "reward"].flatten().tolist(), t.mean.item(), t.var.item()
    ([-1.0, 1.0], 2.0, 1.0)
    """

    def __init__(self, reward_key: NestedKey = "reward", eps: float = 1e-8) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.reward_key, self.eps = reward_key, float(eps)
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("var", torch.ones((), dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = ("next", *((self.reward_key,) if isinstance(self.reward_key, str) else self.reward_key))
        r = tensordict.get(key)
        x = r.detach().double().flatten()
        n, m, v = float(x.numel()), x.mean(), x.var(unbiased=False)
        total = self.count + n
        delta = m - self.mean
        self.var.copy_((self.var * self.count + v * n + delta ** 2 * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)
        tensordict.set(key, ((r - self.mean) / (self.var + self.eps).sqrt()).to(r.dtype))
        return tensordict
