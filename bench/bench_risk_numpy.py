"""Micro benchmark of the numpy risk path (one CPU core): real risk (eq. 5-7), score grid
(eq. 8-10), DP path (eq. 11-12), corrected action (eq. 15-19) and a full activated
RiskCorrector.decide. Prints the median per-call time of each over many calls.

Usage: python bench/bench_risk_numpy.py [--calls 5000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from crar_common.risk import (  # noqa: E402
    RiskConfig,
    RiskCorrector,
    compute_real_risk,
    compute_score_grid,
    corrected_action,
    min_score_path,
)


def synthetic_scans(n: int, seed: int = 0) -> list[np.ndarray]:
    """Scans with a few obstacles (random segments at random ranges), float32[180]."""
    rng = np.random.default_rng(seed)
    scans = []
    for _ in range(n):
        s = np.full(180, 3.5, dtype=np.float32)
        for _ in range(rng.integers(1, 6)):
            a, w = int(rng.integers(0, 180)), int(rng.integers(2, 30))
            s[np.arange(a, a + w) % 180] = rng.uniform(0.2, 3.4)
        scans.append(s)
    return scans


def median_us(fn, args_list, calls: int, repeats: int) -> float:
    """Median over `repeats` batches of the mean per-call time of `calls` calls, microseconds."""
    n = len(args_list)
    for i in range(min(calls, 200)):  # warm-up (caches, branch predictors)
        fn(*args_list[i % n])
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for i in range(calls):
            fn(*args_list[i % n])
        per_call.append((time.perf_counter_ns() - t0) / calls / 1e3)
    return statistics.median(per_call)


def single_call_median_us(fn, args_list, calls: int) -> float:
    """Median of individually timed calls, microseconds (includes timer overhead ~0.1 us)."""
    n = len(args_list)
    ts = []
    for i in range(calls):
        a = args_list[i % n]
        t0 = time.perf_counter_ns()
        fn(*a)
        ts.append(time.perf_counter_ns() - t0)
    return statistics.median(ts) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = RiskConfig()
    scans = synthetic_scans(256)
    rng = np.random.default_rng(1)
    goals = rng.uniform(-np.pi, np.pi, len(scans)).tolist()
    grids = [compute_score_grid(s, g, cfg) for s, g in zip(scans, goals, strict=True)]
    paths = [min_score_path(g, cfg.max_jump)[0] for g in grids]
    gate = RiskCorrector(cfg)

    def decide(scan, goal):
        gate.k_eta = 0  # keep it active
        return gate.decide(0.9, (0.0, 0.0, 0.0), (False, False, False), scan, goal,
                           v=1.0, omega=0.0, v_prev=1.0, omega_prev=0.3)

    def pipeline(scan, goal):  # real risk + measurement + correction, without the gate object
        compute_real_risk(scan, cfg)
        cols, _ = min_score_path(compute_score_grid(scan, goal, cfg), cfg.max_jump)
        return corrected_action(cols, 1.0, 0.3, cfg)

    cases = [
        ("compute_real_risk", lambda s: compute_real_risk(s, cfg), [(s,) for s in scans]),
        ("compute_score_grid", lambda s, g: compute_score_grid(s, g, cfg),
         list(zip(scans, goals, strict=True))),
        ("min_score_path", lambda g: min_score_path(g, cfg.max_jump), [(g,) for g in grids]),
        ("corrected_action", lambda p: corrected_action(p, 1.0, 0.3, cfg), [(p,) for p in paths]),
        ("risk+measure+correct", pipeline, list(zip(scans, goals, strict=True))),
        ("RiskCorrector.decide (activated)", decide, list(zip(scans, goals, strict=True))),
    ]
    print(f"numpy {np.__version__}; {args.calls} calls x {args.repeats} repeats; "
          "median per call in microseconds")
    print(f"{'function':36s} {'batch median':>13s} {'single-call median':>19s}")
    for name, fn, a in cases:
        b = median_us(fn, a, args.calls, args.repeats)
        s = single_call_median_us(fn, a, args.calls)
        print(f"{name:36s} {b:10.1f} us {s:16.1f} us")


if __name__ == "__main__":
    main()
