"""Who closed the gap? The pedestrian collisions of a policy on a scene, replayed and measured.

    python tools/collision_anatomy.py --policy models/crar --scene test1 [--episodes 100] [--seed 0]
        [--window 1.0] [--out runs/anatomy/crar-test1.json]

Replays the same seeded episodes as ``crar eval`` (``episode_seed(seed, i)``; the policy acts
exactly as in evaluation, nothing is changed) and, for every collision with a pedestrian, measures
over the last ``--window`` seconds before contact:

- how much the robot closed the gap: |r(t0) - p(t0)| - |r(t1) - p(t0)| (the pedestrian held still),
- how much the pedestrian closed it: |r(t0) - p(t0)| - |r(t0) - p(t1)| (the robot held still),
- the robot's mean speed over the window and at contact, and the pedestrian's walking speed
  (this episode's, from the scene's speed range).

A collision is **walked into** when the pedestrian closed more of the gap than the robot did (the
scenes' pedestrians walk their routes and never yield, Sec. V-A), **driven into** otherwise. The
first kind needs the robot to foresee and leave a pedestrian's path, the second to stop or steer.
Prints one line per collision and the counts; ``--out`` writes them as JSON.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from replay_common import replay, replay_parser, write_out  # noqa: E402

from crar_common.env.nav_env import NavEnv  # noqa: E402


def anatomy(policy, env: NavEnv, resets: list[dict], window_s: float) -> list[dict]:
    """One record per pedestrian collision over the episodes ``env.reset(**resets[i])``."""
    k = max(1, round(window_s / env.cfg.robot.dt))
    out = []
    for i, kw in enumerate(resets):
        obs, info = env.reset(**kw)
        policy.reset(env)
        robot, peds, speed = [info["pose"][:2]], [env.world.ped_pos.copy()], [0.0]
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs, info))
            robot.append(info["pose"][:2])
            peds.append(env.world.ped_pos.copy())
            speed.append(info["velocity"][0])
            if term or trunc:
                break
        m = re.fullmatch(r"pedestrian(\d+)", str(info.get("hit") or ""))
        if info["event"] != "collision" or m is None:
            continue
        j = int(m.group(1))
        t0 = max(0, len(robot) - 1 - k)
        r0, r1 = robot[t0], robot[-1]
        p0, p1 = peds[t0][j], peds[-1][j]
        gap0 = math.dist(r0, p0)
        by_robot = gap0 - math.dist(r1, p0)
        by_ped = gap0 - math.dist(r0, p1)
        out.append({"episode": i, "pedestrian": j, "pedestrian_speed": float(env.episode.ped_speeds[j]),
                    "steps": len(robot) - 1, "gap_m": gap0,
                    "closed_by_robot_m": by_robot, "closed_by_pedestrian_m": by_ped,
                    "robot_speed_mean": sum(speed[t0 + 1:]) / max(1, len(speed) - 1 - t0),
                    "robot_speed_at_contact": speed[-1],
                    "kind": "walked into" if by_ped > by_robot else "driven into"})
    return out


def main() -> None:
    a = replay_parser(__doc__, "test1", 1.0, "seconds before contact").parse_args()
    rows, env = replay(anatomy, a)
    for r in rows:
        print(f"episode {r['episode']:3d} pedestrian{r['pedestrian']}: gap {r['gap_m']:.2f} m {a.window:g} s before, "
              f"closed by robot {r['closed_by_robot_m']:+.2f} m, by pedestrian {r['closed_by_pedestrian_m']:+.2f} m, "
              f"robot speed {r['robot_speed_mean']:.2f} m/s (at contact {r['robot_speed_at_contact']:.2f}), "
              f"pedestrian speed {r['pedestrian_speed']:.2f} m/s: {r['kind']}")
    walked = sum(r["kind"] == "walked into" for r in rows)
    slow = sum(r["robot_speed_at_contact"] < 0.1 for r in rows)
    v_max = env.cfg.robot.v_max
    faster = sum(r["pedestrian_speed"] > v_max for r in rows)
    print(f"{a.policy} on {a.scene}, {a.episodes} episodes (seed {a.seed}): {len(rows)} pedestrian collisions, "
          f"{walked} walked into by the pedestrian, {len(rows) - walked} driven into by the robot; "
          f"{slow} with the robot under 0.1 m/s at contact; {faster} with a pedestrian faster than the robot's "
          f"top speed ({v_max:g} m/s)")
    write_out(a, "collisions", rows)


if __name__ == "__main__":
    main()
