"""uvicorn's httptools protocol with each response written to the socket in one piece.

uvicorn writes a response's status line and headers as soon as the app sends
``http.response.start``, then the body in a second write: two ``send`` calls and, on loopback or
a LAN, often two segments the client waits for. ``CoalescingHttpTools`` holds a header block
until the next write (the body, in the same event-loop turn for every route here) and writes
both at once; a header block with nothing after it goes out at the end of the loop turn.
Measured with bench/bench_api.py on a 2-core machine: sequential /act p50 0.58 -> 0.53 ms,
16 connections 2,800 -> 3,340 req/s.

``FastActProtocol`` (what ``http_protocol(app=...)`` gives for "auto") also answers ``POST /act``
and ``POST /act/batch`` in the protocol itself, when the connection has nothing else in flight:
the parser's callbacks collect the body, the route's ``items`` half runs when it is complete, the
steps go to the batcher, and a done-callback of their future writes the whole response in one
piece. No ASGI task, ``RequestResponseCycle``, receive / send messages or middleware call per
request. The checks and answers are ``APIMiddleware``'s (the same limits, 413 / 415 / 408 bodies
and metrics, the same route functions); every other request, a pipelined one behind it, an
``Expect: 100-continue`` or a percent-encoded path goes through uvicorn and the app as before.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

try:  # httptools: in the services extra; without it uvicorn falls back to h11
    from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol
except ImportError:  # pragma: no cover - depends on the environment
    HttpToolsProtocol = None

from services.api.acting import ModelNotReady
from services.api.routes.acting import NOT_READY
from services.api.telemetry import _timed_out, _too_large, precheck

log = logging.getLogger("crar.api.server")
# what uvicorn answers when the app raises: the same from the protocol's own answers
_SERVER_ERROR = (500, b"Internal Server Error", ((b"content-type", b"text/plain; charset=utf-8"),
                                                  (b"content-length", b"21"), (b"connection", b"close")))


class _CoalescingTransport:
    """A transport whose ``write`` of an HTTP header block waits for the next write."""

    __slots__ = ("_transport", "_held", "_loop")

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop) -> None:
        self._transport, self._loop = transport, loop
        self._held: bytes | None = None

    def write(self, data: bytes) -> None:
        held = self._held
        if held is not None:
            self._held = None
            self._transport.write(held + data)
        elif data[-4:] == b"\r\n\r\n" and data[:5] == b"HTTP/":  # a status line and headers
            self._held = data
            self._loop.call_soon(self.flush)
        else:
            self._transport.write(data)

    def flush(self) -> None:
        if self._held is not None:
            data, self._held = self._held, None
            self._transport.write(data)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    # called on every request (three times for each /act): by name, not through __getattr__,
    # which costs ~1 us a call (the failed attribute lookup first)
    def is_closing(self) -> bool:
        return self._transport.is_closing()

    def pause_reading(self) -> None:
        self._transport.pause_reading()

    def resume_reading(self) -> None:
        self._transport.resume_reading()

    def __getattr__(self, name: str):  # get_extra_info, set_write_buffer_limits, ...
        return getattr(self._transport, name)


class _Event:
    def set(self) -> None:
        pass


class _FastCycle:
    """What uvicorn's protocol reads of ``self.cycle`` while a request answered by the protocol is
    in flight: a pipelined request behind it is queued, and a shutdown waits for its answer."""

    __slots__ = ("response_started", "response_complete", "keep_alive", "disconnected", "message_event")

    def __init__(self, keep_alive: bool) -> None:
        self.response_started = self.response_complete = self.disconnected = False
        self.keep_alive = keep_alive
        self.message_event = _Event()


class _FastRequest:
    __slots__ = ("route", "path", "headers", "chunks", "size", "t0", "timer", "cycle")

    def __init__(self, route, path: str, headers, cycle: _FastCycle) -> None:
        self.route, self.path, self.headers, self.cycle = route, path, headers, cycle
        self.chunks: list[bytes] = []
        self.size = 0
        self.t0 = time.perf_counter()
        self.timer = None


if HttpToolsProtocol is not None:
    class CoalescingHttpTools(HttpToolsProtocol):
        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(_CoalescingTransport(transport, self.loop))

    class FastActProtocol(CoalescingHttpTools):
        """``CoalescingHttpTools`` answering the /act routes itself (module doc). ``crar_app``:
        the app of ``services.api.app.create_app`` (its ``front`` holds the routes, limits and
        telemetry; its ``state.crar`` the batcher), set by ``http_protocol``."""

        crar_app = None
        _fast: _FastRequest | None = None  # the request whose body is being read
        _inflight: _FastCycle | None = None  # answered here, not yet written

        # ------------------------------------------------------------------ parser callbacks
        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._fast = None

        def on_headers_complete(self) -> None:
            route = self._fast_route()
            if route is None:
                super().on_headers_complete()
                return
            front = self.crar_app.front
            path = route[0]
            keep_alive = (self.parser.get_http_version() != "1.0" and self.parser.should_keep_alive()
                          and time.monotonic() < getattr(self, "deadline", math.inf))
            cycle = _FastCycle(keep_alive)
            self.cycle = cycle  # uvicorn's view: a request in flight on this connection
            self._inflight = cycle
            req = _FastRequest(route[1], path, self.headers, cycle)
            bad = precheck(self.headers, front.max_body, needs_json=True)  # APIMiddleware's 413 / 415
            if bad is not None:
                self._reject(req, bad[1], bad[0])
                return
            self._fast = req

        def on_body(self, body: bytes) -> None:
            req = self._fast
            if req is None:  # uvicorn's request, or the rest of one answered already (ignored there)
                super().on_body(body)
                return
            req.chunks.append(body)
            req.size += len(body)
            max_body = self.crar_app.front.max_body
            if req.size > max_body:
                self._fast = None
                self._reject(req, _too_large(max_body, None), 413)

        def on_message_complete(self) -> None:
            req = self._fast
            if req is None:
                super().on_message_complete()
                return
            self._fast = None
            if req.timer is not None:
                req.timer.cancel()
            chunks = req.chunks
            body = chunks[0] if len(chunks) == 1 else b"".join(chunks)
            state = self.crar_app.state.crar
            try:
                items = req.route.items(state, req.headers, body)
                if isinstance(items, list):  # the steps: answered when the batcher has them
                    state.batcher.enqueue(items).add_done_callback(lambda fut: self._stepped(req, fut))
                    return
            except Exception:
                log.exception("answering %s failed", req.path)
                self._fail(req)
                return
            self._answer(req, *items)

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            req = self._fast
            if req is not None and req.timer is None:  # a body still to come: the body deadline
                req.timer = self.loop.call_later(self.crar_app.front.body_timeout_s, self._body_timeout, req)

        def connection_lost(self, exc) -> None:
            req = self._fast
            if req is not None:  # the client went away during the body: nobody to answer
                self._fast = None
                if req.timer is not None:
                    req.timer.cancel()
                self._observe(req, "unmatched", 499)
            super().connection_lost(exc)

        def shutdown(self) -> None:
            if self._inflight is not None:
                self._inflight.keep_alive = False  # close once its answer is written
                return
            super().shutdown()

        # ------------------------------------------------------------------ the answers
        def _fast_route(self):
            """(path, route) when this request is one to answer here, else None."""
            app = self.crar_app
            if app is None or self._inflight is not None or self.root_path or app.root_path \
                    or self.limit_concurrency is not None:
                return None
            if self.expect_100_continue or self.transport.is_closing():
                return None
            if (self.cycle is not None and not self.cycle.response_complete) or self.pipeline:
                return None
            if self.parser.get_method() != b"POST" or self.parser.should_upgrade():
                return None
            url = self.url
            q = url.find(b"?")
            raw = url if q < 0 else url[:q]
            if b"%" in raw or raw[:1] != b"/":
                return None
            path = raw.decode("ascii", "replace")
            route = app.front.direct.get(path)
            return None if route is None else (path, route)

        def _stepped(self, req: _FastRequest, fut: asyncio.Future) -> None:
            if fut.cancelled():
                return
            exc = fut.exception()
            if exc is None:
                try:
                    answer = req.route.answer(fut.result())
                except Exception:
                    log.exception("answering %s failed", req.path)
                    self._fail(req)
                    return
            elif isinstance(exc, ModelNotReady):
                answer = NOT_READY
            else:  # logged by the batcher
                self._fail(req)
                return
            self._answer(req, *answer)

        def _fail(self, req: _FastRequest) -> None:
            """uvicorn's 500 for an app that raised; the connection is closed after it."""
            req.cycle.keep_alive = False
            status, body, headers = _SERVER_ERROR
            self._write(req, status, body, *headers)
            self._observe(req, req.path, status)

        def _answer(self, req: _FastRequest, status: int, body: bytes, headers=()) -> None:
            self._write(req, status, body, (b"content-length", b"%d" % len(body)),
                        (b"content-type", b"application/json"), *headers)
            self._observe(req, req.path, status)

        def _reject(self, req: _FastRequest, body: bytes, status: int) -> None:
            """APIMiddleware's answer before the route: the connection is closed after it."""
            req.cycle.keep_alive = False
            self._write(req, status, body, (b"content-type", b"application/json"),
                        (b"content-length", b"%d" % len(body)), (b"connection", b"close"))
            self._observe(req, "unmatched", status)

        def _body_timeout(self, req: _FastRequest) -> None:
            if self._fast is req:
                self._fast = None
                front = self.crar_app.front
                self._reject(req, _timed_out(front.body_timeout_s, req.size), 408)

        def _write(self, req: _FastRequest, status: int, body: bytes, *headers) -> None:
            cycle = req.cycle
            if self._inflight is cycle:
                self._inflight = None
            cycle.response_started = cycle.response_complete = True
            if self.transport.is_closing():
                return
            out = [STATUS_LINE[status]]
            for name, value in (*self.server_state.default_headers, *headers):
                out += (name, b": ", value, b"\r\n")
            if not cycle.keep_alive and headers[-1][0] != b"connection":
                out.append(b"connection: close\r\n")
            out += (b"\r\n", body)
            self.transport.write(b"".join(out))
            if not cycle.keep_alive:
                self.transport.close()
            self.on_response_complete()  # the request count; the keep-alive timer, a pipelined request

        def _observe(self, req: _FastRequest, label: str, status: int) -> None:
            self.crar_app.front.telemetry.observe(label, "POST", status, time.perf_counter() - req.t0)
else:  # pragma: no cover
    CoalescingHttpTools = FastActProtocol = None


def http_protocol(http: str = "auto", app=None):
    """uvicorn's ``http`` argument: for "auto", ``FastActProtocol`` serving ``app``'s /act routes
    when httptools is installed and an app is given, ``CoalescingHttpTools`` without one
    (uvicorn's own "auto" without httptools); any other name as given."""
    if http == "auto" and CoalescingHttpTools is not None:
        if app is None:
            return CoalescingHttpTools
        return type("FastActProtocol", (FastActProtocol,), {"crar_app": app})
    return http
