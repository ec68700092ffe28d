"""Issue 13's levers for the learner update, measured, not assumed (medians, interleaved rounds,
one run on a quiet machine):

    python bench/bench_learner_levers.py [--threads 2] [--iters 30] [--rounds 5]

Rows: the TD3 update at batch 512 as it is (Adam foreach), with fused Adam, with the twin
critics as one batched network (one bmm per layer instead of two matmuls), and the predictor
update (whose cost an every-k-th-step schedule would divide by k).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch import nn  # noqa: E402

from crar_common.agents import RiskPredictorLearner, TD3Config, TD3Learner  # noqa: E402
from crar_common.agents.config import PredictorConfig  # noqa: E402


class TwinQ(nn.Module):
    """Two critics as one network: weights [2, in, out], one baddbmm per layer."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        dims = [in_dim, *hidden, 1]
        self.w = nn.ParameterList(nn.Parameter(torch.randn(2, a, b) / a ** 0.5) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.b = nn.ParameterList(nn.Parameter(torch.zeros(2, 1, b)) for b in dims[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x [B, in] -> [2, B]
        h = x.unsqueeze(0).expand(2, -1, -1)
        for i, (w, b) in enumerate(zip(self.w, self.b, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < len(self.w) - 1:
                h = torch.relu(h)
        return h.squeeze(-1)


class Batch(NamedTuple):
    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor


def batch(n: int, cfg: TD3Config) -> Batch:
    g = torch.Generator().manual_seed(0)
    o = torch.rand(n, cfg.obs_dim, generator=g)
    return Batch(o, torch.rand(n, 2, generator=g) * 2 - 1, torch.randn(n, generator=g),
                 torch.rand(n, cfg.obs_dim, generator=g), (torch.rand(n, generator=g) < 0.01).float())


def twin_update(q: TwinQ, q_t: TwinQ, actor, actor_t, opt, b: Batch, cfg: TD3Config, step: int):
    with torch.no_grad():
        a2 = (actor_t(b.next_obs) + (torch.randn(b.action.shape) * cfg.target_noise).clamp(
            -cfg.noise_clip, cfg.noise_clip)).clamp(-1, 1)
        y = b.reward + cfg.gamma * (1 - b.terminated) * q_t(torch.cat([b.next_obs, a2], -1)).min(0).values
    qs = q(torch.cat([b.obs, b.action], -1))
    loss = F.mse_loss(qs, y.expand(2, -1), reduction="none").mean(1).sum()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return loss


def timed(fn, iters: int) -> list[float]:
    out = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = TD3Config()
    b = batch(cfg.batch_size, cfg)
    base = TD3Learner(cfg)
    fused = TD3Learner(cfg)
    fused.actor_opt = torch.optim.Adam(fused.actor.parameters(), lr=cfg.actor_lr, fused=True)
    fused.critic_opt = torch.optim.Adam(fused.critics.parameters(), lr=cfg.critic_lr, fused=True)
    q = TwinQ(cfg.obs_dim + cfg.act_dim, tuple(cfg.hidden))
    q_t = copy.deepcopy(q).requires_grad_(False)
    q_opt = torch.optim.Adam(q.parameters(), lr=cfg.critic_lr, foreach=True)
    actor, actor_t = base.actor, base.actor_target
    pcfg = PredictorConfig()
    pred = RiskPredictorLearner(pcfg)
    n = pcfg.batch_size
    scans, feats = torch.rand(n, 3, 180) * 3.5, torch.rand(n, 6)
    labels, masks = torch.rand(n, 3), torch.ones(n, 3)
    steps = {
        "TD3 update, critic + actor every 2nd (as is, Adam foreach)": lambda: base.update(b),
        "TD3 update with fused Adam": lambda: fused.update(b),
        "critic step alone, two QNets (as is)": lambda: base_critic(base, b),
        "critic step alone, twin critics batched (bmm)": lambda: twin_update(q, q_t, actor, actor_t, q_opt, b, cfg, 0),
        "predictor update (batch 256)": lambda: pred.update(scans, feats, labels, masks),
    }
    res = {k: [] for k in steps}
    for fn in steps.values():
        timed(fn, 5)
    for _ in range(a.rounds):
        for k, fn in steps.items():
            res[k] += timed(fn, a.iters)
    print(f"torch {torch.__version__}, {a.threads} threads; medians of {a.rounds} x {a.iters} (ms)")
    for k, v in res.items():
        print(f"  {statistics.median(v):7.2f}  {k}")


def base_critic(learner: TD3Learner, b: Batch) -> None:
    y = learner.td_target(b)
    loss = sum(F.mse_loss(c(b.obs, b.action), y) for c in learner.critics)
    learner.critic_opt.zero_grad(set_to_none=True)
    loss.backward()
    learner.critic_opt.step()


if __name__ == "__main__":
    main()
