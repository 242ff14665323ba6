"""QMIX's successors for what monotonic mixing cannot represent: QPLEX, QTRAN and Weighted QMIX, as TorchRL losses.

Each algorithm keeps the value family's decentralised agents (the per-agent Q-network of :func:`make_q_policy`, MLP
or GRU, greedy ``QValueModule``, ``EGreedyModule`` for collection, the same ``ValueConfig``) and adds a joint value
of its own (the networks in :mod:`marl_trl.nn.mixers`):

- ``"qplex"`` (:class:`QPLEXLoss`): ``Q_tot = Σ_i (w_i V_i + b_i) + Σ_i λ_i(s, u) w_i A_i`` (duplex dueling: the
  advantages re-weighted by positive attention over the state and the joint action), trained on
  ``(Q_tot(s, u) − y)²`` with a double-Q target (the online agents' greedy next action, valued by the target networks),
  as QPLEX's code does; by default (``qplex_stop_gradient``) the advantages under ``λ`` are detached, as there too.
- ``"qtran"`` (:class:`QTRANLoss`, QTRAN-base): an unrestricted joint ``Q_jt(s, u)`` and ``V_jt(s)``;
  ``L = L_td + λ_opt L_opt + λ_nopt L_nopt`` with ``L_td = (Q_jt(s, u) − y)²``, ``y`` from the target ``Q_jt`` at the
  agents' greedy next action, ``L_opt = (Σ_i Q_i(ū_i) − Q̂_jt(s, ū) + V_jt(s))²`` at the greedy action ``ū`` and
  ``L_nopt = min(Σ_i Q_i(u_i) − Q̂_jt(s, u) + V_jt(s), 0)²`` at the taken one (``Q̂_jt`` without gradient).
- ``"ow_qmix"`` / ``"cw_qmix"`` (:class:`WeightedQMIXLoss`): QMIX's ``Q_tot`` plus an unrestricted central
  ``Q̂*(s, u)`` (a second agent network under a feed-forward mixer); ``y = r + γ Q̂*_target(s', û')`` with ``û'`` the
  greedy next action; ``L = (Q̂*(s, u) − y)² + w(s, u) (Q_tot(s, u) − y)²`` with ``w = 1`` where ``Q_tot < y``
  (optimistic) or where ``u`` is the greedy action or ``y > Q̂*(s, û)`` (centrally weighted), else ``α``.

Tensordict contract (group ``g``): the loss reads ``(g, "observation")``, ``(g, "action") [*B, n]`` and the mixer
input (``"state"``, or ``(g, "observation")`` flattened when the env has none: ``ValueConfig.mixer_input``) at ``t`` and
under ``"next"``, and the team ``("next", "reward" | "done" | "terminated") [*B, 1]``; it returns its ``loss_*`` terms
(summed by the trainer) and the ``q_tot`` it predicts (for logging). Any batch shape, and ``[*B, T]`` sequences
(TD(λ), GRU agents) like the rest of the family.

>>> import envs, torch
>>> from marl_trl.algorithms import build
>>> env = envs.make_env("matrix", preset="qtran", num_envs=16, seed=0)
>>> parts = build("qplex", env, hidden_sizes=(16,), eps_init=1.0, eps_end=1.0)
>>> batch = parts.process_batch(env.rollout(1, parts.exploration_policy)).reshape(-1)
>>> out = parts.loss(batch)
>>> sorted(k for k in out.keys() if k.startswith("loss")), out["q_tot"].shape
(['loss'], torch.Size([16, 1]))

References:
    Wang et al., QPLEX: Duplex Dueling Multi-Agent Q-Learning, ICLR 2021. https://arxiv.org/abs/2008.01062
    Son et al., QTRAN: Learning to Factorize with Transformation for Cooperative MARL, ICML 2019.
    https://arxiv.org/abs/1905.05408
    Rashid et al., Weighted QMIX: Expanding Monotonic Value Function Factorisation, NeurIPS 2020.
    https://arxiv.org/abs/2006.10800
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp
from torchrl.objectives import LossModule, ValueEstimators
from torchrl.objectives.utils import dispatch_value_estimator, distance_loss

from ..environments import group_map
from ..nn.mixers import CentralMixer, JointActionValue, QPLEXMixer, StateValue
from .base import AlgorithmParts, AlgorithmSpec
from .value import ValueConfig, make_q_policy, make_qmixer, mixer_key, needs_state, team_parts

__all__ = ["SPECS", "JointQLoss", "QPLEXLoss", "QTRANLoss", "WeightedQMIXLoss", "build_cw_qmix", "build_ow_qmix",
           "build_qplex", "build_qtran"]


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


# --------------------------------------------------------------------------------------------------- builders
def _agents(env: EnvBase, cfg: ValueConfig):
    (g,) = group_map(env)
    spec = env.full_action_spec_unbatched[g, "action"]
    key = mixer_key(env, g, cfg)
    s_dim = env.full_observation_spec_unbatched[key].shape
    state_dim = s_dim[-1] * (s_dim[-2] if key != "state" else 1)
    return g, spec.shape[0], spec.space.n, key, state_dim


def _finish(loss: JointQLoss, policy, egreedy, cfg: ValueConfig, env: EnvBase, g: str, key, loss_keys):
    loss.set_keys(action=(g, "action"), action_value=(g, "action_value"), state=key)
    return team_parts(loss, policy, egreedy, cfg, env, g, loss_keys=loss_keys)


def build_qplex(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """QPLEX: the agents' Q-network under a :class:`~marl_trl.nn.mixers.QPLEXMixer` (``mixing_embed_dim`` wide,
    ``qplex_heads`` heads)."""
    g, n, a, key, s = _agents(env, cfg)
    policy, egreedy = make_q_policy(env, g, cfg)
    mixer = QPLEXMixer(s, n, a, embed_dim=cfg.mixing_embed_dim, heads=cfg.qplex_heads,
                       stop_gradient=cfg.qplex_stop_gradient, device=env.device)
    return _finish(QPLEXLoss(policy[0], mixer, a, loss_function=cfg.loss_function), policy, egreedy, cfg, env, g,
                   key, ("loss",))


def build_qtran(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """QTRAN-base: joint ``Q_jt`` and ``V_jt`` networks (``joint_hidden`` wide) beside the agents' Q-network."""
    g, n, a, key, s = _agents(env, cfg)
    policy, egreedy = make_q_policy(env, g, cfg)
    loss = QTRANLoss(policy[0], JointActionValue(s, n, a, hidden=cfg.joint_hidden, device=env.device),
                     StateValue(s, hidden=cfg.joint_hidden, device=env.device), a, lambda_opt=cfg.lambda_opt,
                     lambda_nopt=cfg.lambda_nopt, loss_function=cfg.loss_function)
    return _finish(loss, policy, egreedy, cfg, env, g, key, ("loss_td", "loss_opt", "loss_nopt"))


