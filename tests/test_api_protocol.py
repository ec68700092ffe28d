"""/act answered in the HTTP protocol (``services.api.server.FastActProtocol``) against the same
requests through uvicorn's h11 protocol and the app's ASGI path: the same statuses, bodies and
connection handling, pipelined requests answered in order, chunked and slow bodies, a failing
step answered 500."""

from __future__ import annotations

import json
import socket
import time

import pytest

from services.api.server import FastActProtocol
from tests.api_support import TOKEN, LiveServer, body

AUTH_LINE = f"Authorization: Bearer {TOKEN}\r\n"


@pytest.fixture(scope="module")
def servers(run_dir):
    """The same checkpoint served twice: with crar api's protocol, and with h11 (the ASGI path)."""
    settings = {"checkpoint": run_dir, "api_token": TOKEN, "max_body_bytes": 65536, "poll_s": 0.2,
                "max_batch": 4}
    with LiveServer(**settings) as fast, LiveServer(http="h11", **settings) as asgi:
        assert issubclass(fast.server.config.http_protocol_class, FastActProtocol)
        assert fast.server.config.http_protocol_class.crar_app is fast.app
        yield fast, asgi


def request(path: str, payload, *, headers: str = AUTH_LINE, ctype: str = "application/json",
            version: str = "1.1", length: int | None = None) -> bytes:
    raw = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
    n = len(raw) if length is None else length
    ct = f"Content-Type: {ctype}\r\n" if ctype else ""
    return (f"POST {path} HTTP/{version}\r\nHost: x\r\n{ct}Content-Length: {n}\r\n{headers}\r\n").encode() + raw


def read_response(sock: socket.socket, buf: bytearray) -> tuple[int, dict[str, str], bytes]:
    """One response off the socket (Content-Length framed): status, headers, body."""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError(f"closed before a response: {bytes(buf)[:200]!r}")
        buf += chunk
    head, _, rest = bytes(buf).partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:])}
    status = int(lines[0].split()[1])
    if headers.get("transfer-encoding") == "chunked":  # h11's 500: read to the last chunk
        while not rest.endswith(b"0\r\n\r\n"):
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed inside a body")
            rest += chunk
        out, i = b"", 0
        while (n := int(rest[i:rest.index(b"\r\n", i)], 16)) > 0:
            i = rest.index(b"\r\n", i) + 2
            out, i = out + rest[i:i + n], i + n + 2
        del buf[:]
        return status, headers, out
    n = int(headers["content-length"])
    while len(rest) < n:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("closed inside a body")
        rest += chunk
    del buf[:]
    buf += rest[n:]
    return status, headers, rest[:n]


def closed(sock: socket.socket) -> bool:
    sock.settimeout(3)
    try:
        return sock.recv(1) == b""
    except (ConnectionResetError, TimeoutError):
        return False


def exchange(port: int, *raws: bytes, one_write: bool = False) -> tuple[list, bool]:
    """Send the requests on one connection (each after the previous answer, or all in one write),
    read their answers; and whether the server closed the connection after them."""
    out, buf = [], bytearray()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        if one_write:
            s.sendall(b"".join(raws))
        for raw in raws:
            if not one_write:
                s.sendall(raw)
            out.append(read_response(s, buf))
        return out, closed(s)


def same(a, b) -> None:
    """Two answers alike: status, body, and every header but the date."""
    (sa, ha, ba), (sb, hb, bb) = a, b
    assert (sa, ba) == (sb, bb)
    assert {k: v for k, v in ha.items() if k != "date"} == {k: v for k, v in hb.items() if k != "date"}


CASES = {
    "one robot": [request("/act", body("p1", 0)), request("/act", body("p1", 1)),
                  request("/act?trace=1", body("p1", 2, reset=True))],
    "a batch": [request("/act/batch", {"robots": [body("p2", 0), body("p3", 1, correct=True)]}),
                request("/act/batch", {"robots": [body("p2", 1), body("p3", 2)]})],
    "no token": [request("/act", body("p4"), headers="")],
    "wrong token": [request("/act", body("p4"), headers="Authorization: Bearer nope\r\n")],
    "not JSON": [request("/act", b'{"robot_id": "p5", "scan": [1, 2,')],
    "schema": [request("/act", {**body("p5"), "scan": [1.0] * 179})],
    "repeated robot": [request("/act/batch", {"robots": [body("p6"), body("p6")]})],
    "too many robots": [request("/act/batch", {"robots": [body(f"q{i}") for i in range(5)]})],
}


@pytest.mark.parametrize("case", list(CASES))
def test_answers_are_those_of_the_asgi_path(servers, case):
    fast, asgi = servers
    a, closed_a = exchange(fast.port, *CASES[case])
    b, closed_b = exchange(asgi.port, *CASES[case])
    for x, y in zip(a, b, strict=True):
        same(x, y)
    assert closed_a == closed_b is False  # keep-alive kept
    if case == "one robot":
        assert [json.loads(r[2])["robot_id"] for r in a] == ["p1"] * 3 and a[0][0] == 200
    if case == "no token":
        assert a[0][0] == 401 and a[0][1]["www-authenticate"] == "Bearer"


