"""Add an algorithm: a config, a builder from TorchRL parts and a registry entry, then ``marl_trl.train`` runs it.

    python examples/extend_algorithm.py

"VDN-S": VDN whose team value adds a learnt state value, ``Q_tot = Σ_i Q_i + V(s)`` (the state-dependent bias of
QMIX, without the monotonic weights): TorchRL's ``QMixerLoss`` with a mixer of our own.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

import marl_trl
from marl_trl.algorithms import AlgorithmSpec, register_algorithm
from marl_trl.algorithms.qlearning import DoubleQFields, QLearningConfig, build_mixed, only_group


@dataclass(frozen=True)
class VDNSConfig(QLearningConfig, DoubleQFields):
    """VDN-S: the Q-learning fields, double Q-learning, and the width of ``V(s)``."""

    bias_hidden: int = 32  # hidden units of the state value V(s)

    def validate(self) -> None:
        super().validate()
        self.check_ints("bias_hidden")


class SumPlusStateValue(nn.Module):
    """``forward(q [*B, n, 1], state [*B, S]) -> Σ_i q_i + V(s)  [*B, 1]``."""

    def __init__(self, state_dim: int, hidden: int) -> None:
        super().__init__()
        self.value = nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, chosen_q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return chosen_q.sum(-2) + self.value(state)


def build_vdns(env, cfg: VDNSConfig):
    group = only_group(env)
    state_dim = env.full_observation_spec_unbatched["state"].shape[-1]
    mixer = SumPlusStateValue(state_dim, cfg.bias_hidden)
    return build_mixed(env, cfg, mixer, [(group, "chosen_action_value"), "state"])


if "vdns" not in marl_trl.list_algorithms():
    register_algorithm(AlgorithmSpec(name="vdns", config_cls=VDNSConfig, builder=build_vdns, needs_state=True,
                                     needs_root_done=True, description="VDN plus a state value V(s)"))


def main(frames: int = 2_560, seed: int = 0) -> dict:
    """Train VDN-S on the two-step game; return its held-out greedy return and the optimum (8) and VDN's (7)."""
    result = marl_trl.train("vdns", env="two_step", total_frames=frames, seed=seed, num_envs=64, frames_per_batch=128,
                            batch_size=128, buffer_size=2_560, updates_per_batch=20, eps_init=1.0, eps_end=1.0,
                            lr=3e-3, hidden_sizes=(32,), heldout_episodes=200, eval_episodes=32, progress=False,
                            log_dir=False)
    print(f"VDN-S greedy return {result.eval_return:.2f} (the game's optimum is 8; VDN's greedy policy gets 7)")
    return {"return": result.eval_return, "mixer": type(result.parts.loss.mixer_network.module).__name__}


if __name__ == "__main__":
    main()
