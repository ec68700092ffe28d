"""Aggregate env steps/s of 1 and of 2 actor processes (the real `services.actor`, full CRAR acting
function: policy, predictor, real risk, gated correction, Redis replay), measured in one run.

    python bench/bench_actors.py --window 15 --variant crar

Weights are published once (no learner runs, so nothing else competes for the 2 cores); each
configuration's rate is read from the actors' heartbeats over the same window after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(url: str, run: str, n: int, variant: str, warmup: float, window: float) -> float:
    import redis

    from crar_common.run_config import make_config
    from crar_common.training.learner import CRARLearner
    from crar_common.transport.keys import Keys
    from crar_common.transport.weights import RedisWeightStore

    cfg = make_config(variant)
    client = redis.Redis.from_url(url)
    keys = Keys(run)
    RedisWeightStore(client, keys, cfg.hash).publish(CRARLearner(cfg).weights(), warmup=False,
                                                     trusted=[True, True, True], sigma_stage=3)
    env = {**os.environ, "CRAR_REDIS_URL": url, "CRAR_RUN_ID": run, "CRAR_VARIANT": variant,
           "CRAR_LOG_LEVEL": "WARNING", "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-m", "services.actor"], env={**env, "CRAR_ACTOR_ID": str(i)},
                              cwd=ROOT, stdout=subprocess.DEVNULL) for i in range(n)]

    def steps() -> int:
        return sum(json.loads(v).get("env_steps", 0) for v in client.hgetall(keys.actors).values())

    try:
        deadline = time.time() + 60
        while len(client.hgetall(keys.actors)) < n and time.time() < deadline:
            time.sleep(0.2)
        time.sleep(warmup)
        s0, t0 = steps(), time.perf_counter()
        time.sleep(window)
        s1, t1 = steps(), time.perf_counter()
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait(timeout=30)
    return (s1 - s0) / (t1 - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--window", type=float, default=15.0)
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--variant", default="crar")
    args = ap.parse_args()
    port, tmp = free_port(), tempfile.mkdtemp()
    srv = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--dir", tmp],
                           stdout=subprocess.DEVNULL)
    time.sleep(0.5)
    url = f"redis://127.0.0.1:{port}/0"
    try:
        one = measure(url, "one", 1, args.variant, args.warmup, args.window)
        two = measure(url, "two", 2, args.variant, args.warmup, args.window)
    finally:
        srv.terminate()
        srv.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"1 actor : {one:7.0f} env steps/s")
    print(f"2 actors: {two:7.0f} env steps/s aggregate")
    print(f"ratio   : {two / one:.2f}x (variant {args.variant}, window {args.window:.0f} s, {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
