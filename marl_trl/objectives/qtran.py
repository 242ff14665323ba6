"""``QTRANLoss``: QTRAN-base (Son et al., ICML 2019) as a TorchRL ``LossModule``.

Reads what :class:`~marl_trl.objectives.JointQLoss` reads (agents' observations and actions, ``"state"``, the team
reward and flags under ``"next"``); returns ``{"loss_td", "loss_opt", "loss_nopt", "q_tot"}``.

Example, in a plain TorchRL loop:

>>> import torch
>>> from marl_trl import envs
>>> from torchrl.envs import TransformedEnv
>>> from tensordict.nn import TensorDictSequential
>>> from marl_trl import default_config
>>> from marl_trl.nn import make_q_policy
>>> from marl_trl.transforms import TeamReward
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=8, seed=0), TeamReward("agents"))  # ("next", "reward")
>>> cfg = default_config("qtran", hidden_sizes=(16,))
>>> policy, egreedy = make_q_policy(env, "agents", cfg)
>>> data = env.rollout(4, TensorDictSequential(policy, egreedy)).reshape(-1)
>>> from marl_trl.nn import JointActionValue, StateValue
>>> from marl_trl.objectives import QTRANLoss
>>> s = env.observation_spec["state"].shape[-1]
>>> loss = QTRANLoss(policy[0], JointActionValue(s, 3, 5), StateValue(s), n_actions=5)
>>> loss.make_value_estimator(gamma=0.99)
>>> out = loss(data)
>>> sum(out[k] for k in ("loss_td", "loss_opt", "loss_nopt")).backward()
>>> sorted(k for k in out.keys() if k.startswith("loss"))
['loss_nopt', 'loss_opt', 'loss_td']
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import step_mdp

from ..nn.mixers import JointActionValue, StateValue
from .joint_q import JointQLoss

__all__ = ["QTRANLoss"]


class QTRANLoss(JointQLoss):
    """QTRAN-base (Son et al. 2019): ``L_td + lambda_opt L_opt + lambda_nopt L_nopt`` over an unrestricted joint
    :class:`~marl_trl.nn.mixers.JointActionValue` ``Q_jt`` and a :class:`~marl_trl.nn.mixers.StateValue` ``V_jt``.

    The TD target uses the target ``Q_jt`` at the agents' greedy next action (the target agents'). The agents learn
    only through ``L_opt``/``L_nopt``: ``Σ_i Q_i`` must equal ``Q_jt − V_jt`` at the greedy joint action and lie above
    it elsewhere, which makes the decentralised greedy action the joint ``Q_jt``'s.
    """

    joint_value: nn.Module
    joint_value_params: TensorDictParams
    target_joint_value_params: TensorDictParams
    state_value: nn.Module
    state_value_params: TensorDictParams
    target_state_value_params: TensorDictParams

    def __init__(self, local_value_network: TensorDictModule, joint_value: JointActionValue, state_value: StateValue,
                 n_actions: int, *, lambda_opt: float = 1.0, lambda_nopt: float = 1.0,
                 loss_function: str = "l2") -> None:
        super().__init__(local_value_network, n_actions, {"joint_value": joint_value, "state_value": state_value},
                         loss_function=loss_function)
        self.lambda_opt, self.lambda_nopt = float(lambda_opt), float(lambda_nopt)

    @torch.no_grad()
    def joint_q(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        return self.run("joint_value", self.one_hot(action), self.state(tensordict))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        td = tensordict.clone(False)
        k = self.tensor_keys
        action, state = td.get(k.action), self.state(td)
        q = self.agent_q(td)
        q_jt = self.run("joint_value", self.one_hot(action), state)
        with torch.no_grad():
            nxt = step_mdp(td, keep_other=False)
            greedy_next = self.agent_q(nxt, target=True).argmax(-1)
            next_value = self.run("joint_value", self.one_hot(greedy_next), self.state(nxt), target=True)
        y = self.targets(td, next_value)
        greedy = q.argmax(-1).detach()
        v_jt = self.run("state_value", state)
        q_jt_greedy = self.run("joint_value", self.one_hot(greedy), state).detach()
        sum_greedy = self.gather(q, greedy).sum(-1, keepdim=True)
        sum_taken = self.gather(q, action).sum(-1, keepdim=True)
        loss_td = self.td_loss(q_jt, y).mean()
        loss_opt = (sum_greedy - q_jt_greedy + v_jt).pow(2).mean()
        loss_nopt = (sum_taken - q_jt.detach() + v_jt).clamp(max=0.0).pow(2).mean()
        return TensorDict({"loss_td": loss_td, "loss_opt": self.lambda_opt * loss_opt,
                           "loss_nopt": self.lambda_nopt * loss_nopt, "q_tot": q_jt.detach()}, [])
