"""The engine's costs on this machine: the acting core per control step (B = 1, and per robot at
B = 16), and the local wiring's env steps/s while learning (actor + learner in one process).

    python bench/bench_engine.py [--steps 3000] [--reps 3] [--utd 1.0]

Medians of --reps repeats, all in one run; the local-wiring figure is env steps/s of a CRAR run
at the default config (warm-up 2000, learning from 1000, one torch thread) and --utd over its
first --steps steps, so learning takes up the later part.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def core_cost(reps: int) -> dict[str, float]:
    from crar_common.acting import SensorInput, act_batch, initial_state
    from crar_common.models import load_model

    params = load_model("models/paper/crar-s0").params
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.3, 3.5, (256, 180)).astype(np.float32)
    out = {}
    for b in (1, 16):
        states = [initial_state(params) for _ in range(b)]
        runs = []
        for _ in range(reps):
            t0 = time.perf_counter()
            for k in range(200):
                xs = [SensorInput(scans[(k + i) % 256], 5.0, 0.3, 0.5, 0.1) for i in range(b)]
                _, _, states = act_batch(params, states, xs, correct=True)
            runs.append((time.perf_counter() - t0) / 200 / b * 1e3)
        out[f"core_ms_per_robot_B{b}"] = statistics.median(runs)
    return out


def local_throughput(steps: int, reps: int, utd: float) -> float:
    import torch

    from crar_common.run_config import make_config
    from crar_common.training.local import LocalTrainer

    rates = []
    for r in range(reps):
        with tempfile.TemporaryDirectory() as d:
            t = LocalTrainer(make_config("crar", torch_threads=1, eval_every=0, checkpoint_every=0, seed=r, utd=utd), d,
                             progress=False, tensorboard=False)
            torch.set_num_threads(1)
            t0 = time.perf_counter()
            while t.env_steps < steps:
                t.actor.step()
                t.learner.step(max_updates=None)
            rates.append(t.env_steps / (time.perf_counter() - t0))
            t.close()
    return statistics.median(rates)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--utd", type=float, default=1.0, help="learner updates per env step (the 300-episode reproduction ran 0.5)")
    a = ap.parse_args()
    for k, v in core_cost(5).items():
        print(f"{k}: {v:.3f} ms")
    print(f"local wiring, first {a.steps} env steps of CRAR (utd {a.utd}, 1 thread): "
          f"{local_throughput(a.steps, a.reps, a.utd):.0f} env steps/s (median of {a.reps})")


if __name__ == "__main__":
    main()
