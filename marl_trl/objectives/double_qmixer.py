"""``DoubleQMixerLoss``: TorchRL's ``QMixerLoss`` (VDN, QMIX) with a double-Q target.

Reads what ``QMixerLoss`` reads (its default keys: ``("agents", "action_value" | "chosen_action_value" | "action")``,
the team ``("next", "reward" | "done" | "terminated") [*B, 1]`` and the mixer's inputs); writes ``{"loss"}``. Our envs
emit per-agent rewards only: append :class:`marl_trl.transforms.TeamReward` to the env (or call it on the data) for
the root team reward.

Example, in a plain TorchRL loop:

>>> import torch
>>> from marl_trl import envs
>>> from torchrl.envs import TransformedEnv
>>> from tensordict.nn import TensorDictSequential
>>> from marl_trl import default_config
>>> from marl_trl.nn import make_q_policy
>>> from marl_trl.transforms import TeamReward
>>> env = TransformedEnv(envs.make_env("navigation", num_envs=8, seed=0), TeamReward("agents"))  # ("next", "reward")
>>> cfg = default_config("vdn", hidden_sizes=(16,))
>>> policy, egreedy = make_q_policy(env, "agents", cfg)
>>> data = env.rollout(4, TensorDictSequential(policy, egreedy)).reshape(-1)
>>> from tensordict.nn import TensorDictModule
>>> from torchrl.modules.models.multiagent import VDNMixer
>>> from torchrl.objectives import SoftUpdate
>>> from marl_trl.objectives import DoubleQMixerLoss
>>> mixer = TensorDictModule(VDNMixer(n_agents=3, device="cpu"), in_keys=[("agents", "chosen_action_value")],
...                          out_keys=["chosen_action_value"])
>>> loss = DoubleQMixerLoss(policy, mixer, action_space="categorical", delay_value=True)
>>> updater = SoftUpdate(loss, tau=0.01)
>>> out = loss(data)
>>> out["loss"].backward(); updater.step(); bool(torch.isfinite(out["loss"]))
True
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import step_mdp
from torchrl.objectives.multiagent import QMixerLoss
from torchrl.objectives.utils import distance_loss

__all__ = ["DoubleQMixerLoss"]


class DoubleQMixerLoss(QMixerLoss):
    """``QMixerLoss`` with a double-Q target: the next joint action is the online agents' greedy one, its value
    ``Q_tot`` the target agents' and target mixer's at that action (van Hasselt et al.; pymarl's ``double_q``).
    ``QMixerLoss`` itself takes the next action from the target agents.

    The rest is ``QMixerLoss``'s: predicted ``Q_tot(s, u)`` of the online networks, the target from the value
    estimator (TD(0) or TD(λ)) given the next values, ``{"loss": scalar}`` out, the squared TD error written to the
    input at the ``priority`` key (``"td_error"``) and a prioritised sample's ``priority_weight`` applied, as
    ``QMixerLoss`` does. Discrete (categorical) actions.

    >>> from marl_trl import envs
    >>> from marl_trl.algorithms import build
    >>> parts = build("vdn", envs.make_env("two_step", num_envs=4, seed=0), double_q=True, hidden_sizes=(8,))
    >>> batch = parts.process_batch(parts.policy(envs.make_env("two_step", num_envs=4).rollout(2)))
    >>> type(parts.loss).__name__, parts.loss(batch)["loss"].shape
    ('DoubleQMixerLoss', torch.Size([]))
    """

    @torch.no_grad()
    def next_values(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``Q_tot^target(s', argmax_u Q^online(o', u))`` ``[*B, 1]`` for the ``"next"`` entries of ``tensordict``."""
        keys = self.tensor_keys
        online = step_mdp(tensordict, keep_other=False)
        target = online.clone()
        with self.local_value_network_params.data.to_module(self.local_value_network, preserve_module_state=False):
            action = self.local_value_network(online).get(keys.action)  # [*B, n]
        with self.target_local_value_network_params.to_module(self.local_value_network,
                                                              preserve_module_state=False):
            q = self.local_value_network(target).get(keys.action_value)  # [*B, n, A]
        target.set(keys.local_value, q.gather(-1, action.unsqueeze(-1)))
        with self.target_mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            return self.mixer_network(target).get(keys.global_value)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        td = tensordict.clone(False)
        with self.local_value_network_params.to_module(self.local_value_network, preserve_module_state=False):
            self.local_value_network(td)
        action = tensordict.get(keys.action)
        td.set(keys.local_value, td.get(keys.action_value).gather(-1, action.unsqueeze(-1)))
        with self.mixer_network_params.to_module(self.mixer_network, preserve_module_state=False):
            self.mixer_network(td)
        predicted = td.get(keys.global_value).squeeze(-1)
        target = self.value_estimator.value_estimate(td, target_params=self._cached_target_params,
                                                     next_value=self.next_values(td)).squeeze(-1)
        with torch.no_grad():  # the priority QMixerLoss writes, for a prioritised replay buffer
            priority = (predicted - target).pow(2).unsqueeze(-1)
        tensordict.set(keys.priority, priority.to(tensordict.device) if tensordict.device is not None else priority,
                       inplace=True)
        loss = self._reduce_loss(distance_loss(predicted, target, self.loss_function), reduction="mean",
                                 weights=self._maybe_get_priority_weight(tensordict))
        return TensorDict({"loss": loss}, [])
