"""ORCA and the simple baselines on hand-made scenes."""

from __future__ import annotations

import math

import pytest

from crar_common.baselines import GoalSeekPolicy, ORCAPolicy, holonomic_to_unicycle
from crar_common.config import RobotConfig
from crar_common.env.nav_env import NavEnv
from crar_common.evaluation import evaluate, run_episode, write_results
from tests.conftest import make_scene, spec


def drive(obstacles, start, goal, policy, peds=()):
    env = NavEnv(make_scene(obstacles, peds, time_limit_s=60.0))
    obs, info = env.reset(seed=0, options={"episode": spec(start, goal, n_peds=len(peds))})
    policy.reset(env)
    while True:
        obs, r, term, trunc, info = env.step(policy.act(obs, info))
        if term or trunc:
            env.close()
            return info


def test_orca_reaches_goal_in_empty_scene():
    info = drive([], (2.0, 2.0, 0.0), (18.0, 18.0), ORCAPolicy())
    assert info["event"] == "success"
    # straight diagonal: |(16,16)| - 1 m goal radius = 21.6 m at 2 m/s ~ 10.8 s plus the initial turn
    assert info["t"] < 14.0


def test_orca_goes_around_a_box_that_goal_seek_hits():
    box = {"kind": "box", "name": "box", "center": [10.0, 10.0], "size": [2.0, 2.0], "height": 1.0}
    assert drive([box], (3.0, 10.0, 0.0), (17.0, 10.0), GoalSeekPolicy())["event"] == "collision"
    # (dead-centre behind a symmetric box ORCA freezes, a known local minimum; 1 m off-axis it slides round)
    assert drive([box], (3.0, 10.0, 0.0), (17.0, 11.0), ORCAPolicy())["event"] == "success"


def test_holonomic_to_unicycle():
    r = RobotConfig()
    assert holonomic_to_unicycle(1.0, 0.0, 0.0, r) == pytest.approx((1.0, 0.0))
    # 90 deg to the left: turn at full rate (0.5 pi / 0.1 s > 2 rad/s) without driving (cos 90 = 0)
    v, w = holonomic_to_unicycle(0.0, 1.0, 0.0, r)
    assert v == pytest.approx(0.0, abs=1e-12) and w == pytest.approx(2.0)
    # 0.1 rad off: omega = 0.1 / 0.1 = 1 rad/s, v = 1.5 cos 0.1
    v, w = holonomic_to_unicycle(1.5 * math.cos(0.1), 1.5 * math.sin(0.1), 0.0, r)
    assert w == pytest.approx(1.0) and v == pytest.approx(1.5 * math.cos(0.1))
    assert holonomic_to_unicycle(0.0, 0.0, 1.0, r) == (0.0, 0.0)


def test_evaluate_is_reproducible_and_writes_files(tmp_path):
    a = evaluate(ORCAPolicy(), "test1", episodes=3, seed=0, progress=False)
    b = evaluate(ORCAPolicy(), "test1", episodes=3, seed=0, progress=False)
    assert [e.time_s for e in a["episodes"]] == [e.time_s for e in b["episodes"]]
    js, cs = write_results(tmp_path / "r", "orca", "test1", 0, a)
    assert js.exists() and len(cs.read_text().splitlines()) == 4


def test_run_episode_records_the_path():
    env = NavEnv("test1")
    m, extra = run_episode(env, GoalSeekPolicy(), seed=1)
    env.close()
    assert len(extra["path"]) == m.steps + 1 and m.outcome in ("success", "collision", "timeout")