def _build_weighted(env: EnvBase, cfg: ValueConfig, weighting: str) -> AlgorithmParts:
    g, n, a, key, s = _agents(env, cfg)
    policy, egreedy = make_q_policy(env, g, cfg)
    # the central utilities: a feed-forward agent network (Q* reads the state; no hidden state to collect for it)
    central, _ = make_q_policy(env, g, dataclasses.replace(cfg, agent_net="mlp"), value_key=(g, "central_value"))
    mixer = make_qmixer((s,), n, cfg, env.device)
    loss = WeightedQMIXLoss(policy[0], mixer, central[0], CentralMixer(s, n, hidden=cfg.joint_hidden,
                                                                       device=env.device),
                            a, weighting=weighting, alpha=cfg.wqmix_alpha, central_key=(g, "central_value"),
                            loss_function=cfg.loss_function)
    return _finish(loss, policy, egreedy, cfg, env, g, key, ("loss_central", "loss_qmix"))


def build_ow_qmix(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """OW-QMIX: full weight where ``Q_tot`` underestimates the target, ``wqmix_alpha`` elsewhere."""
    return _build_weighted(env, cfg, "optimistic")


def build_cw_qmix(env: EnvBase, cfg: ValueConfig) -> AlgorithmParts:
    """CW-QMIX: full weight on the greedy joint action and where the target beats ``Q̂*`` there."""
    return _build_weighted(env, cfg, "central")


_DISCRETE = frozenset({"discrete"})
#: this family's registry entries (read by :mod:`marl_trl.algorithms.registry`).
SPECS = tuple(
    AlgorithmSpec(name=name, config_cls=ValueConfig, builder=builder, action_spaces=_DISCRETE, needs_root_done=True,
                  needs_state=needs_state, description=description)
    for name, builder, description in (
        ("qplex", build_qplex, "QPLEX (duplex dueling mixer, double-Q target)"),
        ("qtran", build_qtran, "QTRAN-base (joint Q_jt and V_jt, L_td + L_opt + L_nopt)"),
        ("ow_qmix", build_ow_qmix, "optimistically weighted QMIX (central Q*, alpha-weighted projection)"),
        ("cw_qmix", build_cw_qmix, "centrally weighted QMIX (central Q*, alpha-weighted projection)"),
    ))
