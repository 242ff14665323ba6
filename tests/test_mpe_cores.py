"""Unit tests of the numpy MPE cores that need no mpe2: formulas, action mapping, contacts, layouts, arguments."""

from __future__ import annotations

import numpy as np
import pytest
from marl_trl.envs.core.mpe import DISCRETE_MOVES, DT
from marl_trl.envs.core.simple_spread import SimpleSpread
from marl_trl.envs.core.simple_tag import SimpleTag, boundary_penalty


def mpe2_bound(x: float) -> float:
    """mpe2 simple_tag's ``bound`` verbatim (scalar)."""
    if x < 0.9:
        return 0
    if x < 1.0:
        return (x - 0.9) * 10
    return min(np.exp(2 * x - 2), 10)


def place(core, pos) -> None:
    """Put row 0 at ``pos [E, 2]`` with zero velocities."""
    state = core.get_state()
    state["pos"][0] = pos
    state["vel"][0] = 0.0
    core.set_state(state)


def noop(core):
    return {g: np.zeros((core.num_envs, i.n_agents), dtype=np.int64) for g, i in core.groups.items()}


def test_boundary_penalty_matches_mpe2():
    xs = np.r_[np.linspace(0.0, 4.0, 401), 0.9, 1.0, np.nextafter(0.9, 0), np.nextafter(1.0, 0), 1e3]
    with np.errstate(over="raise"):
        ours = boundary_penalty(xs)
    with np.errstate(over="ignore"):  # mpe2's own formula overflows exp at x = 1e3 (harmlessly: min(inf, 10))
        theirs = [mpe2_bound(x) for x in xs]
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=0)
    assert boundary_penalty(np.array(1e3)) == 10.0


def test_tag_collision_and_boundary_rewards():
    core = SimpleTag(num_envs=1, seed=0, num_good=2, num_adversaries=3, num_obstacles=0)
    # prey 0 caught by adversaries 0 and 1 (0.05 < 0.075 + 0.05); adversary 2 far; prey 1 free but near the edge.
    place(core, [[0.05, 0.0], [-0.05, 0.0], [0.5, 0.5], [0.0, 0.0], [0.95, -1.2]])
    out = core.step(noop(core))  # positions move with the old (zero) velocity, so they are unchanged here
    np.testing.assert_allclose(out.rewards["adversaries"], [[20.0, 20.0, 20.0]])  # shared: 2 collisions
    np.testing.assert_allclose(out.rewards["agents"], [[-20.0, -(0.5 + np.exp(0.4))]])


def test_spread_collision_reward_excludes_self():
    core = SimpleSpread(num_envs=1, seed=0, N=3, local_ratio=0.5)
    # agents 0 and 1 overlap (0.2 < 0.3); agent 2 alone; landmarks on agents 0 and 1, one unit above agent 2.
    place(core, [[0.0, 0.0], [0.2, 0.0], [2.0, 2.0], [0.0, 0.0], [0.2, 0.0], [2.0, 3.0]])
    out = core.step(noop(core))
    team = -1.0
    np.testing.assert_allclose(out.rewards["agents"], [[0.5 * team - 0.5, 0.5 * team - 0.5, 0.5 * team]])
    # the contact pushed agents 0 and 1 apart, symmetrically; agent 2 felt (almost) nothing.
    vel = core.vel[0]
    assert vel[0, 0] < 0 < vel[1, 0] and np.isclose(vel[0, 0], -vel[1, 0])
    assert np.abs(vel[2]).max() < 1e-12


@pytest.mark.parametrize("action", range(5))
def test_discrete_action_mapping_and_integration_order(action):
    core = SimpleSpread(num_envs=1, seed=0, N=2)
    place(core, [[-2.0, -2.0], [2.0, 2.0], [0.0, 5.0], [5.0, 0.0]])
    acts = {"agents": np.array([[action, 0]])}
    core.step(acts)
    # position moves with the old velocity first (zero), then the velocity takes the force accel * move * dt.
    np.testing.assert_allclose(core.pos[0, 0], [-2.0, -2.0], atol=0)
    np.testing.assert_allclose(core.vel[0, 0], DISCRETE_MOVES[action] * 5.0 * DT, atol=1e-15)
    v1 = core.vel[0, 0].copy()
    core.step(acts)
    np.testing.assert_allclose(core.pos[0, 0], np.array([-2.0, -2.0]) + v1 * DT, atol=1e-15)
    np.testing.assert_allclose(core.vel[0, 0], v1 * 0.75 + DISCRETE_MOVES[action] * 5.0 * DT, atol=1e-15)


