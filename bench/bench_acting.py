"""The acting core's cost per robot and control step (``act_batch``: observation, risk, predictor,
policy and, with the correction on, Algorithm 1's gate and a*), one robot at a time (B = 1) and 16
robots per call, correction on and off, on a shipped model's weights.

    python bench/bench_acting.py [--model models/crar] [--rounds 5]
    python bench/bench_acting.py --against ../other-checkout     # this code against another commit's

Each measurement runs in a fresh process with the code it measures (``--against DIR`` imports
``crar_common`` from DIR, a checkout of another commit); with ``--against`` the two alternate round
by round, so both see the same machine, and the medians over the rounds are printed with their
ratio. The scans are random (0.3-3.5 m), so the gate fires on most steps when the correction is
on; the states carry over from step to step as a robot's do.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = [(False, 1), (False, 16), (True, 1), (True, 16)]  # (correction on, robots per call)


def worker(code: Path, model: Path, steps: int, reps: int) -> dict[str, float]:
    """us per robot and step for each case, the median of ``reps`` loops of ``steps`` calls."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.path.insert(0, str(code))
    import time

    import numpy as np

    from crar_common.acting import SensorInput, act_batch, initial_state
    from crar_common.models import load_model

    params = load_model(model).params
    scans = np.random.default_rng(0).uniform(0.3, 3.5, (256, 180)).astype(np.float32)
    out = {}
    for correct, b in CASES:
        states = [initial_state(params) for _ in range(b)]
        for k in range(20):  # warm-up: compiled kernels, caches
            _, _, states = act_batch(params, states, [SensorInput(scans[(k + i) % 256], 5.0, 0.3, 0.5, 0.1)
                                                      for i in range(b)], correct=correct)
        runs = []
        for _ in range(reps):
            t0 = time.perf_counter()
            for k in range(steps):
                xs = [SensorInput(scans[(k + i) % 256], 5.0, 0.3, 0.5, 0.1) for i in range(b)]
                _, _, states = act_batch(params, states, xs, correct=correct)
            runs.append((time.perf_counter() - t0) / steps / b * 1e6)
        out[f"correct={correct} B={b}"] = statistics.median(runs)
    return out


def measure(code: Path, model: Path, steps: int, reps: int) -> dict[str, float]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--code", str(code), "--model", str(model),
           "--steps", str(steps), "--reps", str(reps)]
    r = subprocess.run(cmd, cwd=code, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "crar")
    ap.add_argument("--against", type=Path, help="another checkout whose acting core to measure beside this one")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--code", type=Path, default=ROOT, help=argparse.SUPPRESS)
    a = ap.parse_args()
    model = a.model.resolve()
    if a.worker:
        print(json.dumps(worker(a.code.resolve(), model, a.steps, a.reps)))
        return
    codes = {"this": ROOT} if a.against is None else {"other": a.against.resolve(), "this": ROOT}
    got: dict[str, list[dict[str, float]]] = {k: [] for k in codes}
    for r in range(a.rounds):
        for name, code in codes.items():
            got[name].append(measure(code, model, a.steps, a.reps))
        print(f"round {r + 1} of {a.rounds} done", file=sys.stderr)
    print(f"acting core, us per robot and control step (medians of {a.rounds} rounds; model {a.model})")
    for case in got["this"][0]:
        this = statistics.median(x[case] for x in got["this"])
        line = f"  {case:>18}: {this:8.1f} us"
        if a.against is not None:
            other = statistics.median(x[case] for x in got["other"])
            line += f"   {a.against}: {other:8.1f} us   this / that {this / other:.2f}"
        print(line)


if __name__ == "__main__":
    main()
