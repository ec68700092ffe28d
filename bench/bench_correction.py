"""Does the Risk Correction prevent collisions? (not a timed test)

    python bench/bench_correction.py [--episodes 100] [--scene train] [--set k_risk=0.2 ...]
    python bench/bench_correction.py --policy models/paper/crar-s0 --scene test1
    python bench/bench_correction.py --scene generated --rho-max 10 --episodes 200 \
        --variant paper: --variant reach:l_leng_mode=reach,omega_per=second,omega_from=path

1. The goal-seeking sanity policy (blind: straight at the goal) on --episodes seeded episodes,
   with and without the correction of Algorithm 1 as a shield (its k_eta never switches it
   off here). The bar: the correction cuts collisions by at least half.
2. With --policy: a trained policy on --scene with the correction on (deploy-time shield) and
   off. The bar: not worse with it on.
Prints one table row per run (the Table III columns plus corrections per episode), the mean
executed speed over every step (and as a share of the uncorrected run's), and on corrected steps
the mean v* and |omega*| (steering or braking).

``--variant NAME:key=value,key=value`` (repeatable) runs the corrected policy once per variant of
RiskConfig (on top of --set), against one uncorrected run; without it, one variant (--set).
``--profile general`` starts from that profile's config (run_config.PROFILES) instead of the
paper's; ``--rho-max`` sets EnvConfig.rho_max (the scene family "generated" needs rho_max > 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from crar_common.acting import ActingParams, SensorInput  # noqa: E402
from crar_common.agent import CRARAgent  # noqa: E402
from crar_common.agents.policy import InferencePolicy, to_norm_action  # noqa: E402
from crar_common.baselines import GoalSeekPolicy  # noqa: E402
from crar_common.evaluation import evaluate  # noqa: E402
from crar_common.metrics import format_row  # noqa: E402
from crar_common.models import load_model  # noqa: E402
from crar_common.run_config import build_config, with_fields  # noqa: E402


class Shielded:
    """A proposal policy (goal-seeking, or a trained one) with the acting core's correction."""

    def __init__(self, params: ActingParams, proposal=None, correct: bool = True, name: str = ""):
        self.params, self.proposal, self.correct = params, proposal, correct
        self.name = name
        self.corrections = 0
        self.steps = 0
        self.v_sum = 0.0  # m/s, executed v over every step
        self.v_star_sum = 0.0  # m/s, v* over the corrected steps
        self.w_star_sum = 0.0  # rad/s, |omega*| over the corrected steps
        self.risk_penalty = 0.0  # eq. (28)'s risk term, summed (the acting core's)

    def reset(self, env) -> None:
        self.agent = CRARAgent(self.params)
        if self.proposal is not None:
            self.proposal.reset(env)

    def act(self, obs, info):
        o = self.agent.observe(SensorInput.from_info(info))
        a_n = None
        if self.proposal is not None:
            r = self.params.cfg.env.robot
            a_n = to_norm_action(self.proposal.act(obs, info), r.v_max, r.omega_max)
        res = self.agent.act(o, correct=self.correct, a_n=a_n)
        self.corrections += res.corrected
        self.steps += 1
        self.v_sum += float(res.action[0])
        self.risk_penalty += res.risk_penalty
        if res.corrected:
            self.v_star_sum += float(res.action[0])
            self.w_star_sum += abs(float(res.action[1]))
        return res.action

    def stats(self) -> dict:
        n = max(self.corrections, 1)
        return {"mean_v": self.v_sum / max(self.steps, 1), "v_star": self.v_star_sum / n,
                "omega_star": self.w_star_sum / n, "steps": self.steps, "corrections": self.corrections}


def hits(result: dict) -> str:
    """Collisions by what was hit: pedestrian, mover, or the static kind (rack, shelf, wall...)."""
    c = Counter(re.sub(r"\d+$", "", e.hit or "?") for e in result["episodes"] if e.outcome == "collision")
    return ", ".join(f"{k} {v}" for k, v in c.most_common()) or "none"


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, rest = text.partition(":")
    return name, [p for p in rest.split(",") if p]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--scene", default="train")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", default=None, help="a trained checkpoint instead of the goal-seeker")
    ap.add_argument("--set", nargs="*", default=[], help="RiskConfig overrides, e.g. k_risk=0.2")
    ap.add_argument("--variant", action="append", default=[], help="NAME:key=value,... (repeatable)")
    ap.add_argument("--profile", default="paper", help="the run_config profile to start from (goal seeker)")
    ap.add_argument("--rho-max", type=float, default=None, help="EnvConfig.rho_max (m)")
    a = ap.parse_args()
    if a.policy:
        base_params = load_model(a.policy).params
        cfg = base_params.cfg
        proposal = None
    else:
        cfg = build_config("crar", profile=a.profile)
        base_params = None
        proposal = GoalSeekPolicy()
    if a.rho_max is not None:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, rho_max=a.rho_max))

    def params_for(pairs: list[str]) -> ActingParams:
        # the shield never switches off here
        risk = with_fields(dataclasses.replace(cfg.risk, k_eta_max=10**9), a.set + pairs, "risk")
        c = dataclasses.replace(cfg, risk=risk)
        if base_params is not None:
            return dataclasses.replace(base_params, cfg=c)
        return ActingParams.from_policy(c, InferencePolicy(c.td3, c.predictor, c.env.robot))

    variants = [parse_variant(v) for v in a.variant] or [("", [])]
    label = "goal" if proposal else Path(a.policy).name
    print(f"scene {a.scene}, {a.episodes} episodes, seed {a.seed}, profile {a.profile}, rho_max {cfg.env.rho_max}, "
          f"risk overrides {a.set or 'none'}")
    t0 = time.perf_counter()
    base = Shielded(params_for([]), proposal, False, label)
    full0 = evaluate(base, a.scene, a.episodes, a.seed, cfg.env, progress=False)
    res0 = full0["aggregate"]
    s0 = base.stats()
    print(format_row(base.name, a.scene, res0), f"  mean v {s0['mean_v']:.3f} m/s  ({time.perf_counter() - t0:.0f} s)")
    print(f"collisions by what was hit: {hits(full0)}")
    for name, pairs in variants:
        t0 = time.perf_counter()
        pol = Shielded(params_for(pairs), proposal, True, f"{label}+RC{' ' + name if name else ''}")
        full = evaluate(pol, a.scene, a.episodes, a.seed, cfg.env, progress=False)
        agg = full["aggregate"]
        s = pol.stats()
        cr0, cr1 = res0["CR"], agg["CR"]
        cut = format(1 - cr1 / cr0, ".0%") if cr0 else "n/a"
        print(f"\n[{name or 'set'}] {' '.join(a.set + pairs) or 'none'}")
        print(format_row(pol.name, a.scene, agg), f"  corrections/episode {pol.corrections / a.episodes:.1f}")
        print(f"collision rate {cr0:.2f} -> {cr1:.2f} (cut by {cut}); success rate {res0['SR']:.2f} -> "
              f"{agg['SR']:.2f}; mean v {s0['mean_v']:.3f} -> {s['mean_v']:.3f} m/s "
              f"({s['mean_v'] / s0['mean_v']:.0%} kept); corrected steps {s['corrections'] / max(s['steps'], 1):.0%}, "
              f"mean v* {s['v_star']:.2f} m/s, mean |omega*| {s['omega_star']:.2f} rad/s "
              f"({time.perf_counter() - t0:.0f} s)")
        print(f"collisions by what was hit: {hits(full)}")


if __name__ == "__main__":
    main()
