"""Recurrent agents in TorchRL's conventions: a keyed multi-agent GRU module, the env transforms it needs, and the
sequence chunks the replay buffer stores.

TorchRL has ``GRUModule``/``LSTMModule`` for one agent; its ``multiagent`` module has no recurrent network. This
module wraps :class:`marl_trl.nn.MultiAgentGRU` the way ``GRUModule`` wraps ``nn.GRU``:

- the hidden state lives under a nested key, ``(group, "rnn_hidden") [*B, n_agents, H]``, and the module writes the
  state after the step to ``("next", group, "rnn_hidden")``; a ``TensorDictPrimer`` (:meth:`make_tensordict_primer`)
  registers it in the env's specs, so collectors and ``env.rollout`` carry it from step to step and reset it to
  zeros wherever an episode starts, and an ``InitTracker`` marks those starts with ``"is_init"``;
- outside of recurrent mode (collection, evaluation) it takes one step per call; under
  ``torchrl.modules.set_recurrent_mode(True)``, which every TorchRL ``LossModule.forward`` sets, it unrolls the
  last batch dimension of the tensordict as time, from the stored state at the first step (replayed sequences
  start where collection was), restarting wherever ``"is_init"`` is set.

:func:`recurrent_env` appends both transforms to any env for a policy that holds such modules (a no-op for a
feed-forward policy). :class:`SequenceChunks` cuts a collected batch ``[*E, T]`` into sequences ``[N, L]`` for the
replay buffer and marks, for the TD targets' unroll over ``"next"``, the steps where a new episode began inside a
sequence.

>>> import torch
>>> from marl_trl import envs
>>> from tensordict.nn import TensorDictModule, TensorDictSequential
>>> from marl_trl.nn import MultiAgentGRU
>>> gru = MultiAgentGRUModule(MultiAgentGRU(2, 2, n_agents=2, hidden_size=8), group="agents",
...                           out_key=("agents", "action_value"))
>>> policy = TensorDictSequential(gru, TensorDictModule(lambda q: q.argmax(-1), [("agents", "action_value")],
...                                                     [("agents", "action")]))
>>> env = recurrent_env(envs.make_env("memory", num_envs=4, seed=0), policy)
>>> rollout = env.rollout(6, policy)
>>> hidden = rollout["agents", "rnn_hidden"]
>>> hidden.shape, bool(hidden[:, 0].eq(0).all())
(torch.Size([4, 6, 2, 8]), True)
>>> with set_recurrent_mode(True):  # the whole sequence in one call reproduces the step-by-step outputs
...     replay = gru(rollout.exclude(("agents", "action_value")))
>>> bool(torch.allclose(replay["agents", "action_value"], rollout["agents", "action_value"], atol=1e-6))
True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, TensorDictPrimer, TransformedEnv
from torchrl.envs.transforms import Compose, Transform
from torchrl.modules import set_recurrent_mode
from torchrl.modules.tensordict_module.rnn import recurrent_mode

from .agents import MultiAgentGRU

__all__ = ["HIDDEN_KEY", "IS_INIT_KEY", "MultiAgentGRUModule", "SequenceChunks", "recurrent_env",
           "recurrent_modules", "set_recurrent_mode"]

#: the hidden state's entry under each group: ``(group, HIDDEN_KEY)``
HIDDEN_KEY = "rnn_hidden"
#: InitTracker's entry: ``True`` at the first step of an episode
IS_INIT_KEY = "is_init"


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


class MultiAgentGRUModule(TensorDictModuleBase):
    """A :class:`~marl_trl.nn.MultiAgentGRU` read and written through tensordict keys.

    Reads ``in_key`` (default ``(group, "observation")``) ``[*B, n, d]``, ``"is_init"`` ``[*B, 1]`` and the hidden
    state ``(group, "rnn_hidden")`` ``[*B, n, H]``; writes ``out_key`` ``[*B, n, o]`` and the state after the step,
    ``("next", group, "rnn_hidden")`` (detached: a stored state is data, not part of the graph).

    One step per call, unless ``torchrl.modules.set_recurrent_mode(True)`` is active (every TorchRL loss sets it):
    then the tensordict's last batch dimension is time and the GRU unrolls over it from the stored state of the
    first step, restarting from the stored state wherever ``"is_init"`` is set (zeros, as the primer reset them).

    A step without the hidden state raises a ``ValueError``: a recurrent policy on an env that does not carry its
    state would silently act as a feed-forward one. :func:`recurrent_env` (or
    ``env.append_transform(module.make_tensordict_primer())`` with an ``InitTracker``) fixes it.
    """

    def __init__(self, net: MultiAgentGRU, group: str, out_key: NestedKey, in_key: NestedKey | None = None,
                 hidden_key: NestedKey | None = None, is_init_key: NestedKey = IS_INIT_KEY) -> None:
        super().__init__()
        self.module = net
        self.group = group
        self.in_key = in_key if in_key is not None else (group, "observation")
        self.hidden_key = _as_tuple(hidden_key if hidden_key is not None else (group, HIDDEN_KEY))
        self.is_init_key = is_init_key
        self.out_key = out_key
        self.in_keys = [self.in_key, self.is_init_key, self.hidden_key]
        self.out_keys = [self.out_key, ("next", *self.hidden_key)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.in_key)
        h = tensordict.get(self.hidden_key, None)
        is_init = tensordict.get(self.is_init_key, None)
        if h is None:
            raise ValueError(f"the recurrent module of group {self.group!r} found no hidden state "
                             f"{self.hidden_key} in the tensordict (keys {list(tensordict.keys(True, True))[:8]}...); "
                             f"the env must carry it: wrap it with marl_trl.recurrent_env(env, policy) (an "
                             f"InitTracker and the policy's TensorDictPrimer).")
        if recurrent_mode() and tensordict.ndim >= 1:
            restart = is_init[..., 0].bool() if is_init is not None else None  # [*B, T]
            out, h_next = self.module.unroll(x, h, restart)
        else:
            if is_init is not None:  # an episode starts: from zeros, whatever the entry holds
                h = torch.where(is_init[..., None].bool(), torch.zeros_like(h), h)
            out, h_next = self.module(x, h)
        tensordict.set(self.out_key, out)
        _set_next(tensordict, self.hidden_key, h_next.detach())
        return tensordict

    def make_tensordict_primer(self, reset_key: NestedKey | None = "_reset") -> TensorDictPrimer:
        """The ``TensorDictPrimer`` that registers ``(group, "rnn_hidden")`` (zeros at reset) in an env's specs."""
        net = self.module
        spec = Unbounded(shape=(net.n_agents, net.hidden_size))
        *path, leaf = self.hidden_key
        spec = Composite({leaf: spec}, shape=(net.n_agents,) if path else ())
        for i, k in enumerate(reversed(path)):  # the group's entry has the group's shape, [*B, n_agents]
            spec = Composite({k: spec}, shape=(net.n_agents,) if i < len(path) - 1 else ())
        return TensorDictPrimer(spec, expand_specs=True, reset_key=reset_key)


