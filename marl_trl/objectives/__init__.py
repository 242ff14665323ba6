"""Every TorchRL ``LossModule`` marl-trl adds to TorchRL's, one file each: ``from marl_trl.objectives import ...``.

TorchRL already has the losses of IQL (``DQNLoss``), VDN and QMIX (``QMixerLoss``), MAPPO / IPPO (``MAPPOLoss``,
``IPPOLoss``), MADDPG (``DDPGLoss``) and MASAC (``SACLoss``, ``DiscreteSACLoss``); the algorithms use those. Here:

- :class:`DoubleQMixerLoss` — ``QMixerLoss`` with a double-Q target (:mod:`.double_qmixer`).
- :class:`JointQLoss` — the base of the joint-value losses (:mod:`.joint_q`): :class:`QPLEXLoss` (:mod:`.qplex`),
  :class:`QTRANLoss` (:mod:`.qtran`), :class:`WeightedQMIXLoss` (:mod:`.weighted_qmix`).
- :class:`COMALoss` — COMA's counterfactual actor-critic (:mod:`.coma`).
- :class:`JointDDPGLoss`, :class:`JointSACLoss`, :class:`JointDiscreteSACLoss` — TorchRL's DDPG/SAC losses whose
  critics read several groups' actions (:mod:`.ddpg`, :mod:`.sac`).
- :func:`make_target_updater` — ``SoftUpdate`` / ``HardUpdate`` from one ``target_update`` number.

The value losses train a team value on a **team reward** ``("next", "reward") [*B, 1]``: our envs emit per-agent
rewards ``("next", "agents", "reward") [*B, n, 1]``, so append :class:`marl_trl.transforms.TeamReward` to the env
(``TransformedEnv(env, TeamReward("agents"))``) or call it on collected data. The Q-networks they read come from
:func:`marl_trl.nn.make_q_policy` (it wires ``QValueModule`` to the per-agent action spec). Each module's docstring
has an example in a plain TorchRL loop; ``examples/`` has whole scripts.
"""

from .coma import COMALoss
from .ddpg import JointDDPGLoss
from .double_qmixer import DoubleQMixerLoss
from .joint_q import JointQLoss
from .qplex import QPLEXLoss
from .qtran import QTRANLoss
from .sac import JointDiscreteSACLoss, JointSACLoss
from .utils import make_target_updater
from .weighted_qmix import WeightedQMIXLoss

__all__ = ["COMALoss", "DoubleQMixerLoss", "JointDDPGLoss", "JointDiscreteSACLoss", "JointQLoss", "JointSACLoss",
           "QPLEXLoss", "QTRANLoss", "WeightedQMIXLoss", "make_target_updater"]