def test_continuous_action_mapping_and_clipping():
    core = SimpleTag(num_envs=1, seed=0, continuous_actions=True, num_obstacles=0)
    place(core, [[-3.0, 0.0], [0.0, 3.0], [3.0, 0.0], [0.0, -3.0]])
    a = np.zeros((1, 4, 5))
    a[0, 0] = [0.7, 0.2, 0.9, 0.4, 0.1]  # force (0.9 - 0.2, 0.1 - 0.4) * accel 3; a[0] is unused
    a[0, 3] = [5.0, -1.0, 2.0, 0.0, 0.0]  # clipped to [1, 0, 1, 0, 0]: force (1, 0) * accel 4
    core.step({"adversaries": a[:, :3], "agents": a[:, 3:]})
    np.testing.assert_allclose(core.vel[0, 0], np.array([0.7, -0.3]) * 3.0 * DT, atol=1e-15)
    np.testing.assert_allclose(core.vel[0, 3], np.array([1.0, 0.0]) * 4.0 * DT, atol=1e-15)
    np.testing.assert_allclose(core.vel[0, 1:3], 0.0, atol=1e-15)


def test_speed_is_clipped_to_max_speed():
    core = SimpleTag(num_envs=3, seed=0, continuous_actions=True, num_obstacles=0, max_cycles=60)
    a = np.zeros((3, 4, 5))
    a[..., 2] = 1.0  # full +x
    a[..., 4] = 1.0  # full +y
    speeds = []
    for _ in range(60):
        core.step({"adversaries": a[:, :3], "agents": a[:, 3:]})
        speeds.append(np.sqrt((core.vel ** 2).sum(-1)))
    speeds = np.array(speeds)  # [T, B, n]
    limit = np.array([1.0, 1.0, 1.0, 1.3])
    assert (speeds <= limit + 1e-12).all()
    np.testing.assert_allclose(speeds[-1], np.broadcast_to(limit, (3, 4)), rtol=1e-6)  # they reach it


def test_obstacles_are_immovable_and_push_back():
    core = SimpleTag(num_envs=1, seed=0, continuous_actions=True, num_good=1, num_adversaries=1, num_obstacles=1,
                     max_cycles=50)
    place(core, [[-0.6, 0.0], [3.0, 3.0], [0.0, 0.0]])  # adversary left of the obstacle, prey far away
    a = np.zeros((1, 1, 5))
    a[0, 0, 2] = 1.0  # push +x, into the obstacle
    for _ in range(50):
        core.step({"adversaries": a, "agents": np.zeros((1, 1, 5))})
        np.testing.assert_array_equal(core.pos[0, 2], [0.0, 0.0])
    # it rests against the obstacle: a little inside contact distance 0.275, nowhere near through it.
    assert 0.2 < -core.pos[0, 0, 0] < 0.3 and abs(core.pos[0, 0, 1]) < 1e-9


def test_spread_observation_layout():
    core = SimpleSpread(num_envs=5, seed=3, N=3)
    rng = np.random.default_rng(0)
    state = core.get_state()
    state["vel"] = rng.normal(size=state["vel"].shape)
    core.set_state(state)
    obs = core.observe()["agents"]  # [5, 3, 18]
    pos, vel = core.pos, core.vel
    for i in range(3):
        others = [j for j in range(3) if j != i]
        expect = np.concatenate([vel[:, i], pos[:, i], (pos[:, 3:] - pos[:, i:i + 1]).reshape(5, -1),
                                 (pos[:, others] - pos[:, i:i + 1]).reshape(5, -1), np.zeros((5, 4))], axis=1)
        np.testing.assert_array_equal(obs[:, i], expect)
    np.testing.assert_array_equal(core.global_state(), obs.reshape(5, -1))


