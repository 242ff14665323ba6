"""What differs between the TorchRL releases this project supports (``torchrl>=0.14.1,<0.16``), in one place.

- ``HardUpdate``: 0.14 copied when its counter (from 0) equalled ``value_network_update_interval``, i.e. on every
  ``(interval + 1)``-th ``step()``; 0.15 copies on every ``interval``-th one (see
  :func:`marl_trl.objectives.make_target_updater`).
- ``SharedMemWeightSyncScheme``: 0.15 adds ``atomic`` (workers keep a private copy of the weights and take a new one
  only at ``update_policy_weights_()``, so a policy call never reads half of an optimiser step) and warns when it
  is left unset, since 0.16 makes it the default. :func:`shared_mem_scheme` asks for it wherever it exists.

>>> torchrl_version() >= (0, 14)
True
>>> shared_mem_scheme(sync=False).sync
False
"""

from __future__ import annotations

import inspect
import re

import torchrl
from torchrl.weight_update import SharedMemWeightSyncScheme


def torchrl_version() -> tuple[int, int]:
    """``(major, minor)`` of the installed torchrl (``"0.15.0"`` and ``"0.15.0+cpu"`` give ``(0, 15)``)."""
    major, minor = re.findall(r"\d+", torchrl.__version__)[:2]
    return int(major), int(minor)


def shared_mem_scheme(**kwargs) -> SharedMemWeightSyncScheme:
    """A ``SharedMemWeightSyncScheme(**kwargs)``, atomic where this torchrl has the option (0.15 on). Our trainer sends
    the weights after every update (``Collection.sync``), which is what an atomic scheme needs."""
    if "atomic" in inspect.signature(SharedMemWeightSyncScheme.__init__).parameters:
        kwargs.setdefault("atomic", True)
    return SharedMemWeightSyncScheme(**kwargs)
