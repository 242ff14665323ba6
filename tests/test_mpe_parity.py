"""Step-for-step parity of the numpy MPE cores with the installed mpe2 (``simple_spread_v4``/``simple_tag_v4`` on
mpe2 1.2, resolved through :func:`marl_trl.mpe2_module`), default and with every mpe2 1.2 option.

For every configuration, mpe2 is reset ``K`` times with different seeds; each episode's initial world state
(agent and landmark positions, velocities) is copied into row ``k`` of one batched core. The core then steps all
rows at once and mpe2 replays the same (seeded) random actions episode by episode until its episode ends.
Observations, rewards, terminations, truncations and the global state must agree to ``ATOL`` at every step, and the
world positions and velocities to ``WORLD_ATOL`` (float64 against float64). The global state is compared with the
concatenation of mpe2's *full* observations (a default ``Scenario`` observing mpe2's world), since ours stays the full
world under partial observability; without partial observability that is exactly mpe2's ``state()``, checked too.
A failure names the episode, the step (0 = right after reset) and the agent.
"""

from __future__ import annotations

import numpy as np
import pytest
from marl_trl.envs.core.simple_spread import SimpleSpread
from marl_trl.envs.core.simple_tag import SimpleTag

from marl_trl import mpe2_module

K = 24  #: episodes per configuration (rows of the batched core)
T = 25  #: steps per episode (max_cycles, unless a configuration sets its own)
ATOL = 1e-5  #: observations, rewards and states (mpe2 casts observations to float32)
WORLD_ATOL = 1e-9  #: positions and velocities (both sides float64)


def spread(id, stage=None, start=None, **kw):
    return pytest.param("spread", kw, stage, start, id=f"spread-{id}")


def tag(id, stage=None, start=None, **kw):
    return pytest.param("tag", kw, stage, start, id=f"tag-{id}")


CONFIGS = [
    spread("N3-discrete", N=3, local_ratio=0.5),
    spread("N3-continuous", N=3, local_ratio=0.5, continuous_actions=True),
    spread("N4-discrete", N=4, local_ratio=0.25),
    spread("agent-neighbors-1", num_agent_neighbors=1),
    spread("landmark-neighbors-2", num_landmark_neighbors=2),
    spread("radius-0.8-compact", radius=0.8),
    spread("radius-0.8-masked", radius=0.8, knn_mode="masked"),
    spread("neighbors-masked", num_agent_neighbors=1, num_landmark_neighbors=1, knn_mode="masked"),
    spread("N4-k2-r0.8-masked", N=4, num_agent_neighbors=2, radius=0.8, knn_mode="masked"),
    spread("N4-k2-l3-r1.2-compact-continuous", N=4, num_agent_neighbors=2, num_landmark_neighbors=3, radius=1.2,
           continuous_actions=True),
    spread("curriculum-stage0", stage=0, curriculum=True),
    spread("curriculum-stage1", stage=1, curriculum=True),
    spread("terminate-on-success", start="success", terminate_on_success=True),
    spread("success-on-last-cycle", start="success", terminate_on_success=True, max_cycles=1),
    spread("no-dynamic-rescaling", dynamic_rescaling=False),
    tag("1v3-discrete"),
    tag("1v3-continuous", continuous_actions=True),
    tag("2v2-1obstacle-discrete", num_good=2, num_adversaries=2, num_obstacles=1),
    tag("agent-neighbors-2", num_agent_neighbors=2),
    tag("2v3-landmark-neighbors-1", num_good=2, num_landmark_neighbors=1),
    tag("2v3-radius-0.8-compact", num_good=2, radius=0.8),
    tag("2v3-radius-0.8-masked", num_good=2, radius=0.8, knn_mode="masked"),
    tag("2v3-k2-masked", num_good=2, num_agent_neighbors=2, knn_mode="masked"),
    tag("2v3-k3-l1-r1.0-compact-continuous", num_good=2, num_agent_neighbors=3, num_landmark_neighbors=1,
        radius=1.0, continuous_actions=True),
    tag("curriculum-stage0", stage=0, curriculum=True),
    tag("curriculum-stage1-continuous", stage=1, curriculum=True, continuous_actions=True),
    tag("terminate-on-success", start="success", terminate_on_success=True),
    tag("2v3-success-on-last-cycle", start="success", num_good=2, terminate_on_success=True, max_cycles=1),
]


