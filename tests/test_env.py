"""Simulator tests; every expected number is worked out from the geometry in the comment."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import crar_common.env  # noqa: F401  (registers crar/Nav-v0)
from crar_common import geometry
from crar_common.config import EnvConfig, RewardConfig, RobotConfig
from crar_common.env.nav_env import NavEnv, lidar_sectors
from crar_common.env.reward import RewardInputs, compute_reward
from crar_common.scenes import SCENE_NAMES, episode_seed, load_scene, sample_episode
from tests.conftest import make_scene, spec

BOX = {"kind": "box", "name": "box", "center": [6.0, 10.0], "size": [1.0, 1.0], "height": 1.0}
CYL = {"kind": "cylinder", "name": "cyl", "center": [3.0, 13.0], "radius": 0.5, "height": 1.0}
SHELF = {"kind": "shelf", "name": "shelf", "center": [10.0, 10.0], "size": [3.0, 1.0], "height": 1.2, "leg": 0.1}
WALL = {"kind": "wall", "name": "wall", "center": [12.0, 10.0], "size": [0.2, 20.0], "height": 2.0}


def env_with(obstacles, start, goal, **kw):
    env = NavEnv(make_scene(obstacles, **kw))
    obs, info = env.reset(seed=0, options={"episode": spec(start, goal)})
    return env, obs, info


def test_lidar_box_and_cylinder_known_ranges():
    # robot at (3, 10). Box face at x = 6 - 0.5 = 5.5 -> beam 0 (straight ahead) reads 2.5 m.
    # Cylinder centre (3, 13), r 0.5 -> nearest point y = 12.5 -> beam 45 (+90 deg, left) reads 2.5 m.
    # Behind (beam 90) nothing within 3.5 m -> l_max.
    env, _, info = env_with([BOX, CYL], (3.0, 10.0, 0.0), (18.0, 18.0))
    scan = info["scan"]
    assert scan.shape == (180,) and scan.dtype == np.float32
    assert scan[0] == pytest.approx(2.5, abs=1e-3)
    assert scan[45] == pytest.approx(2.5, abs=1e-3)
    assert scan[90] == pytest.approx(3.5)
    # beam 10 (+20 deg) hits the box face x = 5.5 at y = 10 + 2.5 tan 20deg = 10.91 (> 10.5: misses the
    # box) -> l_max;  beam 5 (+10 deg): y = 10 + 2.5 tan 10deg = 10.44 -> range 2.5 / cos 10deg = 2.5385
    assert scan[5] == pytest.approx(2.5 / math.cos(math.radians(10)), abs=1e-3)
    assert scan[10] == pytest.approx(3.5)
    env.close()


def test_lidar_rotates_with_heading():
    # heading +90 deg: the box (straight east) is now at bearing -90 deg = beam 135
    env, _, info = env_with([BOX], (3.0, 10.0, math.pi / 2), (18.0, 18.0))
    assert info["scan"][135] == pytest.approx(2.5, abs=1e-3)
    assert info["scan"][0] == pytest.approx(3.5)
    env.close()


def test_lidar_min_range_and_noise():
    cfg = EnvConfig(robot=RobotConfig(lidar_noise_std=0.05))
    env = NavEnv(make_scene([BOX]), cfg)
    _, info = env.reset(seed=1, options={"episode": spec((3.0, 10.0, 0.0), (18.0, 18.0))})
    assert 2.3 < info["scan"][0] < 2.7 and info["scan"][0] != pytest.approx(2.5, abs=1e-6)
    assert info["scan"][90] == pytest.approx(3.5)  # no noise on beams that hit nothing
    assert info["scan"].min() >= 0.12
    env.close()


def test_sector_averaging_eq3():
    # eq. (3): sectors of 6 consecutive beams; sector 0 = mean(0..5) = 2.5, capped at l_max
    scan = np.full(180, 3.5, dtype=np.float32)
    scan[:6] = [1, 2, 3, 4, 2, 3]
    scan[6:12] = 10.0  # above l_max -> capped at 3.5
    sec = lidar_sectors(scan, 6, 3.5)
    assert sec.shape == (30,)
    assert sec[0] == pytest.approx(2.5)
    assert sec[1] == pytest.approx(3.5)
    # the same numbers as numpy's mean, bit for bit, on a batch of real-valued scans
    scans = np.random.default_rng(0).uniform(0.12, 3.5, (7, 180)).astype(np.float32)
    assert np.array_equal(lidar_sectors(scans, 6, 3.5), np.minimum(3.5, scans.reshape(7, 30, 6).mean(axis=-1)))


def test_observation_layout():
    env, obs, info = env_with([], (2.0, 2.0, 0.0), (5.0, 6.0))
    # rho = |(3, 4)| = 5, rho_max = diagonal of the 40x60 training hall = 72.111 -> rho' = 0.069338;
    # phi = atan2(4, 3) = 0.9273 -> /pi = 0.29517
    assert obs[30] == pytest.approx(5.0 / math.hypot(40, 60), rel=1e-5)
    assert obs[31] == pytest.approx(math.atan2(4, 3) / math.pi, rel=1e-5)
    obs, *_ = env.step([1.0, -1.0])
    assert obs[32] == pytest.approx(0.5) and obs[33] == pytest.approx(-0.5)
    assert obs[34] == 0.0
    env.close()


def test_unicycle_kinematics():
    env, _, _ = env_with([], (5.0, 5.0, 0.0), (18.0, 18.0))
    env.step([2.0, 0.0])  # full speed: 0.2 m per step (max(d) of Table I)
    assert env.x == pytest.approx(5.2) and env.y == pytest.approx(5.0)
    env.step([0.0, 2.0])  # full turn rate: 0.2 rad per step (max(theta))
    assert env.yaw == pytest.approx(0.2) and env.x == pytest.approx(5.2)
    env.close()


def test_goal_termination():
    # start x=3, goal x=5.05: after 5 steps of 0.2 m rho = 1.05 > 1, after 6 steps 0.85 <= 1 -> success
    env, _, _ = env_with([], (3.0, 10.0, 0.0), (5.05, 10.0))
    for k in range(1, 7):
        _, r, term, trunc, info = env.step([2.0, 0.0])
        assert term == (k == 6) and not trunc
    assert info["event"] == "success" and info["reward_terms"]["arrival"] == 100.0
    env.close()


def test_collision_with_wall():
    # wall face at x = 11.9; body radius 0.2 -> contact when x >= 11.7. From x=10, 0.2 m/step:
    # after 8 steps x = 11.6 (clearance 0.1), after 9 steps x = 11.8 -> collision
    env, _, _ = env_with([WALL], (10.0, 5.0, 0.0), (18.0, 5.0))
    for k in range(1, 10):
        _, r, term, trunc, info = env.step([2.0, 0.0])
        assert term == (k == 9)
    assert info["event"] == "collision" and info["hit"] == "wall"
    assert info["reward_terms"]["collision"] == -100.0
    env.close()


def test_the_training_margin_ends_a_training_episode_earlier_and_only_there():
    # EpisodeConfig.train_margin 0.15: the same drive as above ends at step 8 (clearance 0.1 <= 0.15;
    # after 7 steps x = 11.4, clearance 0.3), while the plain termination still ends it at step 9
    from crar_common.config import EpisodeConfig

    ep = EpisodeConfig(train_margin=0.15)
    assert ep.for_training().collision_clearance == pytest.approx(0.15) and ep.collision_clearance == 0.0
    assert EpisodeConfig().for_training() == EpisodeConfig()
    with pytest.raises(ValueError, match="train_margin"):
        EpisodeConfig(train_margin=-0.1)
    for episode, last in ((ep.for_training(), 8), (ep, 9)):
        env = NavEnv(make_scene([WALL]), EnvConfig(episode=episode))
        env.reset(seed=0, options={"episode": spec((10.0, 5.0, 0.0), (18.0, 5.0))})
        for k in range(1, last + 1):
            _, _, term, _, info = env.step([2.0, 0.0])
            assert term == (k == last)
        assert info["event"] == "collision" and info["hit"] == "wall"
        env.close()


def test_drive_under_shelf_without_collision():
    # legs at y = 10 +- 0.45 (half width 0.05): inner faces at 10 +- 0.4; body radius 0.2
    # -> clearance 0.2 while passing between the legs; only legs cut the scan plane
    env, _, info = env_with([SHELF], (6.0, 10.0, 0.0), (16.0, 10.0))
    assert info["scan"][0] == pytest.approx(3.5)  # straight ahead between the legs: nothing
    min_clear = np.inf
    for _ in range(40):  # 8 m: from x=6 to x=14, the shelf spans x in [8.5, 11.5]
        _, _, term, trunc, info = env.step([2.0, 0.0])
        min_clear = min(min_clear, info["clearance"])
        assert not term
    assert min_clear == pytest.approx(0.2, abs=1e-6)
    env.close()


def test_shelf_leg_is_an_obstacle():
    # drive along y = 10.45 (a leg row): the leg at x = 8.55 is hit
    env, _, _ = env_with([SHELF], (6.0, 10.45, 0.0), (16.0, 10.45))
    for _ in range(20):
        *_, term, trunc, info = env.step([2.0, 0.0])
        if term:
            break
    assert info["event"] == "collision" and info["hit"] == "shelf"
    env.close()


def test_timeout_is_truncation():
    env, _, _ = env_with([], (3.0, 10.0, 0.0), (15.0, 10.0), time_limit_s=1.0)  # 10 steps of 0.1 s
    for k in range(1, 11):
        _, r, term, trunc, info = env.step([0.0, 0.0])
        assert not term and trunc == (k == 10)
    assert info["event"] == "timeout" and info["reward_terms"]["overtime"] == -50.0
    env.close()


def test_pedestrian_walks_its_route_and_collides():
    # route (2,10) -> (8,10) at 1 m/s, phase 0: at t = 1 s it is at (3, 10)
    ped = {"route": [[2.0, 10.0], [8.0, 10.0]], "radius": 0.3}
    env = NavEnv(make_scene([], [ped]))
    env.reset(seed=0, options={"episode": spec((5.0, 14.0, 0.0), (18.0, 18.0), n_peds=1)})
    for _ in range(10):
        env.step([0.0, 0.0])
    assert env.world.ped_pos[0] == pytest.approx([3.0, 10.0])
    assert env.world.ped_vel[0] == pytest.approx([1.0, 0.0])
    env.close()
    # ping-pong: route length 6, s = 8 -> walked back 2 m from the end: x = 6, heading -x
    pos, u = geometry.pingpong_position(np.array([[2.0, 10.0], [8.0, 10.0]]), 8.0)
    assert pos == pytest.approx([6.0, 10.0]) and u == pytest.approx([-1.0, 0.0])
    # a pedestrian walking into a standing robot: robot at (5, 10); ped from (2, 10) at 1 m/s,
    # contact when ped x >= 5 - 0.5 = 4.5 -> t = 2.5 s, i.e. step 25
    env = NavEnv(make_scene([], [ped]))
    env.reset(seed=0, options={"episode": spec((5.0, 10.0, 0.0), (18.0, 18.0), n_peds=1)})
    for k in range(1, 40):  # noqa: B007  (k is read after the loop)
        *_, term, _, info = env.step([0.0, 0.0])
        if term:
            break
    assert k == 25 and info["hit"] == "pedestrian0"
    env.close()


def test_sudden_obstacle_moves_after_its_start():
    mover = {"kind": "box", "name": "m", "center": [10.0, 10.0], "size": [0.8, 0.8], "moving": True,
             "start_s": [1.0, 1.0], "direction": math.pi / 2, "distance": 2.0}
    env = NavEnv(make_scene([mover]))
    env.reset(seed=0, options={"episode": spec((3.0, 3.0, 0.0), (18.0, 18.0), n_movers=1, mover_start=1.0,
                                               mover_speed=2.0)})
    for _ in range(10):  # t = 1.0: not yet moved
        env.step([0.0, 0.0])
    assert env.world.mover_pos[0] == pytest.approx([10.0, 10.0])
    for _ in range(5):  # t = 1.5: 0.5 s at 2 m/s north -> y = 11
        env.step([0.0, 0.0])
    assert env.world.mover_pos[0] == pytest.approx([10.0, 11.0])
    for _ in range(20):  # capped at its 2 m distance, then still
        env.step([0.0, 0.0])
    assert env.world.mover_pos[0] == pytest.approx([10.0, 12.0]) and env.world.mover_vel[0] == pytest.approx([0, 0])
    env.close()


def test_lidar_and_clearance_follow_a_sudden_obstacle_across_episodes():
    # robot at (10, 9) facing north (beam 0 points north), the mover a 0.8 m box at (10, 10):
    # its south face at y = 9.6, so beam 0 reads 0.6 m and the clearance is 0.6 - radius; moved 2 m
    # north its face is at 11.6 (2.6 m). A new episode puts it back at (10, 10): the scan must
    # see it there again (the simulator skips re-posing a mover that stands still)
    mover = {"kind": "box", "name": "m", "center": [10.0, 10.0], "size": [0.8, 0.8], "moving": True,
             "start_s": [0.5, 0.5], "direction": math.pi / 2, "distance": 2.0}
    env = NavEnv(make_scene([mover]))
    r = env.cfg.robot.radius
    ep = spec((10.0, 9.0, math.pi / 2), (18.0, 18.0), n_movers=1, mover_start=0.5, mover_speed=2.0)
    for _ in range(2):
        _, info = env.reset(seed=0, options={"episode": ep})
        assert info["scan"][0] == pytest.approx(0.6, abs=1e-4)
        assert info["clearance"] == pytest.approx(0.6 - r) and info["nearest"] == "m"
        for _ in range(20):  # t = 2.0 s: moved from t = 0.5 at 2 m/s, capped at 2 m
            *_, info = env.step([0.0, 0.0])
        assert info["scan"][0] == pytest.approx(2.6, abs=1e-4)
        assert info["clearance"] == pytest.approx(2.6 - r)
    env.close()


def test_seeded_determinism():
    def roll(seed):
        env = NavEnv("test2")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs]
        for _ in range(60):
            obs, r, term, trunc, _ = env.step(rng.uniform([0, -2], [2, 2]))
            out.append(obs)
            if term or trunc:
                break
        env.close()
        return np.array(out)

    a, b, c = roll(3), roll(3), roll(4)
    assert np.array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_episode_sampling_is_fixed_by_seed():
    scene = load_scene("test1")
    s1 = sample_episode(scene, np.random.default_rng(episode_seed(0, 5)))
    s2 = sample_episode(scene, np.random.default_rng(episode_seed(0, 5)))
    s3 = sample_episode(scene, np.random.default_rng(episode_seed(0, 6)))
    assert s1 == s2 and s1 != s3
    assert 1.5 <= s1.start[1] <= 4 and 26 <= s1.goal[1] <= 28.5


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_shipped_scenes_match_the_paper_counts(name):
    s = load_scene(name)
    static = sum(o.kind != "wall" and not o.moving for o in s.obstacles)
    movers = sum(o.moving for o in s.obstacles)
    expected = {"train": ((40, 60), 9, 23, 0), "test1": ((20, 30), 5, 5, 5), "test2": ((40, 60), 10, 15, 5),
                "density0": ((40, 60), 0, 15, 5), "density5": ((40, 60), 5, 15, 5),
                "density10": ((40, 60), 10, 15, 5), "maze": ((40, 60), 10, 15, 5)}[name]
    assert (s.size, len(s.pedestrians), static, movers) == expected


def test_test_env_2_is_not_a_maze():
    """docs/PAPER_READING.md, Scenes: free-standing wall segments, none spanning the hall; the right
    third (x > 29 m) holds no wall and fewer obstacles than the left and centre; more entities
    in the northern third (near the target) than in the southern."""
    s = load_scene("test2")
    boundary = ("wall_south", "wall_north", "wall_west", "wall_east")
    inner = [o for o in s.obstacles if o.kind == "wall" and o.name not in boundary]
    assert len(inner) >= 3 and all(max(o.size) <= 8.0 for o in inner)
    assert all(o.center[0] < 29 for o in inner)
    things = [o for o in s.obstacles if o.kind != "wall"]
    right = sum(o.center[0] > 29 for o in things)
    assert right < len(things) / 3
    assert sum(o.center[1] > 40 for o in things) > sum(o.center[1] < 20 for o in things)


def test_gymnasium_registration_and_checker():
    env = gym.make("crar/Nav-v0", scene="test1")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()


def test_bad_action_is_rejected():
    env, _, _ = env_with([], (3.0, 10.0, 0.0), (15.0, 10.0))
    with pytest.raises(ValueError):
        env.step([float("nan"), 0.0])
    env.close()


def test_reward_terms_by_hand():
    cfg, robot = RewardConfig(), RobotConfig()
    x = RewardInputs(d_goal=9.8, d_goal_prev=10.0, theta=0.1, theta_prev=0.2, d_obst=0.5, d_obst_prev=0.55,
                     v=1.0, omega=0.5)
    total, t = compute_reward(x, cfg, robot)
    assert t["goal_distance"] == pytest.approx(1.0)  # k_d (10 - 9.8) / 0.2
    assert t["goal_heading"] == pytest.approx(0.05)  # k_a (0.2 - 0.1) / 0.2 = 0.1 * 0.5
    assert t["heading_penalty"] == pytest.approx(-0.1 * 0.1 / math.pi)
    assert t["obstacle"] == pytest.approx(-0.25)  # 0.5 <= 0.55 <= 0.6: k_b (0.5 - 0.55) / 0.2
    assert t["velocity"] == pytest.approx(0.025)  # 0.1 * 1/2 - 0.1 * |0.5/2|
    assert t["step"] == pytest.approx(-0.05)
    assert total == pytest.approx(1.0 + 0.05 - 0.01 / math.pi - 0.25 + 0.025 - 0.05)
    assert "risk" not in t  # inert without a risk module
    # moving away from an obstacle, or outside l_crit: no obstacle term
    _, t2 = compute_reward(RewardInputs(9.8, 10.0, 0.1, 0.2, 0.58, 0.55, 1.0, 0.5), cfg, robot)
    _, t3 = compute_reward(RewardInputs(9.8, 10.0, 0.1, 0.2, 0.7, 0.8, 1.0, 0.5), cfg, robot)
    assert t2["obstacle"] == 0.0 and t3["obstacle"] == 0.0


def test_reward_sparse_and_risk_terms():
    cfg, robot = RewardConfig(), RobotConfig()
    base = dict(d_goal=1.0, d_goal_prev=1.0, theta=0.0, theta_prev=0.0, d_obst=3.5, d_obst_prev=3.5, v=0.0,
                omega=0.0)
    _, t = compute_reward(RewardInputs(**base, collided=True, arrived=True), cfg, robot)
    assert t["collision"] == -100.0 and "arrival" not in t
    _, t = compute_reward(RewardInputs(**base, risk_over_steps=3, risk_sigma=2), cfg, robot)
    assert t["risk"] == pytest.approx(-math.exp(-2) * 5.0)  # -e^{-sigma} r_risk, eq. (28)
    _, t = compute_reward(RewardInputs(**base, risk_over_steps=2, risk_sigma=2), cfg, robot)
    assert "risk" not in t  # fewer than t_cons = 3 consecutive steps


def test_pedestrian_path_term_by_hand():
    # RewardConfig.k_path: ped from (2, 10) towards +x at 1 m/s, robot standing at (5, 10); reach =
    # robot 0.2 + margin 0.3 + ped 0.3 = 0.8 m, so contact with the reach at offset 0.8:
    # t_c = (5 - x_ped) - 0.8, threat = 1 - t_c / 1.5
    ped = {"route": [[2.0, 10.0], [8.0, 10.0]], "radius": 0.3}
    cfg = EnvConfig(reward=RewardConfig(k_path=0.5, path_horizon_s=1.5, path_margin=0.3))
    env = NavEnv(make_scene([], [ped]), cfg)
    env.reset(seed=0, options={"episode": spec((5.0, 10.0, 0.0), (18.0, 18.0), n_peds=1)})
    got = {}
    for k in range(1, 23):
        *_, info = env.step([0.0, 0.0])
        got[k] = info["reward_terms"]["pedestrian_path"]
    assert got[1] == 0.0  # x = 2.1: t_c = 2.1 s, beyond the 1.5 s horizon
    assert got[10] == pytest.approx(-0.5 * (1.0 - 1.2 / 1.5))  # x = 3: t_c = 1.2 s
    assert got[20] == pytest.approx(-0.5 * (1.0 - 0.2 / 1.5))  # x = 4: t_c = 0.2 s
    assert got[22] == pytest.approx(-0.5)  # x = 4.2: within reach now
    env.close()
    # a robot driving at 1 m/s (heading +y) 2 m beside a ped walking the same way at 1 m/s: no threat
    env = NavEnv(make_scene([], [{"route": [[7.0, 2.0], [7.0, 18.0]], "radius": 0.3}]), cfg)
    env.reset(seed=0, options={"episode": spec((5.0, 2.0, math.pi / 2), (5.0, 18.0), n_peds=1)})
    for _ in range(5):
        *_, info = env.step([1.0, 0.0])
        assert info["reward_terms"]["pedestrian_path"] == 0.0
    world = env.world  # the ped is at (7, 2.5) walking +y at 1 m/s
    # head-on, the robot 2 m ahead of it driving -y at 1 m/s: closing at 2 m/s, reach 0.8 m:
    # 4 t^2 - 8 t + (4 - 0.64) = 0 -> t_c = (4 - 1.6) / 4 = 0.6 s, threat 1 - 0.6 / 1.5
    assert world.path_threat(7.0, 4.5, 0.0, -1.0, 1.5, 0.3) == pytest.approx(0.6)
    assert world.path_threat(7.0, 0.5, 0.0, 0.0, 1.5, 0.3) == 0.0  # 2 m behind it, standing: it walks away
    env.close()
    # off by default: no term, and a config stored before the field keeps its hash (models/crar)
    _, t = compute_reward(RewardInputs(1.0, 1.0, 0.0, 0.0, 3.5, 3.5, 0.0, 0.0, path_threat=1.0), RewardConfig(),
                          RobotConfig())
    assert "pedestrian_path" not in t
    from crar_common.run_config import CRARConfig

    meta = json.loads((Path(__file__).resolve().parents[1] / "models" / "crar" / "meta.json").read_text())
    assert "k_path" not in meta["config"]["env"]["reward"]
    stored = CRARConfig.from_dict(meta["config"])
    assert stored.hash == meta["config_hash"]
    assert CRARConfig.from_dict({**meta["config"], "env": {**meta["config"]["env"], "reward": {
        **meta["config"]["env"]["reward"], "k_path": 0.5}}}).hash != meta["config_hash"]
