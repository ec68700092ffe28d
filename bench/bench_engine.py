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


def core_cost(reps: int) -> dict[str, float]:
    """ms per robot and step with the correction on, B = 1 and 16 (bench_acting.py's loop)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_acting import worker

    root = Path(__file__).resolve().parents[1]
    got = worker(root, root / "models" / "paper" / "crar-s0", 200, reps)
    return {f"core_ms_per_robot_B{b}": got[f"correct=True B={b}"] / 1e3 for b in (1, 16)}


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
