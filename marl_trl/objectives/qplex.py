"""``QPLEXLoss``: QPLEX's duplex dueling mixing (Wang et al., ICLR 2021) as a TorchRL ``LossModule``.

Reads ``("agents", "observation" | "action")``, the mixer input ``"state"`` (or the group's observations:
``set_keys(state=("agents", "observation"))``) at ``t`` and under ``"next"``, and the team
``("next", "reward" | "done" | "terminated") [*B, 1]`` (:class:`marl_trl.transforms.TeamReward`); returns
``{"loss", "q_tot"}``.

Example, in a plain TorchRL loop:

>>> import torch
>>> from marl_trl import envs
>>> from torchrl.envs import TransformedEnv
>>> from tensordict.nn import TensorDictSequential
>>> from marl_trl import default_config
>>> from marl_trl.nn import make_q_policy
>>> from marl_trl.transforms import TeamReward
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=8, seed=0), TeamReward("agents"))  # ("next", "reward")
>>> cfg = default_config("qplex", hidden_sizes=(16,))
>>> policy, egreedy = make_q_policy(env, "agents", cfg)
>>> data = env.rollout(4, TensorDictSequential(policy, egreedy)).reshape(-1)
>>> from marl_trl.nn import QPLEXMixer
>>> from marl_trl.objectives import QPLEXLoss
>>> mixer = QPLEXMixer(state_dim=env.observation_spec["state"].shape[-1], n_agents=3, n_actions=5)
>>> loss = QPLEXLoss(policy[0], mixer, n_actions=5)
>>> loss.make_value_estimator(gamma=0.99)
>>> out = loss(data)
>>> out["loss"].backward(); out["q_tot"].shape
torch.Size([32, 1])
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import step_mdp

from ..nn.mixers import QPLEXMixer
from .joint_q import JointQLoss

__all__ = ["QPLEXLoss"]


class QPLEXLoss(JointQLoss):
    """QPLEX (Wang et al. 2021): ``(Q_tot(s, u) − y)²`` with the :class:`~marl_trl.nn.mixers.QPLEXMixer` and a double-Q
    target ``y = r + γ Q_tot^target(s', argmax_u Q^online(o', u))``.

    Args:
        local_value_network: the agents' Q-network module (writes ``(g, "action_value")``).
        mixer: a :class:`~marl_trl.nn.mixers.QPLEXMixer`.
        n_actions: actions per agent.
    """

    mixer: nn.Module
    mixer_params: TensorDictParams
    target_mixer_params: TensorDictParams

    def __init__(self, local_value_network: TensorDictModule, mixer: QPLEXMixer, n_actions: int, *,
                 loss_function: str = "l2") -> None:
        super().__init__(local_value_network, n_actions, {"mixer": mixer}, loss_function=loss_function)

    def q_tot(self, q: torch.Tensor, action: torch.Tensor, state: torch.Tensor, target: bool = False):
        """``Q_tot(s, u)`` ``[*B, 1]`` from the agents' ``q [*B, n, A]`` at the joint action ``action [*B, n]``."""
        return self.run("mixer", self.gather(q, action), q.max(-1).values, self.one_hot(action), state,
                        target=target)

    @torch.no_grad()
    def joint_q(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        td = tensordict.clone(False)
        return self.q_tot(self.agent_q(td), action, self.state(td))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        td = tensordict.clone(False)
        k = self.tensor_keys
        q = self.agent_q(td)
        predicted = self.q_tot(q, td.get(k.action), self.state(td))
        with torch.no_grad():
            nxt = step_mdp(td, keep_other=False)
            greedy = self.agent_q(nxt.clone()).argmax(-1)  # double Q: the online agents pick
            next_value = self.q_tot(self.agent_q(nxt, target=True), greedy, self.state(nxt), target=True)
        y = self.targets(td, next_value)
        return TensorDict({"loss": self.td_loss(predicted, y).mean(), "q_tot": predicted.detach()}, [])