def test_tag_observation_layout():
    core = SimpleTag(num_envs=4, seed=1, num_good=2, num_adversaries=2, num_obstacles=3)
    rng = np.random.default_rng(0)
    state = core.get_state()
    state["vel"] = rng.normal(size=state["vel"].shape)
    core.set_state(state)
    obs = core.observe()
    pos, vel = core.pos, core.vel
    rows = []
    for i in range(4):
        others = [j for j in range(4) if j != i]
        rows.append(np.concatenate([vel[:, i], pos[:, i], (pos[:, 4:] - pos[:, i:i + 1]).reshape(4, -1),
                                    (pos[:, others] - pos[:, i:i + 1]).reshape(4, -1),
                                    vel[:, [j for j in (2, 3) if j != i]].reshape(4, -1)], axis=1))
    assert obs["adversaries"].shape == (4, 2, 20) and obs["agents"].shape == (4, 2, 18)
    for i in range(2):
        np.testing.assert_array_equal(obs["adversaries"][:, i], rows[i])
        np.testing.assert_array_equal(obs["agents"][:, i], rows[2 + i])
    np.testing.assert_array_equal(core.global_state(), np.concatenate(rows, axis=1))


def test_reset_ranges_partial_reset_and_seeding():
    core = SimpleTag(num_envs=2000, seed=7)
    pos = core.pos
    assert np.abs(pos[:, :4]).max() <= 1.0 and np.abs(pos[:, :4]).max() > 0.99
    assert np.abs(pos[:, 4:]).max() <= 0.9 and np.abs(pos[:, 4:]).max() > 0.89
    np.testing.assert_array_equal(core.vel, 0.0)
    spread = SimpleSpread(num_envs=2000, seed=7)
    assert 0.99 < np.abs(spread.pos).max() <= 1.0
    np.testing.assert_array_equal(SimpleSpread(num_envs=3, seed=5).pos, SimpleSpread(num_envs=3, seed=5).pos)

    core = SimpleSpread(num_envs=4, seed=0)
    core.step({"agents": np.full((4, 3), 2)})
    before = core.get_state()
    mask = np.array([True, False, True, False])
    core.reset(mask)
    after = core.get_state()
    for k in ("pos", "vel"):
        np.testing.assert_array_equal(after[k][~mask], before[k][~mask])
        assert not np.array_equal(after[k][mask], before[k][mask]) or k == "vel"
    np.testing.assert_array_equal(after["vel"][mask], 0.0)
    np.testing.assert_array_equal(core.t, [0, 1, 0, 1])


def test_state_roundtrip_and_views():
    core = SimpleTag(num_envs=3, seed=0)
    rng = np.random.default_rng(1)
    acts = [{g: rng.integers(0, 5, (3, i.n_agents)) for g, i in core.groups.items()} for _ in range(5)]
    saved = core.get_state()
    first = [core.step(a) for a in acts]
    core.set_state(saved)
    assert core.pos.base is not None  # still a view of the core's buffer after set_state
    second = [core.step(a) for a in acts]
    for x, y in zip(first, second):
        for g in x.obs:
            np.testing.assert_array_equal(x.obs[g], y.obs[g])
            np.testing.assert_array_equal(x.rewards[g], y.rewards[g])
    # writing through the public view changes the simulated state
    core.pos[0, 0] = [0.123, -0.456]
    np.testing.assert_array_equal(core.observe()["adversaries"][0, 0, 2:4], [0.123, -0.456])


def test_small_configurations_run():
    for core in (SimpleSpread(num_envs=2, seed=0, N=1), SimpleTag(num_envs=2, seed=0, num_obstacles=0),
                 SimpleTag(num_envs=2, seed=0, num_good=1, num_adversaries=1, num_obstacles=0)):
        out = core.step(noop(core))
        for g, info in core.groups.items():
            assert out.obs[g].shape == (2, info.n_agents, info.obs_dim)
            assert np.isfinite(out.obs[g]).all() and np.isfinite(out.rewards[g]).all()
        assert core.global_state().shape == (2, core.state_dim)


