"""Small pieces the losses share: the target-network updater of a ``target_update`` setting.
"""

from __future__ import annotations

from torchrl.objectives import HardUpdate, SoftUpdate

from ..compat import torchrl_version

__all__ = ["make_target_updater"]


def make_target_updater(loss, target_update: float | int) -> SoftUpdate | HardUpdate:
    """``SoftUpdate(loss, tau=target_update)`` for a float in (0, 1), ``HardUpdate`` every ``target_update`` updates
    for an int >= 1 (the ``target_update`` field of the value family's and COMA's configs).

    >>> from torchrl.objectives import DQNLoss
    >>> from torchrl.modules import MLP, QValueActor
    >>> from torchrl.data import OneHot
    >>> loss = DQNLoss(QValueActor(MLP(in_features=3, out_features=2), spec=OneHot(2)), delay_value=True)
    >>> type(make_target_updater(loss, 0.01)).__name__, type(make_target_updater(loss, 100)).__name__
    ('SoftUpdate', 'HardUpdate')

    The copy lands on every ``target_update``-th ``step()`` on either TorchRL this project supports: torchrl 0.15's
    ``HardUpdate`` copies on every ``value_network_update_interval``-th call, 0.14's when its counter (from 0)
    equalled the interval, i.e. on every ``(interval + 1)``-th call, so there the interval is ``target_update - 1``.
    """
    if isinstance(target_update, float):
        return SoftUpdate(loss, tau=target_update)
    interval = target_update if torchrl_version() >= (0, 15) else target_update - 1
    return HardUpdate(loss, value_network_update_interval=interval)
