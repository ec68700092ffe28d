"""Prometheus metrics and the ASGI middleware that records them and enforces the body limit.

Metrics (one registry per app, so several apps can live in one test process):
    crar_api_requests_total{route, method, status}   counter
    crar_api_request_seconds{route}                  histogram, 0.5 ms .. 2.5 s
    crar_api_act_steps_total, crar_api_act_corrected_total, crar_api_act_batch_size
    crar_api_model_version, crar_api_model_info{model_id, config_hash, source}, crar_api_model_swaps_total
    crar_api_ready (1 when a model is loaded), crar_api_redis_up (1 / 0; -1 when not configured)
    crar_api_robots_tracked
``route`` is the route's path template (``/checkpoints/{ckpt_id}``), never the raw path, so
the label set stays small whatever clients send.
"""

from __future__ import annotations

import asyncio
import json
import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

_BUCKETS = (0.0005, 0.001, 0.002, 0.003, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


class Telemetry:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.requests = Counter("crar_api_requests_total", "HTTP requests answered",
                                ["route", "method", "status"], registry=r)
        self.latency = Histogram("crar_api_request_seconds", "Time to answer a request, seconds",
                                 ["route"], buckets=_BUCKETS, registry=r)
        self.act_steps = Counter("crar_api_act_steps_total", "Robot control steps answered", registry=r)
        self.corrected = Counter("crar_api_act_corrected_total",
                                 "Steps whose action the deploy-time Risk Correction replaced", registry=r)
        self.batch_size = Histogram("crar_api_act_batch_size", "Robots stepped together",
                                    buckets=(1, 2, 4, 8, 16, 32, 64, 128, 256), registry=r)
        self.model_version = Gauge("crar_api_model_version", "Weights version served (0: none)", registry=r)
        self.model_info = Gauge("crar_api_model_info", "1 for the model served",
                                ["model_id", "config_hash", "source"], registry=r)
        self.model_swaps = Counter("crar_api_model_swaps_total", "Model swaps since start", registry=r)
        self.ready = Gauge("crar_api_ready", "1 when a model is loaded", registry=r)
        self.redis_up = Gauge("crar_api_redis_up", "1 Redis answered, 0 it did not, -1 not configured",
                              registry=r)
        self.robots = Gauge("crar_api_robots_tracked", "Robots with a stored scan stack", registry=r)
        self.redis_up.set(-1)
        self._children: dict[tuple[str, str, int], tuple] = {}

    def observe(self, route: str, method: str, status: int, seconds: float) -> None:
        key = (route, method, status)
        ch = self._children.get(key)
        if ch is None:
            ch = self._children[key] = (self.requests.labels(route, method, str(status)),
                                        self.latency.labels(route))
        ch[0].inc()
        ch[1].observe(seconds)

    def on_swap(self, model) -> None:
        self.model_info.clear()
        self.model_info.labels(model.model_id, model.config_hash, model.source).set(1)
        self.model_version.set(model.version)
        self.ready.set(1)

    def on_batch(self, results) -> None:
        self.act_steps.inc(len(results))
        n = sum(r.corrected for r in results)
        if n:
            self.corrected.inc(n)
        self.batch_size.observe(len(results))


# The answers APIMiddleware gives before any route runs (body: ErrorList), by the methods it gives
# them to; ``app.py`` documents them on every operation of the OpenAPI schema.
_ANY = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
_WITH_BODY = ("POST", "PUT", "PATCH")
MIDDLEWARE_ANSWERS: dict[int, tuple[tuple[str, ...], str]] = {
    408: (_WITH_BODY, "the request body was not complete within the server's body timeout"),
    413: (_ANY, "request body over the server's limit (max_body_bytes)"),
    415: (_WITH_BODY, "the body is not sent as Content-Type: application/json"),
}
BODY_TIMEOUT_S = 5.0  # seconds from a request's headers to the end of its body


def _too_large(limit: int, size: int | None) -> bytes:
    msg = (f"request body of {size} bytes exceeds the limit of {limit} bytes" if size is not None
           else f"request body exceeds the limit of {limit} bytes")
    return json.dumps({"detail": [{"type": "body_too_large", "loc": ["body"], "msg": msg}]}).encode()


def _timed_out(timeout_s: float, received: int) -> bytes:
    msg = f"the request body was not complete within {timeout_s:g} s ({received} bytes received)"
    return json.dumps({"detail": [{"type": "body_timeout", "loc": ["body"], "msg": msg}]}).encode()


def _bad_type(ctype: bytes) -> bytes:
    msg = (f"Content-Type {ctype.decode(errors='replace')!r} is not accepted: send application/json"
           if ctype else "a JSON body needs Content-Type: application/json")
    return json.dumps({"detail": [{"type": "unsupported_media_type", "loc": ["header", "content-type"],
                                   "msg": msg}]}).encode()


def precheck(headers, max_body: int, needs_json: bool, with_body: bool = True) -> tuple[int, bytes] | None:
    """The answer before a request's body is read, or None: 413 for a Content-Length over
    ``max_body``; for a request with a body (``with_body``), 415 for a Content-Type other than
    application/json, or for none where the route ``needs_json``. ``headers``: (name, value)
    byte pairs, names in lower case (ASGI's and uvicorn's parser's)."""
    length, ctype = None, b""
    for k, v in headers:
        if k == b"content-length":
            length = int(v) if v.isdigit() else None
        elif k == b"content-type":
            ctype = v
    if length is not None and length > max_body:
        return 413, _too_large(max_body, length)
    if with_body:
        media = ctype.split(b";")[0].strip().lower()
        if (media and media != b"application/json") or (needs_json and not media):
            return 415, _bad_type(ctype)
    return None


class APIMiddleware:
    """Pure ASGI (cheaper than BaseHTTPMiddleware on the /act path): per-request metrics;
    bodies over ``max_body`` bytes answered 413 before any other work, without reading them
    (Content-Length) or as soon as the limit is passed (chunked); POSTs whose Content-Type is
    not application/json answered 415: a web page in an operator's browser can send form or
    text/plain POSTs to a loopback API without a CORS preflight, never JSON ones; and a body
    not complete ``body_timeout_s`` seconds after the request's headers answered 408 (the
    connection closed), so a client that stops sending does not hold a request open. The routes
    get the body read in full; a client that leaves during it is counted as status 499.

    ``direct`` maps a POST path to ``async answer(scope, body) -> (status, body, headers)``: those
    requests are answered here, as JSON, without the app's routing (the /act hot path)."""

    def __init__(self, app, telemetry: Telemetry, max_body: int, body_timeout_s: float = BODY_TIMEOUT_S,
                 direct: dict | None = None) -> None:
        self.app, self.telemetry, self.max_body, self.body_timeout_s = app, telemetry, max_body, body_timeout_s
        self.direct = direct or {}

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = [500]
        label = None

        async def send_wrapper(message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            with_body = scope["method"] in _WITH_BODY
            bad = precheck(scope["headers"], self.max_body, scope.get("path", "").startswith("/act"), with_body)
            if bad is not None:
                await _reject(send_wrapper, bad[1], bad[0])
                return
            if with_body:
                body = await self._read_body(receive, send_wrapper, status)
                if body is None:
                    return
                path = route_path(scope)
                answer = self.direct.get(path) if scope["method"] == "POST" else None
                if answer is not None:
                    label = path
                    status[0], out, headers = await answer(scope, body)
                    await send({"type": "http.response.start", "status": status[0],
                                "headers": [(b"content-length", b"%d" % len(out)),
                                            (b"content-type", b"application/json"), *headers]})
                    await send({"type": "http.response.body", "body": out})
                    return
                receive = _replay(body, receive)
            await self.app(scope, receive, send_wrapper)
        finally:
            if label is None:
                label = getattr(scope.get("route"), "path", "unmatched")
            self.telemetry.observe(label, scope["method"], status[0], time.perf_counter() - t0)

    async def _read_body(self, receive, send, status: list[int]) -> bytes | None:
        """The whole body, read up to the limit and the deadline; None when answered here or the
        client left."""
        chunks, size, more, error = [], 0, True, None
        try:
            async with asyncio.timeout(self.body_timeout_s):
                while more:
                    message = await receive()
                    if message["type"] != "http.request":
                        status[0] = 499  # the client went away: nobody to answer
                        return None
                    chunk = message.get("body", b"")
                    chunks.append(chunk)
                    size += len(chunk)
                    if size > self.max_body:
                        error = 413
                        break
                    more = message.get("more_body", False)
        except TimeoutError:
            error = 408
        if error == 413:
            await _reject(send, _too_large(self.max_body, None), 413)
            return None
        if error == 408:
            await _reject(send, _timed_out(self.body_timeout_s, size), 408)
            return None
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def route_path(scope) -> str:
    """The path the app's router matches: the request path without the app's root_path."""
    path, root = scope["path"], scope.get("root_path", "")
    if root and path.startswith(root) and (len(path) == len(root) or path[len(root)] == "/"):
        return path[len(root):] or "/"
    return path


def _replay(body: bytes, receive):
    """An ASGI receive that gives ``body`` in one message, then defers to ``receive``."""
    first = [{"type": "http.request", "body": body, "more_body": False}]

    async def replay():
        return first.pop() if first else await receive()

    return replay


async def _reject(send, body: bytes, status: int) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
