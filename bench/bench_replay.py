"""Replay ingest + drain through Redis, end to end, with full CRAR records (1,421 B each):
encode -> XADD (pipelined, an actor's writer) in one process, XREAD -> decode -> local buffer
(the learner's source) in another, against a redis-server started here on a free port.

    python bench/bench_replay.py --transitions 200000 --chunk 64 --runs 3

Reports transitions/s from the producer's first send to the consumer holding every transition.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

HASH = "benchbenchbench0"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_batch(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {"obs": rng.random((n, 35), np.float32), "action": rng.random((n, 2), np.float32),
            "reward": rng.random(n, np.float32), "next_obs": rng.random((n, 35), np.float32),
            "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool),
            "scans": (rng.random((n, 3, 180)) * 3.5).astype(np.float16), "feats": rng.random((n, 6), np.float32),
            "risk_labels": rng.random((n, 3), np.float32), "risk_masks": np.ones((n, 3), bool)}


def producer(url: str, run: str, total: int, chunk: int, start_evt) -> None:
    import redis

    from crar_common.transport.keys import Keys
    from crar_common.transport.replay import RedisReplayWriter

    client = redis.Redis.from_url(url)
    w = RedisReplayWriter(client, Keys(run), HASH, actor_id=1, capacity=total, chunk_size=chunk,
                          max_pending_rows=10 * chunk * 64)
    batch = make_batch(chunk)
    start_evt.wait()
    for _ in range(total // chunk):
        w.add_batch(batch, weights_version=1)
        if w.pending_rows >= 64 * chunk:  # one pipeline of 64 messages
            w.flush()
    w.flush()


def one_run(url: str, run: str, total: int, chunk: int) -> float:
    import redis

    from crar_common.transport.keys import Keys
    from crar_common.transport.replay import RedisReplaySource

    client = redis.Redis.from_url(url)
    client.delete(Keys(run).replay)
    src = RedisReplaySource(client, Keys(run), total, HASH)
    ev = mp.Event()
    p = mp.Process(target=producer, args=(url, run, total, chunk, ev))
    p.start()
    time.sleep(1.0)  # let the producer import and build its batch
    t0 = time.perf_counter()
    ev.set()
    while src.received < total:
        src.poll(block_ms=100, max_entries=256)
    dt = time.perf_counter() - t0
    p.join()
    assert len(src) == total and src.bad == 0
    return total / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--transitions", type=int, default=200_000)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    if shutil.which("redis-server") is None:
        raise SystemExit("redis-server not found")
    port = free_port()
    tmp = tempfile.mkdtemp()
    srv = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                            "--appendonly", "no", "--dir", tmp], stdout=subprocess.DEVNULL)
    time.sleep(0.5)
    url = f"redis://127.0.0.1:{port}/0"
    try:
        from crar_common.transport.codec import ROW_BYTES

        rates = [one_run(url, f"bench{i}", args.transitions, args.chunk) for i in range(args.runs)]
        for i, r in enumerate(rates):
            print(f"run {i}: {r:,.0f} transitions/s")
        med = statistics.median(rates)
        print(f"median: {med:,.0f} transitions/s ({med * ROW_BYTES / 1e6:.0f} MB/s of {ROW_BYTES}-byte records, "
              f"chunks of {args.chunk})")
    finally:
        srv.terminate()
        srv.wait()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
