"""The analysis tools under tools/ on hand-built scenes (expected numbers worked out in the comments)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from crar_common.baselines import StopPolicy
from crar_common.env.nav_env import NavEnv
from tests.conftest import make_scene, spec

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from collision_anatomy import anatomy  # noqa: E402

PED = {"route": [[2.0, 10.0], [8.0, 10.0]], "radius": 0.3}


class Forward:
    """Drives straight on at 1 m/s."""

    name = "forward"

    def reset(self, env) -> None:
        pass

    def act(self, obs, info):
        return [1.0, 0.0]


def test_a_pedestrian_walking_into_a_standing_robot():
    # robot stands at (5, 10); the pedestrian walks from (2, 10) at 1 m/s: contact at step 25
    # (x = 4.5, tests/test_env.py). 1 s before (step 15) it was at x = 3.5, 1.5 m away: it closed
    # 1.0 m of the gap, the robot none
    env = NavEnv(make_scene([], [PED]))
    rows = anatomy(StopPolicy(), env, [{"seed": 0, "options": {"episode": spec((5.0, 10.0, 0.0), (18.0, 18.0),
                                                                               n_peds=1)}}], 1.0)
    env.close()
    assert len(rows) == 1
    r = rows[0]
    assert r["pedestrian"] == 0 and r["steps"] == 25 and r["kind"] == "walked into"
    assert r["gap_m"] == pytest.approx(1.5) and r["closed_by_pedestrian_m"] == pytest.approx(1.0)
    assert r["closed_by_robot_m"] == pytest.approx(0.0) and r["robot_speed_at_contact"] == 0.0
    assert r["pedestrian_speed"] == 1.0


def test_a_robot_driving_into_a_standing_pedestrian():
    # the pedestrian stands at (2, 10) (speed 0); the robot starts at (5, 10) facing it and drives
    # at 1 m/s: in the last second it closed 1.0 m, the pedestrian none
    env = NavEnv(make_scene([], [PED]))
    rows = anatomy(Forward(), env, [{"seed": 0, "options": {"episode": spec((5.0, 10.0, math.pi), (18.0, 18.0),
                                                                            n_peds=1, ped_speed=0.0)}}], 1.0)
    env.close()
    assert len(rows) == 1
    r = rows[0]
    assert r["kind"] == "driven into" and r["closed_by_robot_m"] == pytest.approx(1.0)
    assert r["closed_by_pedestrian_m"] == pytest.approx(0.0)
    assert r["robot_speed_mean"] == pytest.approx(1.0) and r["robot_speed_at_contact"] == pytest.approx(1.0)