def _set_next(tensordict: TensorDictBase, key: tuple[str, ...], value: torch.Tensor) -> None:
    """``tensordict["next", *key] = value``, creating the ``"next"`` sub-tensordicts on the way with the batch size
    of their root counterparts (a group's ``[*B, n_agents]``), as the env's own ``"next"`` entries have them; a
    collector stacks both, so they must agree."""
    parent = tensordict
    for i, k in enumerate(("next", *key[:-1])):
        sub = parent.get(k, None)
        if sub is None:
            sub = tensordict.get(key[:i]).empty() if i else tensordict.empty()
            parent.set(k, sub)
        parent = sub
    parent.set(key[-1], value)


def recurrent_modules(policy) -> list[MultiAgentGRUModule]:
    """Every :class:`MultiAgentGRUModule` inside ``policy`` (empty for a feed-forward policy)."""
    if isinstance(policy, MultiAgentGRUModule):
        return [policy]
    modules = policy.modules() if hasattr(policy, "modules") else ()
    return [m for m in modules if isinstance(m, MultiAgentGRUModule)]


def recurrent_env(env: EnvBase, policy) -> EnvBase:
    """``env`` with what the recurrent modules of ``policy`` need appended: an ``InitTracker`` (unless ``"is_init"``
    is there already) and each module's primer (unless its hidden state is registered already). A feed-forward policy
    gets ``env`` back unchanged.

    >>> from marl_trl import envs
    >>> from marl_trl.nn import MultiAgentGRU
    >>> gru = MultiAgentGRUModule(MultiAgentGRU(2, 2, 2, hidden_size=4), "agents", ("agents", "action_value"))
    >>> env = recurrent_env(envs.make_env("memory", num_envs=3), gru)
    >>> env.reset()["agents", "rnn_hidden"].shape, recurrent_env(env, gru) is env
    (torch.Size([3, 2, 4]), True)
    """
    modules = recurrent_modules(policy)
    if not modules:
        return env
    observed = set(env.full_observation_spec.keys(True, True))
    transforms: list[Transform] = []
    resets = list(env.reset_keys)
    reset_key = "_reset" if "_reset" in resets or not resets else resets[0]
    if IS_INIT_KEY not in observed:
        transforms.append(InitTracker(init_key=IS_INIT_KEY))
    for m in modules:
        if m.hidden_key not in observed:
            transforms.append(m.make_tensordict_primer(reset_key=reset_key))
            observed.add(m.hidden_key)
    if not transforms:
        return env
    return TransformedEnv(env, Compose(*transforms))


