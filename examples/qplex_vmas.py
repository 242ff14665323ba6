"""QPLEX on a TorchRL ``VmasEnv`` in a hand-written TorchRL loop: no ``marl_trl.train``, only marl-trl's pieces.

    python examples/qplex_vmas.py --iterations 50

The pieces: :func:`marl_trl.nn.make_q_policy` (per-agent Q-network, greedy ``QValueModule`` wired to the per-agent
action spec, ``EGreedyModule``), :class:`marl_trl.nn.QPLEXMixer` and :class:`marl_trl.objectives.QPLEXLoss`;
:class:`marl_trl.transforms.TeamReward` gives the team reward the loss reads. VMAS has no global state, so the mixer
reads the agents' joint observation. The rest is stock TorchRL.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv, VmasEnv
from torchrl.objectives import SoftUpdate

from marl_trl import default_config
from marl_trl.nn import QPLEXMixer, make_q_policy
from marl_trl.objectives import QPLEXLoss
from marl_trl.transforms import TeamReward


def main(iterations: int = 50, num_envs: int = 32, seed: int = 0) -> tuple[float, float]:
    """Train; return the loss on the first collected batch before and after training (it falls as the networks fit)."""
    torch.manual_seed(seed)
    env = TransformedEnv(VmasEnv("navigation", num_envs=num_envs, continuous_actions=False, max_steps=50, seed=seed),
                         TeamReward("agents"))
    n_agents, obs_dim = env.full_observation_spec_unbatched["agents", "observation"].shape
    n_actions = env.full_action_spec_unbatched["agents", "action"].space.n
    cfg = default_config("qplex", eps_anneal_frames=20_000, hidden_sizes=(64, 64))
    policy, egreedy = make_q_policy(env, "agents", cfg)
    loss = QPLEXLoss(policy[0], QPLEXMixer(n_agents * obs_dim, n_agents, n_actions, embed_dim=32), n_actions)
    loss.set_keys(state=("agents", "observation"))  # no "state" in VMAS: the joint observation
    loss.make_value_estimator(gamma=0.9)
    updater, optimizer = SoftUpdate(loss, tau=0.02), torch.optim.Adam(loss.parameters(), lr=1e-3)
    collector = Collector(env, TensorDictSequential(policy, egreedy), frames_per_batch=num_envs * 10,
                          total_frames=iterations * num_envs * 10, auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(50_000), batch_size=256)
    probe = None
    for i, batch in enumerate(collector):
        data = batch.reshape(-1).exclude(("agents", "action_value"), ("agents", "chosen_action_value"))
        if probe is None:
            probe = data.clone()
            with torch.no_grad():
                before = loss(probe.clone())["loss"].item()
        buffer.extend(data)
        for _ in range(8):
            value = loss(buffer.sample())["loss"]
            optimizer.zero_grad()
            value.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
            optimizer.step()
            updater.step()
        egreedy.step(batch.numel())
        if i % 10 == 0:
            print(f"iter {i:3d}  loss {value.item():.4f}  eps {float(egreedy.eps):.2f}  "
                  f"reward {batch['next', 'reward'].mean().item():.4f}")
    collector.shutdown()
    with torch.no_grad():
        after = loss(probe.clone())["loss"].item()
    print(f"loss on the first batch {before:.4f} -> {after:.4f}")
    return before, after


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.iterations, args.num_envs, args.seed)