def make_pair(kind: str, kw: dict, stage: int | None):
    """(mpe2 parallel env, our core with K rows) for one configuration, both at curriculum ``stage``."""
    kw = {"max_cycles": T, **kw}
    if kind == "spread":
        env, core = mpe2_module("simple_spread").parallel_env(**kw), SimpleSpread(num_envs=K, seed=0, **kw)
    else:
        env, core = mpe2_module("simple_tag").parallel_env(**kw), SimpleTag(num_envs=K, seed=0, **kw)
    if stage is not None:
        scenario = env.unwrapped.scenario
        if hasattr(type(scenario), "__mro__") and isinstance(getattr(type(scenario), "curriculum_stage", None),
                                                              property):
            # mpe2 1.2.0's BaseScenario.curriculum_stage is a property whose setter does nothing, so its
            # set_curriculum_stage() cannot leave stage 0. A subclass with a plain attribute restores the documented
            # behaviour; the stages' effects are then mpe2's own reward and reset_world code.
            scenario.__class__ = type(type(scenario).__name__, (type(scenario),), {"curriculum_stage": 0})
        env.unwrapped.set_curriculum_stage(stage)
        assert env.unwrapped.curriculum_stage == stage
        core.set_curriculum_stage(stage)
        core.reset()  # simple_tag's stage takes effect at a row's reset, as in mpe2
    return env, core


def start_episode(env, kind: str, start: str | None, seed: int, k: int):
    """Reset mpe2 with ``seed``; for ``start="success"``, move every other episode next to success (spread: agents
    within 0.05 of their landmarks; tag: each prey 0.1 from an adversary), the same way on every call."""
    obs, _ = env.reset(seed=seed)
    if start != "success" or k % 2:
        return obs
    world, rng = env.unwrapped.world, np.random.default_rng(k)
    agents = world.agents
    if kind == "spread":
        for agent, landmark in zip(agents, world.landmarks):
            agent.state.p_pos = landmark.state.p_pos + rng.uniform(-0.035, 0.035, 2)
    else:
        adversaries = [a for a in agents if a.adversary]
        for i, prey in enumerate(a for a in agents if not a.adversary):
            angle = rng.uniform(0, 2 * np.pi)
            prey.state.p_pos = adversaries[i % len(adversaries)].state.p_pos + 0.1 * np.array([np.cos(angle),
                                                                                                np.sin(angle)])
    raw = env.unwrapped
    return {a: raw.observe(a) for a in env.agents}


def by_agent(core, per_group: dict) -> np.ndarray:
    """``[B, n_agents, ...]`` in mpe2's agent order from ``{group: [B, n_group, ...]}``."""
    return np.concatenate([per_group[g] for g in core.groups], axis=1)


def world_arrays(raw) -> tuple[np.ndarray, np.ndarray]:
    world = raw.world
    pos = np.array([e.state.p_pos for e in world.entities], dtype=np.float64)  # [E, 2]
    vel = np.array([a.state.p_vel for a in world.agents], dtype=np.float64)  # [n, 2]
    return pos, vel


def full_state(raw, full_scenario) -> np.ndarray:
    """mpe2's ``state()`` as it is without partial observability: every agent's full observation, concatenated."""
    return np.concatenate([full_scenario.observation(a, raw.world).astype(np.float32) for a in raw.world.agents])


def assert_close(what: str, ours, theirs, lengths, atol: float, agents=None, first_step: int = 0):
    """``ours``/``theirs`` are ``[K, steps, ...]`` (``[K, steps, n_agents, ...]`` when ``agents`` is given); index
    ``t`` on the step axis is step ``first_step + t``; episode ``k`` is compared on its first ``lengths[k]`` entries."""
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    assert ours.shape == theirs.shape, f"{what}: shape {ours.shape} (ours) vs {theirs.shape} (mpe2)"
    lead = 3 if agents is not None else 2
    err = np.abs(ours - theirs).reshape(*ours.shape[:lead], -1)
    valid = np.arange(ours.shape[1])[None, :] < np.asarray(lengths)[:, None]  # [K, steps]
    bad = ~(err <= atol).all(axis=-1)  # NaN counts as a mismatch
    bad &= valid.reshape(*valid.shape, *([1] * (lead - 2)))
    if bad.any():
        k, t, *rest = np.argwhere(bad)[0]
        who = f", agent {agents[rest[0]]}" if agents is not None else ""
        sel = (k, t, *rest)
        raise AssertionError(
            f"{what} differs in episode {k}, step {first_step + t}{who} (max abs err {err[sel].max():.3g} > {atol}):\n"
            f"  ours: {ours[sel].ravel()}\n  mpe2: {theirs[sel].ravel()}")


