"""Parsing an ``/act`` or ``/act/batch`` body into the acting core's steps, in process: the
scan lexer (``services/api/jsonscan.py``) against the paths it replaces, on the same bodies.

  * lexer: ``_fast_act`` / ``_fast_batch`` as the routes run them (lex, orjson of the rest, the
    hand checks);
  * orjson: the whole body by orjson, the same hand checks, the scans' lists copied into one
    array (the path a body the lexer declines takes for ``/act/batch``);
  * pydantic: ``model_validate_json`` and the conversion to steps (every other body, and
    ``/act`` before the lexer).

Scans are written with 3 decimals (a LiDAR driver's millimetres), and for the batch also as
``repr`` of float64 (17 significant digits: the lexer declines them, so that row is its fallback).
Medians of --reps timings of --calls calls each, one run.

    python bench/bench_parse.py [--reps 9] [--calls 2000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import orjson  # noqa: E402

from services.api import jsonscan  # noqa: E402
from services.api.routes import acting as r  # noqa: E402
from services.api.schemas import ActRequest, BatchRequest  # noqa: E402


def _robot(rng: np.random.Generator, j: int, decimals: int | None) -> dict:
    s = rng.uniform(0.12, 3.5, 180)
    return {"robot_id": f"robot-{j}", "scan": (s if decimals is None else s.round(decimals)).tolist(),
            "goal": {"distance": round(float(rng.uniform(0.5, 9.0)), 4), "angle": round(float(rng.uniform(-3, 3)), 4)},
            "velocity": {"v": round(float(rng.uniform(0, 1)), 4), "omega": round(float(rng.uniform(-1, 1)), 4)}}


def _timed(fn, body: bytes, calls: int, reps: int) -> float:
    """Median microseconds per call."""
    for _ in range(50):
        fn(body)
    runs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn(body)
        runs.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(runs)


def _orjson_batch(body: bytes):
    return r._fast_items(orjson.loads(body)["robots"], False)


def _pydantic_batch(body: bytes):
    return [r._step_input(x, False) for x in BatchRequest.model_validate_json(body).robots]


def _orjson_act(body: bytes):
    return r._fast_items([orjson.loads(body)], False)


def _pydantic_act(body: bytes):
    return [r._step_input(ActRequest.model_validate_json(body), False)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--calls", type=int, default=2000)
    a = ap.parse_args()
    if not jsonscan.ENABLED:
        sys.exit("the scan lexer is off (CRAR_JIT=0 or no numba): nothing to compare")
    jsonscan.warm_up()
    rng = np.random.default_rng(0)
    one = orjson.dumps(_robot(rng, 0, 3))
    batch3 = orjson.dumps({"robots": [_robot(rng, j, 3) for j in range(16)]})
    batch17 = orjson.dumps({"robots": [_robot(rng, j, None) for j in range(16)]})
    assert r._fast_act(one, False) is not None and r._fast_batch(batch3, False) is not None
    assert jsonscan.lex(batch17, 180) is None  # declined: the fallback row below
    for items, ref in ((r._fast_batch(batch3, False), _pydantic_batch(batch3)),
                       (r._fast_act(one, False), _pydantic_act(one))):  # the same steps either way
        for x, y in zip(items, ref, strict=True):
            assert np.array_equal(x.scan, y.scan) and (x.robot_id, x.rho, x.phi, x.v, x.omega) == \
                (y.robot_id, y.rho, y.phi, y.v, y.omega)
    small = max(a.calls // 16, 50)
    rows = [
        ("/act, 3 decimals", "lexer", _timed(lambda b: r._fast_act(b, False), one, a.calls, a.reps)),
        ("/act, 3 decimals", "orjson + hand checks", _timed(_orjson_act, one, a.calls, a.reps)),
        ("/act, 3 decimals", "pydantic", _timed(_pydantic_act, one, a.calls, a.reps)),
        ("/act/batch of 16, 3 decimals", "lexer", _timed(lambda b: r._fast_batch(b, False), batch3, small, a.reps)),
        ("/act/batch of 16, 3 decimals", "orjson + hand checks", _timed(_orjson_batch, batch3, small, a.reps)),
        ("/act/batch of 16, 3 decimals", "pydantic", _timed(_pydantic_batch, batch3, small, a.reps)),
        ("/act/batch of 16, repr floats", "declined, then orjson", _timed(lambda b: r._fast_batch(b, False), batch17,
                                                                          small, a.reps)),
        ("/act/batch of 16, repr floats", "pydantic", _timed(_pydantic_batch, batch17, small, a.reps)),
    ]
    print(f"| body | path | us per call (median of {a.reps}) |\n|---|---|---|")
    for body, path, us in rows:
        print(f"| {body} | {path} | {us:.1f} |")


if __name__ == "__main__":
    main()
