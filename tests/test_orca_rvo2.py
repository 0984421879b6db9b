"""Differential test of the ORCA kernel against the RVO2 C++ library (through ``pyrvo``).

Both sides get the same float32-rounded inputs; a velocity "agrees" when it is within 1e-5 m/s. The
float32 kernel (the simulator's default) performs RVO2's operations and must agree everywhere, bit for
bit in practice. The float64 kernel differs where RVO2's single-precision rounding decides a branch
(agents in exact contact or overlapping, infeasible linear programs); the test reports that rate.
"""

from __future__ import annotations

import numpy as np
import pyrvo  # a dev dependency: the reference must not be skipped silently

from sim.config import WorldConfig
from sim.orca import goal_directed_velocity, run_orca
from sim.world import CrowdWorld, episode_seed

TOL = 1e-5
NEIGHBOR_DIST, TIME_HORIZON, DT = 10.0, 5.0, 0.25


def f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def rvo2_velocities(pos, vel, radius, pref, max_speed, neighbor_dist=NEIGHBOR_DIST, max_neighbors=None):
    """RVO2's velocities; ``neighbor_dist`` is one distance or one per agent."""
    n = len(pos)
    max_neighbors = n if max_neighbors is None else max_neighbors
    dists = np.broadcast_to(np.asarray(neighbor_dist, dtype=np.float64), (n,))
    sim = pyrvo.RVOSimulator(DT, float(dists[0]), max_neighbors, TIME_HORIZON, TIME_HORIZON, 0.3, 1.0)
    for p, v, r, s, nd in zip(pos, vel, radius, max_speed, dists):
        sim.add_agent(
            (float(p[0]), float(p[1])),
            float(nd),
            max_neighbors,
            TIME_HORIZON,
            TIME_HORIZON,
            float(r),
            float(s),
            (float(v[0]), float(v[1])),
        )
    for i, q in enumerate(pref):
        sim.set_agent_pref_velocity(i, (float(q[0]), float(q[1])))
    sim.do_step()
    return np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])


def kernel_velocities(
    pos, vel, radius, pref, max_speed, neighbor_dist=NEIGHBOR_DIST, max_neighbors=-1, precision="float32"
):
    n = len(pos)
    everyone = np.ones((1, n), bool)
    dists = np.broadcast_to(np.asarray(neighbor_dist, dtype=np.float64), (n,))[None]
    return run_orca(
        pos[None],
        vel[None],
        radius[None],
        pref[None],
        max_speed[None],
        everyone,
        everyone,
        dists,
        max_neighbors,
        TIME_HORIZON,
        DT,
        precision,
    )[0]


def _place(rng, n, half, radius, allow_overlap):
    pos = np.zeros((n, 2))
    for i in range(n):
        for _ in range(200):
            p = rng.uniform(-half, half, 2)
            if allow_overlap or i == 0 or np.all(np.linalg.norm(pos[:i] - p, axis=1) > radius[:i] + radius[i]):
                break
        pos[i] = p
    return pos


def random_scene(rng, kind):
    """One scene of the given kind: (pos, vel, radius, pref, max_speed), float32-rounded."""
    n = int(rng.integers(2, 21)) if kind in ("sparse", "overlapping") else 20
    radius = rng.uniform(0.3, 0.5, n) + 0.16
    max_speed = rng.uniform(0.5, 1.5, n)
    half = {"sparse": 6.0, "crowded": 3.0, "touching": 4.0, "overlapping": 1.5, "max_speed": 4.0}[kind]
    pos = _place(rng, n, half, radius, allow_overlap=kind == "overlapping")
    if kind == "touching":
        # pairs exactly in contact: agent 2k+1 placed on the boundary of agent 2k
        for k in range(0, n - 1, 2):
            angle = rng.uniform(0, 2 * np.pi)
            pos[k + 1] = pos[k] + (radius[k] + radius[k + 1]) * np.array([np.cos(angle), np.sin(angle)])
    speed = max_speed if kind == "max_speed" else rng.uniform(0, 1, n) * max_speed
    heading = rng.uniform(0, 2 * np.pi, n)
    vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    goals = rng.uniform(-8, 8, (n, 2))
    pref_speed = max_speed * 1.5 if kind == "max_speed" else np.ones(n)
    pref = goal_directed_velocity(pos, goals, pref_speed)
    return tuple(f32(a) for a in (pos, vel, radius, pref, max_speed))


def _overlapping(pos, radius):
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return (d <= radius[:, None] + radius[None]).any(axis=1)


KINDS = {"sparse": 300, "crowded": 250, "touching": 150, "overlapping": 100, "max_speed": 200}


