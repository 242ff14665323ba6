"""``WeightedQMIXLoss``: optimistically / centrally weighted QMIX (Rashid et al., NeurIPS 2020) as a TorchRL
``LossModule``.

Reads what :class:`~marl_trl.objectives.JointQLoss` reads, plus the central utilities the second agent network writes
(``central_key``); returns ``{"loss_central", "loss_qmix", "q_tot"}``.

Example, in a plain TorchRL loop:

>>> import torch
>>> from marl_trl import envs
>>> from torchrl.envs import TransformedEnv
>>> from tensordict.nn import TensorDictSequential
>>> from marl_trl import default_config
>>> from marl_trl.nn import make_q_policy
>>> from marl_trl.transforms import TeamReward
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=8, seed=0), TeamReward("agents"))  # ("next", "reward")
>>> cfg = default_config("ow_qmix", hidden_sizes=(16,))
>>> policy, egreedy = make_q_policy(env, "agents", cfg)
>>> data = env.rollout(4, TensorDictSequential(policy, egreedy)).reshape(-1)
>>> from torchrl.modules.models.multiagent import QMixer
>>> from marl_trl.nn import CentralMixer
>>> from marl_trl.objectives import WeightedQMIXLoss
>>> central, _ = make_q_policy(env, "agents", cfg, value_key=("agents", "central_value"))
>>> s = env.observation_spec["state"].shape[-1]
>>> mixer = QMixer(state_shape=(s,), mixing_embed_dim=8, n_agents=3, device="cpu")
>>> loss = WeightedQMIXLoss(policy[0], mixer, central[0], CentralMixer(s, 3), n_actions=5, weighting="optimistic")
>>> loss.make_value_estimator(gamma=0.99)
>>> out = loss(data)
>>> (out["loss_central"] + out["loss_qmix"]).backward(); out["q_tot"].shape
torch.Size([32, 1])
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import step_mdp

from ..nn.mixers import CentralMixer
from .joint_q import JointQLoss

__all__ = ["WeightedQMIXLoss"]


class WeightedQMIXLoss(JointQLoss):
    """Weighted QMIX (Rashid et al. 2020): QMIX's monotonic ``Q_tot`` projected onto an unrestricted central
    ``Q̂*`` with weights ``1`` / ``alpha`` (``weighting="optimistic"``: OW-QMIX, ``"central"``: CW-QMIX).

    Args:
        local_value_network: the agents' Q-network module (the decentralised utilities ``Q_i``).
        mixer: QMIX's monotonic mixer (``torchrl.modules.QMixer``; ``forward(q [*B, n, 1], state) -> [*B, 1]``).
        central_network: a second agent Q-network module (the central utilities ``Q̂_i``), writing its
            ``action_value`` under ``central_key``.
        central_mixer: a :class:`~marl_trl.nn.mixers.CentralMixer`.
    """

    mixer: nn.Module
    mixer_params: TensorDictParams
    target_mixer_params: TensorDictParams
    central_network: nn.Module
    central_network_params: TensorDictParams
    target_central_network_params: TensorDictParams
    central_mixer: nn.Module
    central_mixer_params: TensorDictParams
    target_central_mixer_params: TensorDictParams

    WEIGHTINGS = ("optimistic", "central")

    def __init__(self, local_value_network: TensorDictModule, mixer: nn.Module, central_network: TensorDictModule,
                 central_mixer: CentralMixer, n_actions: int, *, weighting: str = "optimistic", alpha: float = 0.1,
                 central_key: NestedKey = ("agents", "central_value"), loss_function: str = "l2") -> None:
        if weighting not in self.WEIGHTINGS:
            raise ValueError(f"weighting must be one of {list(self.WEIGHTINGS)}, got {weighting!r}.")
        super().__init__(local_value_network, n_actions,
                         {"mixer": mixer, "central_network": central_network, "central_mixer": central_mixer},
                         loss_function=loss_function)
        self.weighting, self.alpha, self.central_key = weighting, float(alpha), central_key

    def central(self, tensordict: TensorDictBase, action: torch.Tensor, target: bool = False) -> torch.Tensor:
        """``Q̂*(s, u)`` ``[*B, 1]`` at the joint action ``action``."""
        q = self.run("central_network", tensordict, target=target).get(self.central_key)
        return self.run("central_mixer", self.gather(q, action).unsqueeze(-1), self.state(tensordict), target=target)

    @torch.no_grad()
    def joint_q(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        td = tensordict.clone(False)
        return self.run("mixer", self.gather(self.agent_q(td), action).unsqueeze(-1), self.state(td))

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        td = tensordict.clone(False)
        k = self.tensor_keys
        action, state = td.get(k.action), self.state(td)
        q = self.agent_q(td)
        q_tot = self.run("mixer", self.gather(q, action).unsqueeze(-1), state)
        central = self.central(td.clone(False), action)
        with torch.no_grad():
            nxt = step_mdp(td, keep_other=False)
            greedy_next = self.agent_q(nxt.clone()).argmax(-1)  # argmax of the (monotonic) Q_tot
            next_value = self.central(nxt, greedy_next, target=True)
        y = self.targets(td, next_value)
        with torch.no_grad():
            if self.weighting == "optimistic":
                full = q_tot < y
            else:
                greedy = q.argmax(-1)
                is_greedy = (action == greedy).all(-1, keepdim=True)
                full = is_greedy | (y > self.central(td.clone(False), greedy))
            w = torch.where(full, torch.ones_like(y), torch.full_like(y, self.alpha))
        return TensorDict({"loss_central": self.td_loss(central, y).mean(),
                           "loss_qmix": (w * self.td_loss(q_tot, y)).mean(), "q_tot": q_tot.detach()}, [])
