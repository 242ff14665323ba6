"""One peer run, inside the venv of its system (``run.py`` calls it): train ALGORITHM on the VMAS TASK for about
FRAMES frames with SEED, evaluate, and write one JSON object to ``--out``. Only the standard library is imported at
the top: each system imports its own torch stack (BenchMARL's venv has TorchRL 0.11, ours 0.15).

    <venv>/bin/python benchmarks/peers/systems.py benchmarl mappo navigation --frames 6000 --out result.json \\
        --task-kwargs '{"max_steps": 100, "n_agents": 3}'

- ``benchmarl``: ``benchmarl.experiment.Experiment`` with the default yaml configs of the algorithm, the task, the
  experiment and the MLP model; overridden: ``max_n_frames``, the seed, the devices (CPU) and the evaluation
  (``evaluation_interval`` = the run's frames: once after the first iteration and once at the end;
  ``evaluation_episodes``; ``render=False``; ``loggers=["csv"]`` into the run folder, no wandb).
- ``torchrl``: TorchRL's ``sota-implementations/multiagent`` script as installed by the torchrl wheel, with the
  yaml configs of a checkout (``--torchrl-source``: the wheel has the scripts but not their configs) and hydra
  overrides for frames, seed, task and evaluation; no evaluation video (see :func:`torchrl`).
- ``ours``: ``marl_trl.train(algorithm, env=VmasEnv(...), total_frames=..., seed=...)`` with its defaults.

``return`` is the mean episode return (the agents' mean reward summed over an episode) of the greedy policy on the
first episode of every row of a ``VmasEnv`` of ``--eval-episodes`` rows seeded ``--eval-seed`` (:func:`shared_eval`):
the same episodes for BenchMARL and ours (``eval_fingerprint``, the sum of their initial observations, shows it).
TorchRL's scripts keep their policy to themselves: their ``return`` is their own last evaluation (as many episodes,
on their test env seeded with the training seed, whose state training has moved on). ``own_return`` is each
system's own final evaluation: BenchMARL's on its test env (seeded with the training seed), ours on the same
episodes as ``return`` but counting the first ``--eval-episodes`` episodes to end (on balance, where episodes end
early, a row's second episode can replace another row's first). Every system counts whole batches: ``frames`` is
the run's frames rounded up to its batch (BenchMARL 6,000, TorchRL 60,000 or the frames if fewer, ours 3,200 for
MAPPO, 1,000 for QMIX).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

SCRIPTS = {"mappo": "mappo_ippo", "qmix": "qmix_vdn"}  # TorchRL's multiagent scripts (and their yaml configs)


def vmas_env(task: str, num_envs: int, continuous: bool, seed: int, kwargs: dict):
    """A VmasEnv as BenchMARL builds it (categorical actions, clamped continuous ones)."""
    from torchrl.envs.libs.vmas import VmasEnv

    return VmasEnv(task, num_envs=num_envs, continuous_actions=continuous, seed=seed, device="cpu",
                   categorical_actions=True, clamp_actions=True, **kwargs)


def first_episode_returns(reward, done):
    """``reward [E, T, n_agents, 1]``, ``done [E, T, 1]`` -> ``[E]``: the agents' mean reward summed over each row's
    first episode (a row that ends early is reset by the rollout; what follows is not counted)."""
    done = done.squeeze(-1).long()
    first = (done.cumsum(1) - done) == 0  # [E, T]: steps up to and including the first done
    return (reward.mean(dim=(-2, -1)) * first).sum(1)


def shared_eval(policy, task: str, continuous: bool, episodes: int, seed: int, kwargs: dict) -> tuple[float, float]:
    """Mean greedy return of ``policy`` on the first episode of every row of a ``VmasEnv`` of ``episodes`` rows
    seeded ``seed``, and the sum of the episodes' initial observations (equal sums: the same episodes)."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = vmas_env(task, episodes, continuous, seed, kwargs)
    env.set_seed(seed)
    td = env.reset()
    fingerprint = float(td["agents", "observation"].double().sum())
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(kwargs["max_steps"], policy, tensordict=td, auto_reset=False,
                              break_when_any_done=False)
    env.close()
    returns = first_episode_returns(rollout["next", "agents", "reward"], rollout["next", "done"])
    return returns.mean().item(), fingerprint


def last_logged(run_dir: Path, scalar: str) -> float:
    """The last value a TorchRL ``CSVLogger`` under ``run_dir`` logged for ``scalar``."""
    csv = next(Path(run_dir).glob(f"**/{scalar}.csv"))
    return float(csv.read_text().split()[-1].split(",")[1])


