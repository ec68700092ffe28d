"""Does the critic believe its policy? Q(s, pi(s)) against the return the policy then earns.

    python tools/q_bias.py --checkpoint runs/repro/paper/train/ddpg-s0/checkpoints/ckpt-001000 \\
        --scene test1 [--episodes 20] [--seed 0] [--out runs/qbias/ddpg-s0.json]

Needs a full checkpoint (``trainer.pt`` beside the weights: the critics; a run's own
``checkpoints/ckpt-<n>`` or a copy that kept ``trainer.pt``, as in ``docs/results-data/analysis/qbias/``; not a weights-only export). Replays the same seeded
episodes as ``crar eval`` with the policy alone (no exploration, no correction) and, at every
step t, compares the first critic's value of the state and the action taken, Q1(s_t, a_t), with
the discounted return that followed, G_t = sum_k gamma^k r_{t+k}: the reward the learner sees
(eq. 27-28, the risk term included, ``actor_loop.timeout_for_learning`` for the time limit), to the
episode's end. A critic that overestimates (Fujimoto et al. 2018: the failure TD3's twin critics
address) has Q well above G. Prints the mean and median of Q - G over all steps and at t = 0.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.acting.observation import SensorInput  # noqa: E402
from crar_common.agents.td3 import TD3Learner  # noqa: E402
from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.evaluation import CheckpointPolicy, eval_reset  # noqa: E402
from crar_common.training.actor_loop import timeout_for_learning  # noqa: E402


def discounted_returns(rewards: list[float], gamma: float) -> list[float]:
    """G_t = r_t + gamma * G_{t+1}, G after the last step = 0 (the episode ended there)."""
    out, g = [0.0] * len(rewards), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


def q_bias(checkpoint: Path, scene: str, episodes: int, seed: int) -> dict:
    ckpt = Path(checkpoint)
    if not (ckpt / "trainer.pt").is_file():
        raise FileNotFoundError(f"{ckpt}: no trainer.pt (the critics); use a run's own checkpoints/ckpt-<n>")
    pol = CheckpointPolicy(ckpt)
    cfg = pol.cfg
    td3 = TD3Learner(cfg.td3, seed=cfg.train.seed)
    td3.load_state_dict(torch.load(ckpt / "trainer.pt", map_location="cpu", weights_only=False)["td3"])
    critic = td3.critics[0].eval()
    env = NavEnv(scene, cfg.env)
    per_ep = []
    for i in range(episodes):
        _, info = env.reset(**eval_reset(seed, i))
        pol.reset(env)
        obs_l, act_l, rew = [], [], []
        while True:
            o = pol.agent.observe(SensorInput.from_info(info))
            res = pol.agent.act(o, correct=False)
            obs_l.append(o.obs)
            act_l.append(res.action_norm)
            _, r, term, trunc, info = env.step(res.action)
            r, _ = timeout_for_learning(r + res.risk_penalty, term, trunc, info, cfg.env.reward.overtime)
            rew.append(r)
            if term or trunc:
                break
        with torch.inference_mode():
            q = critic(torch.from_numpy(np.stack(obs_l)), torch.from_numpy(np.stack(act_l))).reshape(-1).numpy()
        g = discounted_returns(rew, cfg.td3.gamma)
        per_ep.append({"index": i, "event": info["event"], "steps": len(rew), "q0": float(q[0]), "g0": g[0],
                       "bias": [float(a - b) for a, b in zip(q, g, strict=True)]})
    env.close()
    allb = [b for e in per_ep for b in e["bias"]]
    b0 = [e["q0"] - e["g0"] for e in per_ep]
    return {"checkpoint": str(ckpt), "algo": cfg.td3.algo, "variant": cfg.variant.name, "scene": scene,
            "episodes": episodes, "seed": seed, "gamma": cfg.td3.gamma, "steps": len(allb),
            "mean_bias": statistics.fmean(allb), "median_bias": statistics.median(allb),
            "mean_bias_t0": statistics.fmean(b0), "mean_q0": statistics.fmean(e["q0"] for e in per_ep),
            "mean_g0": statistics.fmean(e["g0"] for e in per_ep),
            "events": {ev: sum(e["event"] == ev for e in per_ep) for ev in sorted({e["event"] for e in per_ep})},
            "per_episode": [{k: v for k, v in e.items() if k != "bias"} for e in per_ep]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--scene", default="test1")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        r = q_bias(a.checkpoint, a.scene, a.episodes, a.seed)
    except (FileNotFoundError, ValueError) as e:
        ap.error(str(e))
    print(f"{r['variant']} ({r['algo']}) on {a.scene}, {a.episodes} episodes, {r['steps']} steps, events {r['events']}")
    print(f"Q1(s,a) - G: mean {r['mean_bias']:.2f}, median {r['median_bias']:.2f}; at t=0: Q {r['mean_q0']:.2f}, "
          f"G {r['mean_g0']:.2f}, Q - G {r['mean_bias_t0']:.2f}")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
