"""Why did the episodes time out? A policy's timeouts on a scene, replayed and measured.

    python tools/timeout_anatomy.py --policy models/paper/o-td3 --scene test2 [--episodes 100] [--seed 0]
        [--window 30] [--out runs/anatomy/o-td3-test2-timeouts.json]

Replays the same seeded episodes as ``crar eval`` (``episode_seed(seed, i)``; the policy acts
exactly as in evaluation) and, for every episode that ends by the time limit, records:

- the progress toward the goal, rho(0) - rho(end), and the closest it came (min rho), in m;
- the robot's mean speed over the last ``--window`` seconds, and how long it had been below
  0.05 m/s when the episode ended (the trailing stretch, s);
- the nearest LiDAR range at the end (m): a robot that stopped short of a wall or an obstacle
  sees it there;
- the path driven over the last window and the straight distance between its ends (m).

A timeout is **frozen** when the robot's mean speed over the last window is below 0.05 m/s (it
stopped and stayed), **circling** when it moved but ended the window less than a quarter of the
path it drove there from where the window began (an orbit or a loop), **wandering** otherwise (it
kept going and never arrived). Prints one line per timeout and the counts; ``--out`` writes them
as JSON.
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from replay_common import replay, replay_parser, write_out  # noqa: E402

from crar_common.env.nav_env import NavEnv  # noqa: E402

FROZEN_SPEED = 0.05  # m/s: below this the robot counts as standing
CIRCLING_RATIO = 0.25  # net displacement / path over the window below this: an orbit or a loop


def timeouts(policy, env: NavEnv, resets: list[dict], window_s: float) -> list[dict]:
    """One record per episode ``env.reset(**resets[i])`` that ends by the time limit."""
    dt = env.cfg.robot.dt
    k = max(1, round(window_s / dt))
    out = []
    for i, kw in enumerate(resets):
        obs, info = env.reset(**kw)
        policy.reset(env)
        rho0, rhos, speeds, xy = env.rho, [env.rho], [], [tuple(info["pose"][:2])]
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs, info))
            rhos.append(env.rho)
            speeds.append(abs(float(info["velocity"][0])))
            xy.append(tuple(info["pose"][:2]))
            if term or trunc:
                break
        if info["event"] != "timeout":
            continue
        tail = speeds[-k:]
        still = 0
        for s in reversed(speeds):
            if s >= FROZEN_SPEED:
                break
            still += 1
        mean_tail = sum(tail) / len(tail)
        ends = xy[-len(tail) - 1:]
        path = sum(math.dist(a, b) for a, b in itertools.pairwise(ends))
        net = math.dist(ends[0], ends[-1])
        kind = ("frozen" if mean_tail < FROZEN_SPEED else "circling" if net < CIRCLING_RATIO * path
                else "wandering")
        out.append({"episode": i, "steps": len(speeds), "rho_start_m": rho0, "rho_end_m": rhos[-1],
                    "progress_m": rho0 - rhos[-1], "rho_min_m": min(rhos),
                    "speed_last_window": mean_tail, "still_s": still * dt,
                    "min_range_end_m": float(env.min_range), "path_last_window_m": path,
                    "net_last_window_m": net, "kind": kind})
    return out


def main() -> None:
    a = replay_parser(__doc__, "test2", 30.0, "seconds at the end over which the speed is averaged").parse_args()
    rows, _ = replay(timeouts, a)
    for r in rows:
        print(f"episode {r['episode']:3d}: progress {r['progress_m']:+.1f} m (goal {r['rho_start_m']:.1f} -> "
              f"{r['rho_end_m']:.1f} m, closest {r['rho_min_m']:.1f}), speed over the last {a.window:g} s "
              f"{r['speed_last_window']:.3f} m/s, still for {r['still_s']:.1f} s, nearest range "
              f"{r['min_range_end_m']:.2f} m, {r['net_last_window_m']:.1f} m net of {r['path_last_window_m']:.1f} m "
              f"driven in the window: {r['kind']}")
    frozen = [r for r in rows if r["kind"] == "frozen"]
    near = sum(r["min_range_end_m"] < 2.5 for r in frozen)
    circling = sum(r["kind"] == "circling" for r in rows)
    print(f"{a.policy} on {a.scene}, {a.episodes} episodes (seed {a.seed}): {len(rows)} timeouts, "
          f"{len(frozen)} frozen ({near} of them with something within 2.5 m), {circling} circling, "
          f"{len(rows) - len(frozen) - circling} wandering")
    write_out(a, "timeouts", rows)


if __name__ == "__main__":
    main()
