"""Measured training recipes: plain data, one home for the settings the benchmarks, the demo and the learning tests
run with (each figure below was measured on this project's 2-core CPU machine; the benchmark scripts and the README
give the runs). A recipe is a dict of ``marl_trl.train`` keywords (run settings and config overrides).

>>> sorted(RECIPES)
['ddpg_fast', 'ppo_fast', 'value_navigation']
>>> RECIPES["ppo_fast"]["frames_per_batch"]
2400
"""

from __future__ import annotations

__all__ = ["RECIPES"]

RECIPES: dict[str, dict] = {
    # MAPPO/IPPO on the 25-step particle envs. Navigation, seed 0, final greedy score at 240k frames: 6,000-frame
    # batches in 1,000-frame minibatches at lr 1e-3 with the paper's gamma 0.99 / lambda 0.95 / value clipping 0.36;
    # gamma = lambda = 0.9: 0.45; without value clipping: 0.47; 2,400-frame batches in 3 minibatches: 0.48; lr 3e-3:
    # 0.51 (benchmarks/train_actor_critic.py).
    "ppo_fast": dict(num_envs=96, frames_per_batch=2400, minibatch_size=800, lr=3e-3, gamma=0.9, gae_lambda=0.9,
                     clip_value=False),
    # MADDPG: lr 1e-3 (0.01 saturates the actor), 30 updates of 1024 per 1,000 frames (10: 0.47 at 200k frames,
    # 30: 0.56).
    "ddpg_fast": dict(num_envs=40, frames_per_batch=1000, updates_per_batch=30, lr=1e-3, buffer_size=200_000,
                      sigma_anneal_frames=150_000),
    # IQL/VDN/QMIX on navigation (seed 0, 150-300k frames): gamma 0.9-0.97 with lr 1e-3, batch 512 and 128x128
    # agent nets beat the pymarl-like defaults (gamma 0.99, lr 5e-4, batch 128, 64x64: score 0.38-0.42 at 150-250k
    # frames) (benchmarks/train_value_decomposition.py; the demo's run).
    "value_navigation": dict(num_envs=64, frames_per_batch=1024, gamma=0.97, lr=1e-3, batch_size=512,
                             hidden_sizes=(128, 128)),
}
