"""``JointSACLoss`` / ``JointDiscreteSACLoss``: TorchRL's ``SACLoss`` / ``DiscreteSACLoss`` for one group of an env with
several, whose centralised critics also read the other groups' actions (MASAC with ``critic_actions="all"``). For a
single group, TorchRL's own losses with :func:`marl_trl.nn.make_critic` are all MASAC needs.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import (
    DiscreteSACLoss,
    SACLoss,
)

__all__ = ["JointDiscreteSACLoss", "JointSACLoss"]


class _NextActions:
    """Writes the other groups' next actions ``("next", h, "action")`` before the TD target: sampled from each
    learning group's current actor, or its fixed policy's; ``next_actors`` maps ``h`` to a policy module. The
    builder fills it once every group's loss exists."""

    def __init__(self, *args, next_actors: dict | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.next_actors = dict(next_actors or {})

    def fill_next_actions(self, tensordict: TensorDictBase) -> None:
        nxt = tensordict.get("next")
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            for h, policy in self.next_actors.items():
                nxt.set((h, "action"), policy(nxt.select(*policy.in_keys, strict=False)).get((h, "action")))


class JointSACLoss(_NextActions, SACLoss):
    """``SACLoss`` of one group whose centralised critics also read other groups' actions ``(h, "action")``."""

    def qvalue_v2_loss(self, tensordict: TensorDictBase):
        self.fill_next_actions(tensordict)
        return super().qvalue_v2_loss(tensordict)


class JointDiscreteSACLoss(_NextActions, DiscreteSACLoss):
    """``DiscreteSACLoss`` of one group whose centralised critics also read other groups' actions."""

    def qvalue_loss(self, tensordict: TensorDictBase):
        self.fill_next_actions(tensordict)
        return super().qvalue_loss(tensordict)
