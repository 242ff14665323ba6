"""Add an env: a numpy core registered by name, then trained with ``marl_trl.train`` like the shipped ones.

    python examples/extend_env.py

"Meet": two agents on a line of ``size`` cells start apart; each step each moves left, stays or moves right; the team
reward is 1 on the step they stand on the same cell (the episode then ends), else -0.05.
"""

from __future__ import annotations

import numpy as np
from marl_trl.envs import REGISTRY, BatchedCore, GroupInfo
from marl_trl.envs.core.base import check_positive_int

import marl_trl
from marl_trl.algorithms import make_fixed_policy


class Meet(BatchedCore):
    name = "meet"
    _state_fields = ("pos",)

    def __init__(self, num_envs: int = 1, seed: int | None = None, size: int = 5, max_steps: int = 10) -> None:
        self.size = check_positive_int("size", size, minimum=2)
        super().__init__(num_envs, seed, max_steps=max_steps)
        self._set_groups(GroupInfo("agents", ("agent_0", "agent_1"), obs_dim=2, n_actions=3))
        self.state_dim = 2
        self.pos = np.zeros((self.num_envs, 2), dtype=np.int64)
        self.reset()

    def _reset_rows(self, idx: np.ndarray) -> None:
        self.pos[idx, 0] = 0
        self.pos[idx, 1] = self.size - 1

    def _advance(self, actions):
        self.pos = np.clip(self.pos + actions["agents"] - 1, 0, self.size - 1)
        met = self.pos[:, 0] == self.pos[:, 1]
        reward = np.where(met, 1.0, -0.05)
        return {"agents": np.repeat(reward[:, None], 2, axis=1)}, met

    def observe(self):
        scaled = (self.pos / (self.size - 1)).astype(self.obs_dtype)  # both agents see both positions
        return {"agents": np.repeat(scaled[:, None, :], 2, axis=1)}

    def global_state(self):
        return (self.pos / (self.size - 1)).astype(self.obs_dtype)


REGISTRY.setdefault("meet", f"{__name__}:Meet")


def main(frames: int = 8_000, seed: int = 0) -> dict:
    """Train VDN on "meet"; return its held-out greedy return and a random policy's on the same episodes."""
    result = marl_trl.train("vdn", env="meet", total_frames=frames, seed=seed, num_envs=50, frames_per_batch=400,
                            batch_size=256, updates_per_batch=20, eps_anneal_frames=2_000, hidden_sizes=(32,),
                            lr=3e-3, gamma=0.9, heldout_episodes=200, eval_episodes=50, progress=False, log_dir=False)
    uniform = make_fixed_policy(marl_trl.make_env("meet"), "agents", "random")
    random = marl_trl.evaluate(uniform, "meet", episodes=200, seed=result.heldout["seed"])
    print(f"VDN {result.eval_return:.3f}, random {random['mean']:.3f} on the same 200 episodes")
    return {"trained": result.eval_return, "random": random["mean"]}


if __name__ == "__main__":
    main()
