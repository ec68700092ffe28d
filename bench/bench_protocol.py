"""The server's own work per ``/act`` call, in process: no kernel, no client, no network.

    python bench/bench_protocol.py --checkpoint models/crar

Sixteen connections of each protocol are driven on fake transports, each fed one pre-encoded
``/act`` a round (and one connection fed ``/act/batch`` calls of 16 robots); a round ends when
every connection has its response. Compared, on the same app and model:
  * ``crar``: what ``crar api`` serves with (``FastActProtocol``: /act answered in the protocol);
  * ``asgi``: the same app under uvicorn's httptools protocol with one-write responses
    (``CoalescingHttpTools``), /act through the ASGI cycle and the app's middleware;
  * ``plain``: the plain FastAPI anchor of ``bench/bench_api.py`` (the same request schema,
    answering constants) under uvicorn's httptools protocol;
  * ``act_many``: ``Navigator.act_many`` of the same 16 robots, per robot.
Medians over ``--repeats`` x ``--rounds`` rounds, each round running every case once, in an order
that rotates from round to round (so a drift of the machine's speed meets them all, and no case
always follows the same one); microseconds per call.
What ``bench/bench_api.py`` adds on top (the kernel's socket work, the client's CPU on the same
cores) is the same for every protocol.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_api import TOKEN, bodies, plain_app, raw_request  # noqa: E402 - after the path


class FakeTransport(asyncio.Transport):
    """Collects what the protocol writes; never closes by itself."""

    def __init__(self) -> None:
        super().__init__()
        self.out: list[bytes] = []
        self.closing = False

    def get_extra_info(self, name, default=None):
        return {"sockname": ("127.0.0.1", 8000), "peername": ("127.0.0.1", 40000)}.get(name, default)

    def write(self, data) -> None:
        self.out.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closing

    def close(self) -> None:
        self.closing = True

    def pause_reading(self) -> None:
        pass

    def resume_reading(self) -> None:
        pass


def connections(app, http, n: int) -> list:
    import uvicorn
    from uvicorn.server import ServerState

    config = uvicorn.Config(app, http=http, log_level="warning", access_log=False, server_header=False)
    config.load()
    state = ServerState()
    out = []
    for _ in range(n):
        proto = config.http_protocol_class(config=config, server_state=state, app_state={},
                                           _loop=asyncio.get_running_loop())
        transport = FakeTransport()
        proto.connection_made(transport)
        out.append((proto, transport))
    return out


async def one_round(conns: list, reqs: list[list[bytes]], r: int) -> float:
    """Microseconds per call of one round: request r of each connection, to every response."""
    t0 = time.perf_counter()
    for i, (proto, _) in enumerate(conns):
        proto.data_received(reqs[i][r % len(reqs[i])])
    while any(not t.out for _, t in conns):
        await asyncio.sleep(0)
    dt = (time.perf_counter() - t0) / len(conns)
    for proto, t in conns:
        if not t.out[0].startswith(b"HTTP/1.1 200"):
            raise RuntimeError(f"not answered 200: {t.out[0][:300]!r}")
        t.out.clear()
        if proto.timeout_keep_alive_task is not None:  # the keep-alive timer each answer arms
            proto.timeout_keep_alive_task.cancel()
            proto.timeout_keep_alive_task = None
    return dt * 1e6


async def run(args) -> None:
    from crar_common.navigator import Navigator
    from services.api.app import create_app
    from services.api.server import http_protocol
    from services.api.settings import build_settings

    os.environ["CRAR_API_TOKEN"] = TOKEN
    rng = np.random.default_rng(0)
    act = [[raw_request("/act", b) for b in bodies(f"c{w}", 32, rng)] for w in range(16)]
    steps = [[json.loads(b) for b in bodies(f"b{i}", 8, rng)] for i in range(16)]
    batch = [[raw_request("/act/batch", json.dumps({"robots": [steps[i][k % 8] for i in range(16)]}).encode())
              for k in range(32)]]

    def unpack(d: dict) -> tuple:
        return (np.asarray(d["scan"], np.float32), d["goal"]["distance"], d["goal"]["angle"],
                d["velocity"]["v"], d["velocity"]["omega"])

    many = [{f"w{w}": unpack(json.loads(act[w][k].split(b"\r\n\r\n", 1)[1])) for w in range(16)} for k in range(32)]
    app = create_app(build_settings(checkpoint=args.checkpoint, follow_newest=False))
    async with app.router.lifespan_context(app):
        crar, asgi = connections(app, http_protocol("auto", app), 16), connections(app, http_protocol("auto"), 16)
        plain = connections(plain_app(), "httptools", 16)
        crar_b, asgi_b = crar[:1], asgi[:1]
        nav = Navigator.load(args.checkpoint)
        def act_many(k: int) -> float:
            t0 = time.perf_counter()
            nav.act_many(many[k % 32])
            return (time.perf_counter() - t0) * 1e6

        cases = {"crar": lambda r: one_round(crar, act, r), "asgi": lambda r: one_round(asgi, act, r),
                 "plain": lambda r: one_round(plain, act, r), "crar batch": lambda r: one_round(crar_b, batch, r),
                 "asgi batch": lambda r: one_round(asgi_b, batch, r)}
        for r in range(20):  # warm-up
            for case in cases.values():
                await case(r)
            act_many(r)
        # every case once a round, so a drift of the machine's speed meets all of them; the order
        # rotates from round to round, so no case always runs with the caches the one before it
        # left (the plain app's, or the same model's)
        cases["act_many(16)"] = act_many
        names = list(cases)
        res: dict[str, list[float]] = {k: [] for k in names}
        for r in range(args.repeats * args.rounds):
            for j in range(len(names)):
                name = names[(r + j) % len(names)]
                out = cases[name](r)
                res[name].append(await out if asyncio.iscoroutine(out) else out)
        res["act_many"] = [x / 16 for x in res["act_many(16)"]]
    med = {k: statistics.median(v) for k, v in res.items()}
    print(f"server work per call in process, medians of {args.repeats * args.rounds} rounds (us); "
          f"checkpoint {args.checkpoint}")
    print(f"  /act, 16 connections: crar {med['crar']:.0f}, asgi {med['asgi']:.0f}, plain FastAPI "
          f"{med['plain']:.0f}, act_many(16) / 16 {med['act_many']:.0f} -> crar / asgi {med['crar'] / med['asgi']:.2f}, "
          f"plain / crar {med['plain'] / med['crar']:.2f}")
    print(f"  /act/batch of 16: crar {med['crar batch']:.0f}, asgi {med['asgi batch']:.0f}, act_many(16) "
          f"{med['act_many(16)']:.0f} -> crar / act_many {med['crar batch'] / med['act_many(16)']:.2f}, "
          f"asgi / act_many {med['asgi batch'] / med['act_many(16)']:.2f}")
    for k, v in res.items():
        q = np.percentile(v, [25, 75])
        print(f"  {k}: quartiles {q[0]:.0f} / {q[1]:.0f}")
    print(f"reproduce: python bench/bench_protocol.py --checkpoint {args.checkpoint}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "models" / "crar")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=150)
    args = ap.parse_args()
    try:
        import uvloop

        uvloop.run(run(args))
    except ImportError:  # pragma: no cover - depends on the environment
        asyncio.run(run(args))


if __name__ == "__main__":
    main()
