"""``JointDDPGLoss``: TorchRL's ``DDPGLoss`` for one group of an env with several, whose centralised critic also reads
the other groups' actions (MADDPG's ``Q_i(x, a_1..a_N)``). For a single group, TorchRL's ``DDPGLoss`` with
:func:`marl_trl.nn.make_critic` is all MADDPG needs.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import (
    DDPGLoss,
)

__all__ = ["JointDDPGLoss"]


class JointDDPGLoss(DDPGLoss):
    """``DDPGLoss`` of one group whose centralised critic also reads other groups' actions ``(h, "action")``.

    The actor loss uses the other groups' actions as stored (the MADDPG paper's update); for the TD target, before
    TorchRL's value loss, it writes every other group's next action ``("next", h, "action")``: the target actor's
    greedy action for a learning group, the fixed policy's for a fixed one, so the target is
    ``Q'_i(x', μ'_1(o'_1) .. μ'_N(o'_N))``. ``next_actors`` maps each other group to ``next_td -> action``; the
    builder sets it once every group's loss exists.
    """

    def __init__(self, *args, next_actors: dict | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.next_actors = dict(next_actors or {})

    def loss_value(self, tensordict: TensorDictBase):
        nxt = tensordict.get("next")
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for h, act in self.next_actors.items():
                nxt.set((h, "action"), act(nxt))
        return super().loss_value(tensordict)