def pad(episodes: list[np.ndarray], length: int) -> np.ndarray:
    """Stack ragged ``[steps_k, ...]`` episodes into ``[K, length, ...]``, NaN past each episode's end."""
    out = np.full((len(episodes), length, *episodes[0].shape[1:]), np.nan)
    for k, ep in enumerate(episodes):
        out[k, : len(ep)] = ep
    return out


@pytest.mark.parametrize("kind,kw,stage,start", CONFIGS)
def test_parity_with_mpe2(kind, kw, stage, start):
    env, core = make_pair(kind, kw, stage)
    raw = env.unwrapped
    steps = kw.get("max_cycles", T)
    agents = list(env.possible_agents)
    assert core.agents == agents
    assert [core.groups[g].obs_dim for g, i in _groups_of(core)] == [env.observation_space(a).shape[0]
                                                                     for a in agents]
    assert core.state_dim == full_state(raw, type(raw.scenario)()).shape[0]
    n = len(agents)
    continuous = kw.get("continuous_actions", False)
    seeds = [1000 + k for k in range(K)]
    full_scenario = type(raw.scenario)()  # default options: the full observation

    # --- copy every episode's initial world state into its row
    state = core.get_state()
    for k, s in enumerate(seeds):
        start_episode(env, kind, start, s, k)
        state["pos"][k], state["vel"][k] = world_arrays(raw)
    core.set_state(state)

    rng = np.random.default_rng(123)
    if continuous:  # include out-of-range values: both sides clip to [0, 1]
        actions = rng.uniform(-0.25, 1.25, size=(steps, K, n, 5)).astype(np.float32)
    else:
        actions = rng.integers(0, 5, size=(steps, K, n))
    if start == "success":  # mostly stand still, so that a success start stays one
        actions = np.where(rng.random(actions.shape[:3] + (1,) * continuous) < 0.8, 0, actions)

    # --- ours: all K episodes at once, for the full length
    starts = np.cumsum([0] + [info.n_agents for info in core.groups.values()])
    obs_t = [core.observe()]
    state_t = [core.global_state()]
    pos_t, vel_t = [core.pos.copy()], [core.vel.copy()]
    rew_t, term_t, trunc_t = [], [], []
    for t in range(steps):
        act = {g: actions[t][:, starts[i]:starts[i + 1]] for i, g in enumerate(core.groups)}
        out = core.step(act)
        obs_t.append(out.obs)
        rew_t.append(by_agent(core, out.rewards))
        term_t.append(out.terminated)
        trunc_t.append(out.truncated)
        state_t.append(core.global_state())
        pos_t.append(core.pos.copy())
        vel_t.append(core.vel.copy())
    ours = {
        "obs": {a: np.stack([o[g][:, i] for o in obs_t], axis=1)  # [K, T+1, obs_dim]
                for g, info in core.groups.items() for i, a in enumerate(info.agents)},
        "state": np.stack(state_t, axis=1),  # [K, T+1, state_dim]
        "pos": np.stack(pos_t, axis=1), "vel": np.stack(vel_t, axis=1),  # [K, T+1, E|n, 2]
        "reward": np.stack(rew_t, axis=1),  # [K, T, n]
        "terminated": np.repeat(np.stack(term_t, axis=1)[..., None], n, axis=2),  # [K, T, n]
        "truncated": np.repeat(np.stack(trunc_t, axis=1)[..., None], n, axis=2),
    }

    # --- mpe2: episode by episode, until it ends
    per_ep = {key: [] for key in ("obs", "state", "full_state", "pos", "vel", "reward", "terminated", "truncated")}
    for k, s in enumerate(seeds):
        obs = start_episode(env, kind, start, s, k)
        ep = {key: [] for key in per_ep}

        def record(obs, ep=ep):
            ep["obs"].append(obs)
            if core.visibility.full:  # mpe2's state() is then the full one: one computation serves both
                ep["state"].append(raw.state())
                ep["full_state"].append(ep["state"][-1])
            else:
                ep["state"].append(np.zeros(1))  # the partial observations' concatenation: not compared
                ep["full_state"].append(full_state(raw, full_scenario))
            p, v = world_arrays(raw)
            ep["pos"].append(p)
            ep["vel"].append(v)

        record(obs)
        for t in range(steps):
            if continuous:  # what mpe2's ClipOutOfBoundsWrapper does, without its warning
                act = {a: np.clip(actions[t, k, i], 0.0, 1.0) for i, a in enumerate(agents)}
            else:
                act = {a: int(actions[t, k, i]) for i, a in enumerate(agents)}
            obs, rew, term, trunc, _ = env.step(act)
            record(obs)
            ep["reward"].append([rew[a] for a in agents])
            ep["terminated"].append([term[a] for a in agents])
            ep["truncated"].append([trunc[a] for a in agents])
            if not env.agents:
                break
        ep["obs"] = {a: [o[a] for o in ep["obs"]] for a in agents}
        for key in per_ep:
            per_ep[key].append(ep[key] if key == "obs" else np.array(ep[key], dtype=np.float64))
    lengths = np.array([len(r) for r in per_ep["reward"]])  # steps each mpe2 episode lasted
    theirs = {key: pad(v, steps + (key not in ("reward", "terminated", "truncated")))
              for key, v in per_ep.items() if key != "obs"}
    theirs["obs"] = {a: pad([np.array(ep[a], np.float64) for ep in per_ep["obs"]], steps + 1) for a in agents}
    last_term = np.array([ep[-1].all() for ep in per_ep["terminated"]])  # [K]: how each mpe2 episode ended
    last_trunc = np.array([ep[-1].all() for ep in per_ep["truncated"]])

    # --- compare
    assert_close("positions", ours["pos"], theirs["pos"], lengths + 1, WORLD_ATOL)
    assert_close("velocities", ours["vel"], theirs["vel"], lengths + 1, WORLD_ATOL)
    for a in agents:
        assert_close(f"observation of {a}", ours["obs"][a], theirs["obs"][a], lengths + 1, ATOL)
    assert_close("reward", ours["reward"], theirs["reward"], lengths, ATOL, agents, first_step=1)
    assert_close("global state vs mpe2's full observations", ours["state"], theirs["full_state"], lengths + 1, ATOL)
    if core.visibility.full:
        assert_close("global state vs mpe2 state()", ours["state"], theirs["state"], lengths + 1, ATOL)
    for key in ("terminated", "truncated"):
        mismatch = (ours[key] != theirs[key]) & (np.arange(steps)[None, :, None] < lengths[:, None, None])
        if mismatch.any():
            k, t, i = np.argwhere(mismatch)[0]
            raise AssertionError(f"{key} differs in episode {k}, step {t + 1}, agent {agents[i]}: "
                                 f"ours {ours[key][k, t, i]}, mpe2 {theirs[key][k, t, i]}")
    assert (last_term | last_trunc).all(), "every mpe2 episode ends"
    if kw.get("terminate_on_success"):  # the configuration exercises what it names
        assert last_term.any(), "no episode terminated on success"
        if steps == 1:  # success on the last allowed cycle is a termination, not a truncation (mpe2 1.2)
            assert last_term[::2].all() and not last_trunc[::2].any()
    else:
        assert (lengths == steps).all() and last_trunc.all()


