"""The share of eq. (28)'s risk term in the episode return (not a timed test).

    python bench/bench_reward_share.py [--episodes 50] [--scene generated] [--rho-max 10]
        [--driver goal|crar ...] [--correct] [--variant NAME:key=value,... ...]

Drives ``--episodes`` seeded episodes per driver ("goal": the goal seeker; "crar": the shipped
``models/paper/crar`` policy, its predictor trained with the paper's risk') and per RiskConfig variant
(default: the paper's constants and the reach option), the acting core observing every step as in
training, the correction off unless ``--correct``. Each step's return is the environment's reward
terms (eq. 27-34, ``info["reward_terms"]``) plus the acting core's risk term of eq. (28)
(-e^{-sigma} r_risk once risk' >= k_risk held t_cons steps; the actor loop adds it the same way).
Prints per variant and driver the mean return per episode, each term's mean per episode and its
share of the summed magnitudes, and how often the risk term fired.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.acting import ActingParams, SensorInput  # noqa: E402
from crar_common.agent import CRARAgent  # noqa: E402
from crar_common.agents.policy import InferencePolicy, to_norm_action  # noqa: E402
from crar_common.baselines import GoalSeekPolicy  # noqa: E402
from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.models import load_model  # noqa: E402
from crar_common.run_config import make_config, with_fields  # noqa: E402
from crar_common.scenes import episode_seed  # noqa: E402

DEFAULT_VARIANTS = ("paper:", "reach:l_leng_mode=reach")  # l_reach at its default, 3.4 m


def run(params: ActingParams, driver: str, scene: str, episodes: int, seed: int, correct: bool) -> dict:
    """Sums over ``episodes`` episodes: each reward term, the risk term, steps, risk firings."""
    cfg = params.cfg
    env = NavEnv(scene, cfg.env)
    r = cfg.env.robot
    sums: dict[str, float] = defaultdict(float)
    steps = fired = 0
    outcomes: dict[str, int] = defaultdict(int)
    try:
        for i in range(episodes):
            obs, info = env.reset(seed=episode_seed(seed, i), options={"index": i})
            agent = CRARAgent(params, correction=correct)
            goal = GoalSeekPolicy()
            goal.reset(env)
            while True:
                o = agent.observe(SensorInput.from_info(info))
                a_n = to_norm_action(goal.act(obs, info), r.v_max, r.omega_max) if driver == "goal" else None
                res = agent.act(o, correct=correct, a_n=a_n)
                obs, _, term, trunc, info = env.step(res.action)
                for k, v in info["reward_terms"].items():
                    sums[k] += v
                sums["risk"] += res.risk_penalty  # eq. (28)'s risk term, from the acting core
                fired += res.risk_penalty != 0.0
                steps += 1
                if term or trunc:
                    outcomes[info["event"] or "truncated"] += 1
                    break
    finally:
        env.close()
    return {"sums": dict(sums), "steps": steps, "fired": fired, "outcomes": dict(outcomes), "episodes": episodes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--scene", default="generated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rho-max", type=float, default=10.0, help="EnvConfig.rho_max (m); 'generated' needs > 0")
    ap.add_argument("--driver", nargs="*", default=["goal", "crar"], choices=["goal", "crar"])
    ap.add_argument("--correct", action="store_true", help="the correction on (k_eta never switches it off)")
    ap.add_argument("--variant", action="append", default=[], help="NAME:key=value,... (repeatable)")
    a = ap.parse_args()
    model = load_model("paper/crar").params if "crar" in a.driver else None
    print(f"scene {a.scene}, {a.episodes} episodes, seed {a.seed}, rho_max {a.rho_max}, correction "
          f"{'on' if a.correct else 'off'}")
    for text in a.variant or DEFAULT_VARIANTS:
        name, _, rest = text.partition(":")
        pairs = [p for p in rest.split(",") if p]
        for driver in a.driver:
            t0 = time.perf_counter()
            base = make_config("crar") if driver == "goal" else model.cfg
            risk = with_fields(dataclasses.replace(base.risk, k_eta_max=10**9), pairs, "risk")
            cfg = dataclasses.replace(base, risk=risk, env=dataclasses.replace(base.env, rho_max=a.rho_max))
            if driver == "goal":
                params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
            else:
                params = dataclasses.replace(model, cfg=cfg)
            res = run(params, driver, a.scene, a.episodes, a.seed, a.correct)
            s, n = res["sums"], res["episodes"]
            total_abs = sum(abs(v) for v in s.values())
            ret = sum(s.values()) / n
            terms = sorted(s, key=lambda k: -abs(s[k]))
            print(f"\n[{name}] {' '.join(pairs) or 'paper constants'}, driver {driver}: return/episode {ret:.1f}, "
                  f"steps/episode {res['steps'] / n:.0f}, risk term fired on {res['fired'] / max(res['steps'], 1):.0%} "
                  f"of steps, outcomes {res['outcomes']} ({time.perf_counter() - t0:.0f} s)")
            print("| term | per episode | share of sum |term| |")
            print("|---|---|---|")
            for k in terms:
                print(f"| {k} | {s[k] / n:.2f} | {abs(s[k]) / total_abs:.0%} |")


if __name__ == "__main__":
    main()
