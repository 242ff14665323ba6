"""``make demo``: a short batched-rollout table of every registered env, then the headline preset — MAPPO on
navigation with ``observe_agents=True``, the best figure of ``presets.toml`` — trained from its defaults and scored
on 2,000 held-out episodes against random and oracle on the same episodes.
"""

from __future__ import annotations

import time
from pathlib import Path

from .presets import get_preset

#: the preset the demo trains (the best measured one)
DEMO_PRESET = "mappo-navigation-observe_agents"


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


def run_demo(frames: int | None = None, log_dir: str | None = None) -> None:
    import marl_trl

    preset = get_preset(DEMO_PRESET)
    print("Batched rollouts, random policy, 1024 envs per batch:")
    for name, sps in rollout_table():
        print(f"  {name:14s} {sps:>12,.0f} env-steps/s")
    kwargs = ", ".join(f"{k}={v}" for k, v in preset.env_kwargs.items())
    budget = frames or preset.run_settings()["total_frames"]
    print(f"\nTraining the headline preset {preset.name!r}: {preset.algorithm} on {preset.env} ({kwargs}), "
          f"{budget:,} frames, its defaults.\n  preset figure: {preset.result.get('figure')} "
          f"[{preset.result.get('protocol')}]")
    result = marl_trl.train(preset.algorithm, env=preset.env, env_kwargs=preset.env_kwargs, total_frames=frames,
                            seed=0, log_dir=log_dir)
    last, held = result.history[-1], result.heldout
    print(f"\nheld-out greedy return : {result.eval_return:.2f} ± {result.eval_std:.2f} ({held['episodes']:,} "
          f"episodes, seed {held['seed']}, never seen in training)")
    print(f"same episodes          : random {held['random']:.2f}, oracle {held['oracle']:.2f}")
    print(f"normalized score       : {result.normalized_score:.3f} (0 = random, 1 = oracle; paired)")
    print(f"frames / wall time     : {last['frames']:,} in {last['wall_time']:.0f} s")
    out = Path(result.log_dir)
    print(f"checkpoint             : {result.checkpoint}")
    print(f"CSV logs               : {out / 'logs' / 'scalars'}")
    print(f"learning curve         : {out / 'learning_curve.png'}")