def _agreement(precision):
    rng = np.random.default_rng(2024)
    agree, exact, total = {}, 0, {}
    overlap_agree = overlap_total = 0
    for kind, count in KINDS.items():
        agree[kind] = total[kind] = 0
        for _ in range(count):
            scene = random_scene(rng, kind)
            err = np.linalg.norm(kernel_velocities(*scene, precision=precision) - rvo2_velocities(*scene), axis=1)
            ok = err <= TOL
            agree[kind] += int(ok.sum())
            total[kind] += len(ok)
            exact += int((err == 0).sum())
            overlap = _overlapping(scene[0], scene[2])
            overlap_agree += int(ok[overlap].sum())
            overlap_total += int(overlap.sum())
    n = sum(total.values())
    rate = sum(agree.values()) / n
    report = ", ".join(f"{k} {agree[k] / total[k]:.4f}" for k in KINDS)
    print(
        f"\nORCA ({precision}) vs RVO2: {n} agents in {sum(KINDS.values())} scenes, agreement {rate:.4f} "
        f"({report}), bit-identical {exact / n:.4f}; {overlap_total} overlapping agents, "
        f"branch flips among them {1 - overlap_agree / max(overlap_total, 1):.4f}"
    )
    assert sum(KINDS.values()) >= 1000
    assert overlap_total > 100, "the scene mix must exercise overlapping agents"
    return rate, report


def test_orca_float32_matches_rvo2_on_random_scenes():
    rate, report = _agreement("float32")
    assert rate == 1.0, report


def test_orca_float64_agrees_with_rvo2_away_from_degenerate_contacts():
    rate, report = _agreement("float64")
    # exact-contact pairs are decided by float32 rounding in RVO2: report, and bound the rest loosely
    assert rate >= 0.9, report


def test_orca_matches_rvo2_on_simulated_episodes():
    cfg = WorldConfig()
    assert cfg.orca.neighbor_dist_range == (5.0, 10.0)  # each human its own distance, as in the authors' code
    world = CrowdWorld(cfg, num_envs=8)
    world.reset([episode_seed(7, e) for e in range(8)])
    rng = np.random.default_rng(0)
    pad = cfg.orca.padding
    agree = total = 0
    for step in range(120):
        pos, vel, radius = f32(world.human_pos), f32(world.human_vel), f32(world.human_radius + pad)
        pref, vmax = f32(world.preferred_velocities()), f32(world.human_v_max)
        nd = f32(world.human_neighbor_dist)
        stepped = world.human_policy.velocities(world)  # what the world's own step uses
        for b in range(world.num_envs):
            ref = rvo2_velocities(pos[b], vel[b], radius[b], pref[b], vmax[b], neighbor_dist=nd[b])
            ok = np.linalg.norm(stepped[b] - ref, axis=1) <= TOL
            agree += int(ok.sum())
            total += len(ok)
        world.step(rng.uniform(-1, 1, (world.num_envs, 2)))
    print(f"\nORCA vs RVO2 on simulated episodes: {total} agents, agreement {agree / total:.5f}")
    assert total >= 15000
    assert agree == total
    spread = world.human_neighbor_dist
    assert spread.min() >= 5.0 and spread.max() <= 10.0 and spread.std() > 0.5


def test_per_agent_neighbour_distances_match_rvo2():
    rng = np.random.default_rng(11)
    agree = total = 0
    for _ in range(100):
        scene = random_scene(rng, "crowded")
        nd = f32(rng.uniform(0.5, 4.0, len(scene[0])))
        ours = kernel_velocities(*scene, neighbor_dist=nd)
        ref = rvo2_velocities(*scene, neighbor_dist=nd)
        agree += int((np.linalg.norm(ours - ref, axis=1) <= TOL).sum())
        total += len(nd)
    assert agree == total


def test_coincident_agents_drop_the_undefined_constraint_like_rvo2():
    # same point, same velocity: RVO2's half-plane is NaN and ignored; each agent keeps its preferred velocity
    pos = np.zeros((2, 2))
    vel = np.array([[0.5, 0.25], [0.5, 0.25]])
    pref = np.array([[0.5, 0.25], [0.0, 1.0]])
    radius, vmax = np.array([0.46, 0.46]), np.ones(2)
    for precision in ("float32", "float64"):
        ours = kernel_velocities(pos, vel, radius, pref, vmax, precision=precision)
        np.testing.assert_allclose(ours, rvo2_velocities(pos, vel, radius, pref, vmax), atol=TOL)
        np.testing.assert_allclose(ours, pref, atol=TOL)


def test_neighbour_limits_match_rvo2():
    rng = np.random.default_rng(5)
    for _ in range(50):
        scene = random_scene(rng, "crowded")
        for neighbor_dist, max_neighbors in ((2.0, 20), (10.0, 3), (1.2, 1)):
            ours = kernel_velocities(*scene, neighbor_dist=neighbor_dist, max_neighbors=max_neighbors)
            ref = rvo2_velocities(*scene, neighbor_dist=neighbor_dist, max_neighbors=max_neighbors)
            assert (np.linalg.norm(ours - ref, axis=1) <= TOL).all()


def test_free_agent_takes_its_preferred_velocity():
    pos = np.array([[0.0, 0.0], [50.0, 50.0]])
    vel = np.zeros((2, 2))
    pref = np.array([[0.6, 0.0], [0.0, 3.0]])
    out = kernel_velocities(pos, vel, np.array([0.3, 0.3]), pref, np.array([1.0, 1.0]))
    np.testing.assert_allclose(out[0], [0.6, 0.0])
    np.testing.assert_allclose(out[1], [0.0, 1.0])  # clipped to max speed, direction kept
