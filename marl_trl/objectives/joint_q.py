"""``JointQLoss``: the base of the joint-value losses QPLEX, QTRAN and Weighted QMIX (:mod:`.qplex`, :mod:`.qtran`,
:mod:`.weighted_qmix`): the agents' Q-network and its target copy, the joint networks with target copies, the keys
(``_AcceptedKeys``, ``set_keys``), TD(0)/TD(λ) targets (``make_value_estimator``) and small helpers.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import (
    LossModule,
    ValueEstimators,
)
from torchrl.objectives.utils import dispatch_value_estimator, distance_loss

__all__ = ["JointQLoss"]


class JointQLoss(LossModule):
    """What the three losses share: the agents' Q-network and its target copy, the joint networks (each with a target
    copy, named in ``networks``), the keys, the TD(0)/TD(λ) estimator fed with next values, and small helpers.

    Subclasses implement ``forward``. Their networks are plain modules run under their (online or target)
    parameters with :meth:`run`.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads; ``set_keys`` changes them.

        Attributes:
            action: the group's integer actions ``[*B, n]``.
            action_value: the agent network's output ``[*B, n, A]``.
            state: the mixer's input: the root state ``[*B, S]``, or the group's observations ``[*B, n, d]``.
            reward / done / terminated: the team's, ``[*B, 1]`` under ``"next"`` (for the value estimator).
            value / value_target: the estimator's entries.
        """

        action: NestedKey = ("agents", "action")
        action_value: NestedKey = ("agents", "action_value")
        state: NestedKey = "state"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        value: NestedKey = "q_tot"
        value_target: NestedKey = "value_target"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    # the functional networks (TorchRL's convert_to_functional wants them declared)
    local_value_network: nn.Module
    local_value_network_params: TensorDictParams
    target_local_value_network_params: TensorDictParams
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TDLambda)

    def __init__(self, local_value_network: TensorDictModule, n_actions: int, networks: dict[str, nn.Module],
                 *, loss_function: str = "l2") -> None:
        super().__init__()
        self.n_actions, self.loss_function = int(n_actions), loss_function
        self.convert_to_functional(local_value_network, "local_value_network", create_target_params=True)
        self.network_names = tuple(networks)
        for name, net in networks.items():
            self.convert_to_functional(net, name, create_target_params=True)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(value=self.tensor_keys.value, value_target=self.tensor_keys.value_target,
                                           reward=self.tensor_keys.reward, done=self.tensor_keys.done,
                                           terminated=self.tensor_keys.terminated)

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """TD(0) or TD(λ) targets; the loss always hands the estimator its next values."""
        k = self.tensor_keys
        dispatch_value_estimator(self, value_type or self.default_value_estimator,
                                 supported=self.SUPPORTED_VALUE_ESTIMATORS, value_network=None,
                                 tensor_keys={"value": k.value, "value_target": k.value_target, "reward": k.reward,
                                              "done": k.done, "terminated": k.terminated}, **hyperparams)

    # ------------------------------------------------------------------------------------------------ helpers
    def agent_q(self, tensordict: TensorDictBase, target: bool = False) -> torch.Tensor:
        """The agents' ``Q_i(τ_i, ·)`` ``[*B, n, A]`` on ``tensordict`` (online or target parameters); the online
        pass of a recurrent agent also writes the recomputed next states the ``"next"`` passes start from."""
        params = self.target_local_value_network_params if target else self.local_value_network_params
        with params.to_module(self.local_value_network, preserve_module_state=False):
            return self.local_value_network(tensordict).get(self.tensor_keys.action_value)

    def run(self, name: str, *inputs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """The joint network ``name`` on ``inputs`` under its online or target parameters."""
        params = getattr(self, f"{'target_' if target else ''}{name}_params")
        with params.to_module(getattr(self, name), preserve_module_state=False):
            return getattr(self, name)(*inputs)

    def state(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The mixer's input ``[*B, S]``: the state, or the group's observations flattened."""
        s = tensordict.get(self.tensor_keys.state)
        return s.flatten(-2) if s.ndim == tensordict.ndim + 2 else s

    def one_hot(self, action: torch.Tensor) -> torch.Tensor:
        return F.one_hot(action.long(), self.n_actions).float()

    @staticmethod
    def gather(q: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``Q_i(u_i)`` ``[*B, n]`` of ``q [*B, n, A]`` at ``action [*B, n]``."""
        return q.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)

    def targets(self, tensordict: TensorDictBase, next_value: torch.Tensor) -> torch.Tensor:
        """``y`` ``[*B, 1]`` from the team reward and flags and ``next_value`` ``[*B, 1]`` (TD(0) or TD(λ))."""
        return self.value_estimator.value_estimate(tensordict, next_value=next_value.detach()).detach()

    def td_loss(self, prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return distance_loss(prediction, target, self.loss_function)

    @torch.no_grad()
    def joint_q(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """The learnt joint value ``[*B, 1]`` of the joint action ``action [*B, n]`` (online networks): QPLEX's and
        Weighted QMIX's ``Q_tot``, QTRAN's ``Q_jt``."""
        raise NotImplementedError