@pytest.mark.parametrize("case,raw,status", [
    ("text/plain", request("/act", body("r1"), ctype="text/plain"), 415),
    ("no content type", request("/act", body("r1"), ctype=""), 415),
    ("announced too large", request("/act", b"{}", length=10**7), 413),
])
def test_rejections_before_the_body_close_the_connection_as_the_asgi_path_does(servers, case, raw, status):
    fast, asgi = servers
    (a,), closed_a = exchange(fast.port, raw)
    (b,), closed_b = exchange(asgi.port, raw)
    same(a, b)
    assert a[0] == status and closed_a and closed_b
    metrics = fast.client.get("/metrics").text
    assert f'method="POST",route="unmatched",status="{status}"' in metrics


def test_connection_close_and_http_1_0_are_answered_then_closed(servers):
    fast, asgi = servers
    for raw in (request("/act", body("c1"), headers=AUTH_LINE + "Connection: close\r\n"),
                request("/act", body("c2"), version="1.0")):
        (a,), closed_a = exchange(fast.port, raw)
        (b,), closed_b = exchange(asgi.port, raw)
        same(a, b)
        assert a[0] == 200 and a[1]["connection"] == "close" and closed_a and closed_b


def test_pipelined_requests_are_answered_in_order(servers):
    """Four requests in one write - /act, a GET, /act again, a batch - answered in order, each
    as the requests one by one are answered by the ASGI path."""
    fast, asgi = servers
    get = b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"
    raws = [request("/act", body("pl", 0)), get, request("/act", body("pl", 1)),
            request("/act/batch", {"robots": [body("pl", 2), body("pm", 0)]})]
    a, closed_a = exchange(fast.port, *raws, one_write=True)
    b, _ = exchange(asgi.port, *raws)
    assert [r[0] for r in a] == [200, 200, 200, 200] and not closed_a
    for x, y in zip(a, b, strict=True):
        same(x, y)
    assert json.loads(a[1][2]) == {"status": "ok"}


def test_chunked_and_slow_bodies(servers):
    """A chunked body, and a body sent in two parts 0.3 s apart (the body deadline armed and
    disarmed): answered as in one piece; a chunked body past the limit: 413, connection closed."""
    fast, asgi = servers
    raw = json.dumps(body("ch", 0)).encode()
    chunked = (f"POST /act HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n{AUTH_LINE}"
               "Transfer-Encoding: chunked\r\n\r\n").encode()
    chunked += b"".join(b"%x\r\n%s\r\n" % (len(raw[i:i + 700]), raw[i:i + 700]) for i in range(0, len(raw), 700))
    chunked += b"0\r\n\r\n"
    (a,), _ = exchange(fast.port, chunked)
    (b,), _ = exchange(asgi.port, chunked)
    same(a, b)
    assert a[0] == 200

    results = []
    for port in (fast.port, asgi.port):
        whole = request("/act", body("slow", 0))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            s.sendall(whole[:-200])
            time.sleep(0.3)
            s.sendall(whole[-200:])
            results.append(read_response(s, bytearray()))
    same(*results)
    assert results[0][0] == 200

    big = b"x" * 70000
    over = (f"POST /act HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n{AUTH_LINE}"
            "Transfer-Encoding: chunked\r\n\r\n").encode() + b"%x\r\n%s\r\n0\r\n\r\n" % (len(big), big)
    (a,), closed_a = exchange(fast.port, over)
    (b,), closed_b = exchange(asgi.port, over)
    same(a, b)
    assert a[0] == 413 and closed_a and closed_b


def test_a_failing_step_is_a_500_and_the_server_goes_on(servers, monkeypatch):
    """The batched step raising (a bug, not bad input): uvicorn's 500 and a closed connection on
    both paths (h11 sends its body chunked), counted under the route; the next request is
    answered."""
    import services.api.acting as acting

    fast, asgi = servers
    real = acting.step_batch

    def broken(model, items, registry, now):
        if any(it.robot_id == "boom" for it in items):
            raise RuntimeError("a bug in the step")
        return real(model, items, registry, now)

    monkeypatch.setattr(acting, "step_batch", broken)
    (a,), closed_a = exchange(fast.port, request("/act", body("boom")))
    (b,), closed_b = exchange(asgi.port, request("/act", body("boom")))
    assert a[0] == b[0] == 500 and a[2] == b[2] == b"Internal Server Error" and closed_a and closed_b
    # the answer uvicorn's httptools protocol gives when the app raises
    assert a[1]["content-type"] == "text/plain; charset=utf-8" and a[1]["connection"] == "close"
    assert 'method="POST",route="/act",status="500"' in fast.client.get("/metrics").text
    (ok,), _ = exchange(fast.port, request("/act", body("after-boom")))
    assert ok[0] == 200


def test_the_act_routes_are_answered_in_the_protocol(servers, monkeypatch):
    """/act and /act/batch on an idle connection are the protocol's; a GET and a request
    pipelined behind an /act go through uvicorn and the app."""
    fast, _ = servers
    seen = []
    real = FastActProtocol._answer

    def answer(self, req, status, payload, headers=()):
        seen.append((req.path, status))
        real(self, req, status, payload, headers)

    monkeypatch.setattr(FastActProtocol, "_answer", answer)
    exchange(fast.port, request("/act", body("seen")), request("/act/batch", {"robots": [body("seen2")]}))
    assert seen == [("/act", 200), ("/act/batch", 200)]
    seen.clear()
    get = b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"
    (a, b, c), _ = exchange(fast.port, request("/act", body("seen")), get, request("/act", body("seen")),
                            one_write=True)
    assert [a[0], b[0], c[0]] == [200, 200, 200] and seen == [("/act", 200)]