@pytest.mark.parametrize("cls,kw,exc,word", [
    (SimpleSpread, {"N": 0}, ValueError, "N"),
    (SimpleSpread, {"N": 2.0}, TypeError, "N"),
    (SimpleSpread, {"local_ratio": 1.5}, ValueError, "local_ratio"),
    (SimpleSpread, {"local_ratio": "x"}, TypeError, "local_ratio"),
    (SimpleSpread, {"max_cycles": 0}, ValueError, "max_cycles"),
    (SimpleTag, {"num_good": 0}, ValueError, "num_good"),
    (SimpleTag, {"num_adversaries": 0}, ValueError, "num_adversaries"),
    (SimpleTag, {"num_obstacles": -1}, ValueError, "num_obstacles"),
    (SimpleTag, {"continuous_actions": 1}, TypeError, "continuous_actions"),
    (SimpleSpread, {"num_agent_neighbors": 3}, ValueError, r"num_agent_neighbors .*\[0, 2\]"),
    (SimpleSpread, {"num_agent_neighbors": -1}, ValueError, r"num_agent_neighbors .*\[0, 2\]"),
    (SimpleSpread, {"num_agent_neighbors": 1.0}, TypeError, "num_agent_neighbors"),
    (SimpleSpread, {"num_landmark_neighbors": 4}, ValueError, r"num_landmark_neighbors .*\[0, 3\]"),
    (SimpleSpread, {"radius": -0.5}, ValueError, r"radius .*> 0"),
    (SimpleSpread, {"radius": 0.0}, ValueError, "radius"),
    (SimpleSpread, {"radius": float("inf")}, ValueError, "radius"),
    (SimpleSpread, {"radius": "far"}, TypeError, "radius"),
    (SimpleSpread, {"knn_mode": "nearest"}, ValueError, r"knn_mode .*'compact', 'masked'"),
    (SimpleSpread, {"curriculum": "yes"}, TypeError, "curriculum"),
    (SimpleSpread, {"terminate_on_success": 1}, TypeError, "terminate_on_success"),
    (SimpleSpread, {"dynamic_rescaling": None}, TypeError, "dynamic_rescaling"),
    (SimpleTag, {"num_agent_neighbors": 4}, ValueError, r"num_agent_neighbors .*\[0, 3\]"),
    (SimpleTag, {"num_landmark_neighbors": 3}, ValueError, r"num_landmark_neighbors .*\[0, 2\] \(the number of obst"),
    (SimpleTag, {"radius": -1}, ValueError, "radius"),
    (SimpleTag, {"knn_mode": None}, ValueError, "knn_mode"),
])
def test_argument_validation(cls, kw, exc, word):
    with pytest.raises(exc, match=word):
        cls(num_envs=1, **kw)


@pytest.mark.parametrize("cls,kw", [
    (SimpleSpread, {"N": 4, "num_agent_neighbors": 2, "radius": 0.8, "knn_mode": "masked"}),
    (SimpleSpread, {"num_agent_neighbors": 0, "num_landmark_neighbors": 1}),
    (SimpleTag, {"num_good": 2, "num_agent_neighbors": 2, "radius": 0.6}),
    (SimpleTag, {"num_good": 2, "num_landmark_neighbors": 1, "knn_mode": "masked"}),
])
def test_partial_observation_hides_but_state_stays_full(cls, kw):
    """Same world, two observers: the global state is the full one, the observation a zero-padded selection of it."""
    po = cls(num_envs=64, seed=3, **kw)
    full = cls(num_envs=64, seed=3, **{k: v for k, v in kw.items() if k == "N" or k.startswith("num_good")})
    full.set_state(po.get_state())
    np.testing.assert_array_equal(po.global_state(), full.global_state())
    obs_po, obs_full = po.observe(), full.observe()
    for g, info in po.groups.items():
        assert obs_po[g].shape == (64, info.n_agents, info.obs_dim)
        np.testing.assert_array_equal(obs_po[g][..., :4], obs_full[g][..., :4])  # own velocity and position
        # every non-zero entry of a partial observation appears in the full one of the same agent
        for b, i in np.argwhere(np.ones(obs_po[g].shape[:2], bool))[:16]:
            seen = obs_po[g][b, i][obs_po[g][b, i] != 0]
            assert np.isin(seen, obs_full[g][b, i]).all()
    assert any(np.count_nonzero(obs_po[g]) < np.count_nonzero(obs_full[g]) for g in po.groups), "something is hidden"