class SequenceChunks:
    """Cut a collected batch ``[*E, T]`` (time last, as a ``Collector`` returns it) into sequences ``[N, seq_len]``
    for a replay buffer of sequences, and mark where the TD targets' unroll over ``"next"`` must restart.

    Consecutive windows of ``seq_len`` steps of every env row; when ``T`` is not a multiple of ``seq_len`` the last
    window ends at ``T`` (overlapping the one before). A window may start inside an episode, where it starts from the
    hidden state stored by collection, and may hold an episode start (``"is_init"``), where the unroll restarts from
    zeros. For the unroll over ``"next"`` (the TD targets), ``("next", "is_init")`` is set to the root's
    ``"is_init"``: at a step where a new episode began, the ``"next"`` observation is that episode's second one, whose
    state is the state after its first step — ``("next", group, "rnn_hidden")``, recomputed by the loss's online
    pass — not the state carried from the episode before.

    >>> from tensordict import TensorDict
    >>> td = TensorDict({"is_init": torch.zeros(2, 10, 1, dtype=torch.bool), "x": torch.arange(20.).reshape(2, 10)},
    ...                 batch_size=[2, 10])
    >>> chunks = SequenceChunks(4)(td)
    >>> x = chunks["x"]
    >>> chunks.shape, x[:3].tolist()
    (torch.Size([6, 4]), [[0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0], [4.0, 5.0, 6.0, 7.0]])
    """

    def __init__(self, seq_len: int) -> None:
        if isinstance(seq_len, bool) or not isinstance(seq_len, int) or seq_len < 1:
            raise ValueError(f"seq_len must be an int >= 1, got {seq_len!r}.")
        self.seq_len = seq_len

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.ndim == 0:
            raise ValueError("SequenceChunks needs a batch with a time dimension (the last batch dimension).")
        t, length = batch.shape[-1], self.seq_len
        if t < length:
            raise ValueError(f"a collected batch holds {t} steps per env, fewer than seq_len={length}: collect at "
                             f"least seq_len steps per env per batch (frames_per_batch >= num_envs * seq_len) or "
                             f"lower seq_len.")
        if IS_INIT_KEY in batch.keys():
            batch.set(("next", IS_INIT_KEY), batch.get(IS_INIT_KEY).clone())
        starts = list(range(0, t - length + 1, length))
        if starts[-1] + length < t:
            starts.append(t - length)
        flat = batch.reshape(-1, t)
        return torch.cat([flat[:, s:s + length] for s in starts], 0)
