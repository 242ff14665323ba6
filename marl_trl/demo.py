"""``make demo``: a short batched-rollout table of every registered env, then QMIX trained on navigation.

The training budget finishes in about three minutes on a 2-core CPU.
"""

from __future__ import annotations

import time
from pathlib import Path

from .presets import RECIPES

#: frames and overrides of the demo run (also the CLI's default for ``train qmix --env navigation``); the overrides
#: are the navigation settings of benchmarks/train_value_decomposition.py
DEMO_FRAMES = 150_000
DEMO_OVERRIDES: dict = {k: v for k, v in RECIPES["value_navigation"].items() if k != "num_envs"}


def rollout_table(num_envs: int = 1024, steps: int = 50) -> list[tuple[str, float]]:
    """Env-steps/s of every registered env with a random policy through ``EnvBase.rollout``."""
    import marl_trl

    rows = []
    for name in marl_trl.list_envs():
        env = marl_trl.make_env(name, num_envs=num_envs, seed=0)
        env.rollout(2, break_when_any_done=False)
        start = time.perf_counter()
        env.rollout(steps, break_when_any_done=False)
        rows.append((name, num_envs * steps / (time.perf_counter() - start)))
    return rows


def run_demo(frames: int | None = None, log_dir: str = "runs/demo-qmix-navigation") -> None:
    import marl_trl

    print("Batched rollouts, random policy, 1024 envs per batch:")
    for name, sps in rollout_table():
        print(f"  {name:14s} {sps:>12,.0f} env-steps/s")
    print(f"\nTraining QMIX on navigation (3 agents, 3 landmarks) for {frames or DEMO_FRAMES:,} frames ...")
    result = marl_trl.train("qmix", env="navigation", total_frames=frames or DEMO_FRAMES, seed=0,
                            log_dir=log_dir, **DEMO_OVERRIDES)
    last = result.history[-1]
    print(f"\nfinal greedy eval return : {result.eval_return:.2f} ± {result.eval_std:.2f} (100 episodes, seed 123)")
    print(f"normalized score         : {result.normalized_score:.3f} (0 = random, 1 = oracle)")
    print(f"frames / wall time       : {last['frames']:,} in {last['wall_time']:.0f} s")
    out = Path(log_dir)
    print(f"checkpoint               : {result.checkpoint}")
    print(f"CSV logs                 : {out / 'logs' / 'scalars'}")
    print(f"learning curve           : {out / 'learning_curve.png'}")