def _groups_of(core):
    """``(group, index)`` of every agent, in mpe2's agent order."""
    return [(g, i) for g, info in core.groups.items() for i in range(info.n_agents)]


def test_curriculum_changes_what_it_names():
    """Stage 0 of simple_spread has no collision term; simple_tag's stage 0 halves the prey's speed at reset."""
    lazy = SimpleSpread(num_envs=8, seed=0, curriculum=True)
    strict = SimpleSpread(num_envs=8, seed=0, curriculum=True)
    strict.set_curriculum_stage(1)
    for core in (lazy, strict):
        core.pos[:, :3] = [[0.0, 0.0], [0.1, 0.0], [2.0, 2.0]]  # agents 0 and 1 overlap
    r0 = lazy.step({"agents": np.zeros((8, 3), np.int64)}).rewards["agents"]
    r1 = strict.step({"agents": np.zeros((8, 3), np.int64)}).rewards["agents"]
    np.testing.assert_allclose(r1[:, :2], r0[:, :2] - 0.5)  # local_ratio 0.5 times one collision
    np.testing.assert_array_equal(r1[:, 2], r0[:, 2])
    tag_core = SimpleTag(num_envs=4, seed=0, curriculum=True)
    assert tag_core.prey_speed_factor.tolist() == [0.5] * 4
    tag_core.advance_curriculum()
    assert tag_core.prey_speed_factor.tolist() == [0.5] * 4, "a stage takes effect at the next reset"
    tag_core.reset(np.array([True, False, False, False]))
    assert tag_core.prey_speed_factor.tolist() == [0.75, 0.5, 0.5, 0.5]
    assert tag_core.advance_curriculum() == 2 and tag_core.advance_curriculum() == 2  # no-op at the last stage