def test_compact_slots_are_nearest_first_and_radius_inclusive():
    core = SimpleSpread(num_envs=1, seed=0, N=4, num_agent_neighbors=2, radius=1.0)
    # agent 0 at the origin; others at distance 0.9 (x), 0.5 (y), 1.0 exactly (-x): 0.5 first, then 0.9.
    place(core, [[0, 0], [0.9, 0], [0, 0.5], [-1.0, 0], [3, 3], [3, 3], [3, 3], [3, 3]])
    obs = core.observe()["agents"][0, 0]
    others = obs[4 + 2 * 4: 4 + 2 * 4 + 4]
    np.testing.assert_allclose(others, [0, 0.5, 0.9, 0])
    masked = SimpleSpread(num_envs=1, seed=0, N=4, num_agent_neighbors=3, radius=1.0, knn_mode="masked")
    place(masked, [[0, 0], [0.9, 0], [0, 0.5], [-1.0, 0], [3, 3], [3, 3], [3, 3], [3, 3]])
    others = masked.observe()["agents"][0, 0, 4 + 8: 4 + 8 + 6]
    np.testing.assert_allclose(others, [0.9, 0, 0, 0.5, -1.0, 0])  # index order; 1.0 is within the radius
    lm = masked.observe()["agents"][0, 0, 4: 4 + 8]
    assert not lm.any(), "landmarks 3√2 away are hidden"


def test_success_on_the_last_step_terminates_instead_of_truncating():
    core = SimpleSpread(num_envs=2, seed=0, N=1, max_cycles=1, terminate_on_success=True)
    place(core, [[0.0, 0.0], [0.05, 0.0]])  # row 0: the agent sits on its landmark
    out = core.step(noop(core))
    assert out.terminated.tolist() == [True, False] and out.truncated.tolist() == [False, True]
    assert core.done().all()


def test_curriculum_stage_errors():
    core = SimpleSpread(num_envs=1, seed=0)
    with pytest.raises(ValueError, match="curriculum=False"):
        core.set_curriculum_stage(1)
    staged = SimpleTag(num_envs=1, seed=0, curriculum=True)
    for bad in (3, -1, 1.0, True):
        with pytest.raises(ValueError, match=r"stage must be an int in \[0, 2\]"):
            staged.set_curriculum_stage(bad)
    assert staged.curriculum_stage == 0
    from marl_trl.envs.core.navigation import Navigation
    with pytest.raises(ValueError, match="has no curriculum"):
        Navigation(num_envs=1).set_curriculum_stage(0)


def test_render():
    for core in (SimpleSpread(num_envs=2, seed=0), SimpleTag(num_envs=2, seed=0)):
        frame = core.render(index=1, size=64)
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        assert (frame != 255).any()


@pytest.mark.parametrize("cls,kw", [(SimpleSpread, {"N": 9}), (SimpleTag, {"num_obstacles": 6, "num_good": 2}),
                                    (SimpleTag, {"continuous_actions": True})])
def test_rows_do_not_depend_on_batch_size(cls, kw):
    """B rows step bit for bit like B single-row cores, also past 7 contact partners / summed landmarks."""
    big = cls(num_envs=5, seed=2, **kw)
    singles = [cls(num_envs=1, seed=0, **kw) for _ in range(5)]
    state = big.get_state()
    for i, s in enumerate(singles):
        s.set_state({k: v[i:i + 1] for k, v in state.items()})
    rng = np.random.default_rng(0)
    for _ in range(big.max_steps):
        acts = {g: (rng.uniform(0, 1, (5, i.n_agents, 5)) if i.continuous else rng.integers(0, 5, (5, i.n_agents)))
                for g, i in big.groups.items()}
        out = big.step(acts)
        for i, s in enumerate(singles):
            one = s.step({g: a[i:i + 1] for g, a in acts.items()})
            for g in out.obs:
                np.testing.assert_array_equal(out.obs[g][i:i + 1], one.obs[g])
                np.testing.assert_array_equal(out.rewards[g][i:i + 1], one.rewards[g])
    np.testing.assert_array_equal(big.pos[4:5], singles[4].pos)