def benchmarl(args) -> dict:
    import benchmarl as bm
    from benchmarl.algorithms import MappoConfig, QmixConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    task = getattr(VmasTask, args.task.upper()).get_from_yaml()
    if dict(task.config) != args.task_kwargs:
        raise SystemExit(f"BenchMARL's {args.task} config {dict(task.config)} differs from run.py's TASKS "
                         f"{args.task_kwargs}: update TASKS")
    algorithm = {"mappo": MappoConfig, "qmix": QmixConfig}[args.algorithm].get_from_yaml()
    cfg = ExperimentConfig.get_from_yaml()
    fpb = cfg.collected_frames_per_batch(algorithm.on_policy())
    cfg.max_n_frames = args.frames
    cfg.evaluation_interval = -(-args.frames // fpb) * fpb  # a multiple of the batch, as BenchMARL requires
    cfg.evaluation_episodes, cfg.render, cfg.loggers = args.eval_episodes, False, ["csv"]
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.save_folder = str(args.run_dir)
    start = time.perf_counter()
    experiment = Experiment(task=task, algorithm_config=algorithm, model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=args.seed, config=cfg)
    experiment.run()
    wall = time.perf_counter() - start
    ret, fingerprint = shared_eval(experiment.policy, args.task, experiment.continuous_actions, args.eval_episodes,
                                   args.eval_seed, args.task_kwargs)
    return {"frames": experiment.total_frames, "wall_s": wall, "return": ret,
            "own_return": last_logged(args.run_dir, "eval_reward_episode_reward_mean"), "same_episodes": True,
            "eval_fingerprint": fingerprint, "versions": {"benchmarl": bm.__version__}}


def torchrl(args) -> dict:
    import runpy

    import numpy as np
    import torchrl as trl
    from omegaconf import OmegaConf
    from torchrl.envs.libs.vmas import VmasWrapper
    from torchrl.record.loggers.csv import CSVLogger

    script = Path(trl.__file__).resolve().parents[1] / "sota-implementations" / "multiagent" / \
        f"{SCRIPTS[args.algorithm]}.py"
    configs = Path(args.torchrl_source).resolve() / "sota-implementations" / "multiagent"
    defaults = OmegaConf.load(configs / f"{script.stem}.yaml")
    extra = dict(o.split("=", 1) for o in args.torchrl_set)
    fpb = min(args.frames, int(extra.pop("collector.frames_per_batch", defaults.collector.frames_per_batch)))
    iters = -(-args.frames // fpb)  # whole batches, rounded up as BenchMARL and ours round
    overrides = [f"seed={args.seed}", f"env.scenario_name={args.task}",
                 f"env.max_steps={args.task_kwargs['max_steps']}",
                 *(f"++env.scenario.{k}={json.dumps(v)}" for k, v in args.task_kwargs.items() if k != "max_steps"),
                 f"collector.frames_per_batch={fpb}", f"collector.n_iters={iters}",
                 f"eval.evaluation_episodes={args.eval_episodes}",
                 f"eval.evaluation_interval={max(1, iters - 1)}",  # evaluates at i % interval == 0: first and last
                 "logger.backend=csv", f"hydra.run.dir={args.run_dir}", *(f"{k}={v}" for k, v in extra.items())]
    # the evaluation's video: VMAS renders it through pyglet on a display, the CSV logger writes it with torchcodec;
    # neither is here and no figure depends on it: blank frames, not written
    VmasWrapper.render = lambda self, *a, **k: np.zeros((8, 8, 3), dtype=np.uint8)
    CSVLogger.log_video = lambda self, *a, **k: None
    sys.path.insert(0, str(script.parent))  # the script imports its utils/ package
    sys.argv = [str(script), f"--config-path={configs}", *overrides]
    start = time.perf_counter()
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as e:  # hydra exits after the run
        if e.code not in (None, 0):
            raise
    wall = time.perf_counter() - start
    own = last_logged(args.run_dir, "eval_episode_reward_mean")
    return {"frames": fpb * iters, "wall_s": wall, "return": own, "own_return": own, "same_episodes": False,
            "eval_fingerprint": None, "overrides": overrides}


def ours(args) -> dict:
    import marl_trl

    continuous = args.algorithm == "mappo"  # as BenchMARL's and TorchRL's MAPPO (continuous) and QMIX (discrete)
    num_envs = max(1, marl_trl.default_config(args.algorithm).frames_per_batch // args.task_kwargs["max_steps"])
    env = vmas_env(args.task, num_envs, continuous, args.seed, args.task_kwargs)
    eval_env = vmas_env(args.task, args.eval_episodes, continuous, args.eval_seed, args.task_kwargs)
    start = time.perf_counter()
    result = marl_trl.train(args.algorithm, env=env, total_frames=args.frames, seed=args.seed, eval_env=eval_env,
                            eval_episodes=args.eval_episodes, eval_every=args.frames, heldout_seed=args.eval_seed,
                            log_dir=False, logger=None, progress=False)
    wall = time.perf_counter() - start
    ret, fingerprint = shared_eval(result.policy, args.task, continuous, args.eval_episodes, args.eval_seed,
                                   args.task_kwargs)
    return {"frames": result.history[-1]["frames"], "wall_s": wall, "return": ret, "own_return": result.eval_return,
            "same_episodes": True, "eval_fingerprint": fingerprint, "num_envs": num_envs,
            "versions": {"marl_trl": marl_trl.__version__}}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("system", choices=["benchmarl", "torchrl", "ours"])
    ap.add_argument("algorithm", choices=list(SCRIPTS))
    ap.add_argument("task")
    ap.add_argument("--task-kwargs", type=json.loads, required=True, help="the VMAS scenario's arguments (JSON)")
    ap.add_argument("--frames", type=int, default=120_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=200)
    ap.add_argument("--eval-seed", type=int, default=1_000_003)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--run-dir", type=Path, required=True, help="where the system writes its logs")
    ap.add_argument("--torchrl-source", help="a checkout of pytorch/rl: its multiagent yaml configs")
    ap.add_argument("--torchrl-set", nargs="*", default=[], help="more hydra overrides for TorchRL's scripts")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    import numpy
    import tensordict
    import torch
    import torchrl as trl
    import vmas

    torch.set_num_threads(args.threads)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    out = {"benchmarl": benchmarl, "torchrl": torchrl, "ours": ours}[args.system](args)
    out["versions"] = {"torch": torch.__version__, "torchrl": trl.__version__, "tensordict": tensordict.__version__,
                       "vmas": vmas.__version__, "numpy": numpy.__version__, **out.get("versions", {})}
    args.out.write_text(json.dumps(out))


if __name__ == "__main__":
    main()
