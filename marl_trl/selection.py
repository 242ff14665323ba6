"""Policy selection by the periodic evaluations: ``marl_trl.train(..., keep_best=True)``.

Off-policy value learning can be at its best before the end of a run and then fall (a late collapse of QMIX on
simple_spread, after 0.95-0.98 on its periodic evaluations). With ``keep_best`` the trainer keeps a copy of the
policy's weights at the best periodic evaluation (the ``eval_seed`` episodes) and returns that policy, scored like any
other on the held-out episodes (``heldout_seed``), which the selection never saw: the eval episodes are the
validation set, the held-out ones the test set.

>>> import torch
>>> from tensordict.nn import TensorDictModule
>>> policy = TensorDictModule(torch.nn.Linear(2, 1), in_keys=["x"], out_keys=["y"])
>>> best = BestPolicy()
>>> best.offer(-3.0, 100, policy), best.offer(-5.0, 200, policy), best.frames
(True, False, 100)
>>> with torch.no_grad():
...     _ = policy.module.weight.fill_(7.0)
>>> best.restore(policy)
100
>>> bool((policy.module.weight == 7.0).any())
False
"""

from __future__ import annotations

import dataclasses
import math

import torch

from .environments import group_map

__all__ = ["BestPolicy", "selection_key"]


@dataclasses.dataclass
class BestPolicy:
    """The policy weights of the best periodic evaluation so far.

    Attributes:
        score: the best evaluation return offered (``-inf`` before the first).
        frames: the run's frames at that evaluation (``None`` before the first).
        weights: a CPU copy of the policy's ``state_dict`` at that evaluation.
    """

    score: float = -math.inf
    frames: int | None = None
    weights: dict | None = None

    def offer(self, score: float, frames: int, policy: torch.nn.Module) -> bool:
        """Keep ``policy``'s weights if ``score`` beats every earlier one (a tie keeps the earlier policy); a
        non-finite score is never kept. Returns whether it was kept."""
        if not math.isfinite(score) or score <= self.score:
            return False
        self.score, self.frames = float(score), int(frames)
        self.weights = {k: v.detach().to("cpu", copy=True) for k, v in policy.state_dict().items()}
        return True

    def restore(self, policy: torch.nn.Module) -> int | None:
        """Load the kept weights into ``policy`` (in place, on its device); returns their frames, ``None`` (and
        ``policy`` unchanged) when nothing was kept. Every weight of ``policy`` must be among the kept ones, with its
        shape (else a ``ValueError``); kept weights ``policy`` lacks are left out (a group held to a policy object
        in the run is rebuilt from a checkpoint as a random placeholder, which has none)."""
        if self.weights is None:
            return None
        own = policy.state_dict()
        wrong = [k for k, v in own.items() if k not in self.weights or self.weights[k].shape != v.shape]
        if wrong:
            raise ValueError(f"the kept best policy does not fit this policy: weights {wrong[:3]} are missing or "
                             f"of another shape (a policy of another algorithm, config or env layout?).")
        policy.load_state_dict({k: self.weights[k] for k in own})
        return self.frames

    def state_dict(self) -> dict:
        """Plain values and tensors, for a checkpoint."""
        return {"score": self.score, "frames": self.frames, "weights": self.weights}

    @classmethod
    def from_state_dict(cls, state: dict) -> BestPolicy:
        return cls(float(state["score"]), state["frames"], state["weights"])


def selection_key(parts, env) -> str:
    """The entry of an evaluation's result (:func:`marl_trl.evaluation.protocol.evaluate_policy`) that ``keep_best``
    compares: ``"mean"`` on an env of one group, ``"mean/<group>"`` of the one group that trains on an env of several
    (the others held to fixed policies: ``train({"agents": "mappo", "adversaries": "random"}, ...)``). When several
    groups train against each other "best" has no single meaning: a ``ValueError``."""
    groups = list(group_map(env))
    if len(groups) <= 1:
        return "mean"
    trained = [g for g in parts.losses() if g]
    if len(trained) == 1:
        return f"mean/{trained[0]}"
    raise ValueError(f"keep_best=True compares the periodic evaluations by one return, but on this env of groups "
                     f"{groups} the groups {trained or groups} all train: which policy is best is ambiguous when "
                     f"groups compete. Hold all groups but one to fixed policies (e.g. {{'{groups[0]}': 'mappo', "
                     f"'{groups[1]}': 'random'}}), compare the checkpoints (marl_trl.league rates them), or use "
                     f"keep_best=False.")
