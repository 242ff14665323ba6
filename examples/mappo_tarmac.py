"""MAPPO with TarMAC actors (agents that send signed messages and attend to each other's) on our navigation env, in
a hand-written TorchRL loop: no ``marl_trl.train``, only TorchRL's MAPPO loss and GAE with marl-trl's actor.

    python examples/mappo_tarmac.py --iterations 40

:func:`marl_trl.nn.make_ppo_actor` builds the stochastic actor from the env's specs and a config (here TarMAC
messages: ``comm="tarmac"``, :class:`marl_trl.nn.TarMAC`); the critic is TorchRL's centralised ``MultiAgentMLP``
and the loss TorchRL's ``MAPPOLoss`` with ``MultiAgentGAE`` advantages on each agent's own reward.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import ValueEstimators
from torchrl.objectives.multiagent import MAPPOLoss

from marl_trl import default_config, envs
from marl_trl.nn import make_ppo_actor


def greedy_return(actor, seed: int = 123, episodes: int = 64) -> float:
    """The mean team return of the greedy actor on ``episodes`` navigation episodes (the same ones on every call)."""
    env = envs.make_env("navigation", num_envs=episodes, seed=seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(env.core.max_steps, actor)
    return data["next", "agents", "reward"].mean(-2).sum(-2).mean().item()


def main(iterations: int = 40, num_envs: int = 64, seed: int = 0) -> dict:
    """Train; return the greedy return on the same evaluation episodes and the critic's loss on the first collected
    batch, each before and after training."""
    torch.manual_seed(seed)
    env = envs.make_env("navigation", num_envs=num_envs, seed=seed)
    n_agents, obs_dim = env.full_observation_spec_unbatched["agents", "observation"].shape
    actor = make_ppo_actor(env, "agents", default_config("mappo", comm="tarmac", hidden_sizes=(64, 64)))
    critic = TensorDictModule(MultiAgentMLP(obs_dim, 1, n_agents, centralized=True, share_params=True, depth=2,
                                            num_cells=64, activation_class=torch.nn.Tanh),
                              in_keys=[("agents", "observation")], out_keys=[("agents", "state_value")])
    loss = MAPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=True)
    loss.set_keys(action=("agents", "action"), sample_log_prob=("agents", "action_log_prob"),
                  value=("agents", "state_value"), reward=("agents", "reward"), done=("agents", "done"),
                  terminated=("agents", "terminated"))
    loss.make_value_estimator(ValueEstimators.MAGAE, gamma=0.9, lmbda=0.9)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
    collector = Collector(env, actor, frames_per_batch=num_envs * 25, total_frames=iterations * num_envs * 25,
                          auto_register_policy_transforms=False)
    before, probe = greedy_return(actor), None
    for i, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        data = batch.reshape(-1)
        if probe is None:  # its value targets stay those of the first critic: a fixed regression problem
            probe = data.clone()
            probe_before = loss.loss_critic(probe.clone())[0].mean().item()
        for _ in range(4):  # epochs
            for idx in torch.randperm(data.numel()).split(data.numel() // 2):  # two minibatches
                out = loss(data[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optimizer.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
                optimizer.step()
        collector.update_policy_weights_()
        if i % 10 == 0:
            print(f"iter {i:3d}  train reward per step {batch['next', 'agents', 'reward'].mean().item():.3f}")
    collector.shutdown()
    result = {"greedy_return": (before, greedy_return(actor)),
              "critic_loss": (probe_before, loss.loss_critic(probe.clone())[0].mean().item())}
    print("greedy return on the same 64 episodes: {:.2f} -> {:.2f}; critic loss on the first batch: {:.3f} -> "
          "{:.3f}".format(*result["greedy_return"], *result["critic_loss"]))
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.num_envs, args.seed)
