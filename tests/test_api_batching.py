"""Calls stepped together give what each robot gets stepped alone, bit for bit; the hand-checked
/act and /act/batch parsers accept what the schema accepts, with pydantic's values, and leave
everything else to pydantic; the scan lexer reads numbers as float() does, or not at all."""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from crar_common.agents.policy import InferencePolicy
from crar_common.checkpoint import write_checkpoint
from crar_common.navigator import Navigator
from crar_common.run_config import make_config
from services.api import jsonscan
from services.api.acting import Batcher, RobotRegistry, StepInput
from services.api.model import load_checkpoint_model
from services.api.routes.acting import _fast_act, _fast_batch, _parse, _step_input
from services.api.schemas import ActRequest, BatchRequest
from tests.api_support import AUTH, TOKEN, LiveServer


@pytest.fixture(scope="module")
def full_ckpt(tmp_path_factory) -> Path:
    """The default (full-size) config with fresh weights: the nets whose matrix-vector and
    matrix-matrix products round differently."""
    cfg = make_config("crar")
    torch.manual_seed(0)
    pol = InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot)
    meta = {"config": cfg.to_dict(), "config_hash": cfg.hash, "variant": "crar", "episode": 0, "updates": 0,
            "env_steps": 0, "weights_version": 1, "sigma_stage": 3, "trusted": [True, True, False]}
    return write_checkpoint(tmp_path_factory.mktemp("full") / "checkpoints", "ckpt-000000", pol.state_dict(), meta)


def _scan(rng: np.random.Generator, digits: int | None = None) -> list[float]:
    """17 significant digits (the body parsed whole), or ``digits`` decimals (read by jsonscan)."""
    s = np.clip(rng.uniform(0.2, 5.0, 180), 0.12, 3.5)
    return (s if digits is None else s.round(digits)).tolist()


def _wire(rng: np.random.Generator, robot: str, digits: int | None = None) -> dict:
    return {"robot_id": robot, "scan": _scan(rng, digits), "goal": {"distance": float(rng.uniform(0.5, 9.0)),
            "angle": float(rng.uniform(-3.0, 3.0))}, "velocity": {"v": float(rng.uniform(0, 1)),
            "omega": float(rng.uniform(-1, 1))}}


def _alone(nav: Navigator, req: dict) -> tuple:
    """What the robot gets stepped alone, in process (Navigator.act: the acting core, batch of one)."""
    c = nav.act(np.asarray(req["scan"], np.float32), req["goal"]["distance"], req["goal"]["angle"],
                req["velocity"]["v"], req["velocity"]["omega"], robot=req["robot_id"], correct=False)
    return c.v, c.omega, list(c.predicted_risk), c.risk_now


def _got(r) -> tuple:
    if isinstance(r, dict):
        return r["v"], r["omega"], r["predicted_risk"], r["risk_now"]
    return r.v, r.omega, r.predicted, r.risk_now


def test_the_policy_kernel_computes_each_row_as_it_is_alone(full_ckpt):
    pol = load_checkpoint_model(full_ckpt).params.policy
    obs = np.random.default_rng(1).uniform(-0.5, 1.5, (23, 35)).astype(np.float32)
    want = np.concatenate([pol(obs[i:i + 1]) for i in range(len(obs))])
    assert pol(obs).tobytes() == want.tobytes()
    assert pol._stack_exact is not None  # checked once, on the first batch
    pol._stack_exact = False  # where the stacked product would not reproduce a single row: row by row
    assert pol(obs).tobytes() == want.tobytes()


def test_calls_stepped_together_equal_each_robot_stepped_alone(full_ckpt):
    """12 /act calls gathered into one act_batch, five steps running: every number equal to the
    robot's own Navigator.act, bit for bit."""
    model = load_checkpoint_model(full_ckpt)
    sizes: list[int] = []
    batcher = Batcher(SimpleNamespace(current=model), RobotRegistry(30, 100), lambda res: sizes.append(len(res)))
    nav = Navigator.load(full_ckpt)
    rng = np.random.default_rng(7)
    robots = [f"r{i}" for i in range(12)]
    for _ in range(5):
        reqs = [_wire(rng, r) for r in robots]
        items = [StepInput(q["robot_id"], np.asarray(q["scan"], np.float32), None, q["goal"]["distance"],
                           q["goal"]["angle"], q["velocity"]["v"], q["velocity"]["omega"], False, False)
                 for q in reqs]

        async def go(items=items):
            return await asyncio.gather(*(batcher.submit([it]) for it in items))

        got = asyncio.run(go())
        for q, (r,) in zip(reqs, got, strict=True):
            assert _got(r) == _alone(nav, q)
    assert sizes == [12] * 5  # one act_batch per step of the 12 robots


def test_concurrent_act_and_act_batch_over_http_equal_sequential(full_ckpt):
    """Over HTTP: robots calling /act at once from threads, and an /act/batch of 8, get what each
    gets stepped alone in process."""
    import httpx

    rng = np.random.default_rng(11)
    nav = Navigator.load(full_ckpt)
    with LiveServer(checkpoint=full_ckpt, api_token=TOKEN) as srv:
        robots = [f"c{i}" for i in range(8)]
        for k in range(4):  # scans with 17 digits, and with 3 decimals (parsed the two ways)
            reqs = [_wire(rng, r, 3 if k % 2 else None) for r in robots]
            out: dict[str, dict] = {}
            barrier = threading.Barrier(len(reqs))

            def call(q, out=out, barrier=barrier):
                with httpx.Client(base_url=srv.url, timeout=10) as c:
                    barrier.wait()
                    out[q["robot_id"]] = c.post("/act", headers=AUTH, json=q).json()

            threads = [threading.Thread(target=call, args=(q,)) for q in reqs]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            for q in reqs:
                assert _got(out[q["robot_id"]]) == _alone(nav, q)
        batch_robots = [f"b{i}" for i in range(8)]
        for k in range(4):
            reqs = [_wire(rng, r, 3 if k % 2 else None) for r in batch_robots]
            res = srv.client.post("/act/batch", headers=AUTH, json={"robots": reqs}).json()["results"]
            for q, r in zip(reqs, res, strict=True):
                assert r["robot_id"] == q["robot_id"] and _got(r) == _alone(nav, q)


# ---------------------------------------------------------------------------- the /act/batch parser
def _pydantic_items(body: bytes) -> list[StepInput]:
    req = _parse(body, BatchRequest)
    assert isinstance(req, BatchRequest), req
    return [_step_input(r, False) for r in req.robots]


def _same(a: StepInput, b: StepInput) -> bool:
    return (a.robot_id, a.rho, a.phi, a.v, a.omega, a.correct, a.reset, a.coverage, a.prev_scans) == \
        (b.robot_id, b.rho, b.phi, b.v, b.omega, b.correct, b.reset, b.coverage, b.prev_scans) \
        and a.scan.dtype == b.scan.dtype and a.scan.tobytes() == b.scan.tobytes() \
        and type(a.rho) is type(b.rho) and type(a.v) is type(b.v)


def test_fast_batch_gives_pydantic_s_values():
    rng = np.random.default_rng(3)
    odd = [0, 1, 0.0, 1.0, -0.0, 3, 2e6, 1e-300, 12345678901234567890, 0.1 + 0.2, 5e-324]
    robots = []
    for i in range(10):
        r = _wire(rng, f"v{i}")
        r["scan"] = [float(x) for x in rng.uniform(0, 40, 180)]  # 17 significant digits
        r["scan"][:len(odd)] = odd[i % 3:] + odd[:i % 3]
        robots.append(r)
    robots[1]["goal"] = {"distance": 4, "angle": -3, "x": None, "y": None}  # ints, nulls of the other form
    robots[2].update(correct=True, reset=True, scans=None, laser_scan=None, pose=None)
    robots[3].update(correct=None, reset=False)
    robots[4]["velocity"] = {"omega": 0, "v": 1}
    robots[5]["goal"]["angle"] = 3.141592653589793
    body = json.dumps({"robots": robots}).encode()
    fast = _fast_batch(body, False)
    assert fast is not None
    want = _pydantic_items(body)
    assert len(fast) == len(want) and all(_same(a, b) for a, b in zip(fast, want, strict=True))


def _base() -> dict:
    return {"robot_id": "a", "scan": [1.5] * 180, "goal": {"distance": 2.0, "angle": 0.5},
            "velocity": {"v": 0.1, "omega": 0.0}}


def _with(path: str, value) -> dict:
    d = json.loads(json.dumps(_base()))
    *parents, last = path.split(".")
    node = d
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    key = int(last) if isinstance(node, list) else last
    if value is _DROP:
        del node[key]
    else:
        node[key] = value
    return d


_DROP = object()
_INVALID = [("scan.7", True), ("scan.7", False), ("scan.0", "1.5"), ("scan.3", None), ("scan.3", -0.5),
            ("scan.3", [1.0]), ("scan.179", _DROP), ("scan", [1.0] * 181), ("scan", None), ("robot_id", "a b"),
            ("robot_id", "x" * 65), ("robot_id", 7), ("robot_id", "a\n"), ("goal.distance", -1.0),
            ("goal.angle", 3.2), ("goal.angle", True), ("goal.distance", "2"), ("goal.angle", _DROP),
            ("goal.x", 1.0), ("goal.z", 1.0), ("velocity.v", None), ("velocity.w", 0.0), ("velocity.omega", _DROP),
            ("correct", 1), ("correct", "yes"), ("reset", None), ("reset", 0), ("extra", 1),
            ("scans", [[1.0] * 180] * 3), ("velocity", [0.1, 0.0]), ("goal", None)]


@pytest.mark.parametrize("path,value", _INVALID, ids=[f"{p}={v!r}"[:40] for p, v in _INVALID])
def test_fast_batch_leaves_invalid_bodies_to_pydantic(path, value):
    body = json.dumps({"robots": [_base() | {"robot_id": "other"}, _with(path, value)]}).encode()
    assert _fast_batch(body, False) is None
    assert _parse(body, BatchRequest).status == 422  # so the 422 and its detail are pydantic's


@pytest.mark.parametrize("body", [
    b'{"robots": []}', b'{"robots": {}}', b'[]', b'{"robots": [], "x": 1}', b'{"robots": [' + b'1,' * 300 + b'1]}',
    b'{"robots": [{"robot_id": "a", "scan": [NaN' + b',1' * 179 + b'], "goal": {"distance": 1, "angle": 0}, '
    b'"velocity": {"v": 0, "omega": 0}}]}', b'\xff', b''])
def test_fast_batch_leaves_malformed_bodies_to_pydantic(body):
    assert _fast_batch(body, False) is None
    assert _parse(body, BatchRequest).status == 422


def test_other_forms_and_a_repeated_robot_go_to_pydantic():
    laser = {"angle_min": -1.0, "angle_increment": 0.01, "ranges": [2.0] * 200}
    others = [_base() | {"pose": {"x": 0.0, "y": 0.0, "yaw": 0.0}},
              _base() | {"goal": {"x": 3.0, "y": 1.0}, "pose": {"x": 0.0, "y": 0.0, "yaw": 0.0}},
              _base() | {"scan": None, "laser_scan": laser}]
    for other in others:
        body = json.dumps({"robots": [other]}).encode()
        assert _fast_batch(body, False) is None and isinstance(_parse(body, BatchRequest), BatchRequest)
    dup = json.dumps({"robots": [_base(), _base()]}).encode()
    assert _fast_batch(dup, False) is None and "appears twice" in _parse(dup, BatchRequest).body.decode()


def test_the_422_of_a_batch_is_pydantic_s_over_http(server):
    for path, value in (("scan.7", True), ("goal.angle", 3.2), ("extra", 1)):
        body = json.dumps({"robots": [_base(), _with(path, value) | {"robot_id": "b"}]}).encode()
        r = server.client.post("/act/batch", content=body, headers={**AUTH, "content-type": "application/json"})
        assert r.status_code == 422 and r.json() == json.loads(_parse(body, BatchRequest).body)
    ok = server.client.post("/act/batch", json={"robots": [_base()]}, headers=AUTH)
    assert ok.status_code == 200 and ok.json()["results"][0]["robot_id"] == "a"


# ---------------------------------------------------------------------------- scans read from the bytes
def _lex_rows(text: str, n: int):
    got = jsonscan.lex(text.encode(), n)
    return None if got is None else (got[0].decode(), got[1].tolist())


@pytest.mark.skipif(not jsonscan.ENABLED, reason="the compiled kernels are off")
def test_the_lexer_reads_scans_as_float_does_and_leaves_the_rest():
    text = '{"scan": [0, 1, 2.5, 25e-1, 0.125, 1E+2, 3e7, 0e500]}'
    assert _lex_rows(text, 8) == ('{"scan": 0}', [[0.0, 1.0, 2.5, 2.5, 0.125, 100.0, 1e6, 0.0]])  # 3e7 clipped
    # strings are copied whole, escapes and all: a "scan" inside a value is not a key
    text = '{"robots": [{"a": "\\"scan\\": [1]", "scan" :\t[2]}, {"scan": [0.5], "b": "x\\\\"}]}'
    assert _lex_rows(text, 1) == ('{"robots": [{"a": "\\"scan\\": [1]", "scan" :\t0}, {"scan": 1, "b": "x\\\\"}]}',
                                  [[2.0], [0.5]])
    assert _lex_rows('{"sc\\u0061n": [1], "scan": 3, "scans": [[1]]}', 1) == (
        '{"sc\\u0061n": [1], "scan": 3, "scans": [[1]]}', [])  # nothing taken: not the key spelt plainly
    # 0.1 + 0.2 as float() reads it, rounded to float32 as the slow path rounds it
    assert jsonscan.lex(b'{"scan": [0.30000000000000004]}', 1) is None  # 17 digits: the slow path's
    assert _lex_rows('{"scan": [0.3]}', 1)[1] == [[float(np.float32(0.3))]]


@pytest.mark.skipif(not jsonscan.ENABLED, reason="the compiled kernels are off")
@pytest.mark.parametrize("number", ["-1", "-0", "01", "1.", ".5", "+1", "1e", "1e+", "true", "null", "NaN", '"1"',
                                    "[1]", "9007199254740993", "123456789012345678", "1e23", "1e-23", "0.1e-22"])
def test_the_lexer_leaves_what_it_cannot_read_exactly_to_the_slow_path(number):
    assert jsonscan.lex(f'{{"scan": [1, {number}]}}'.encode(), 2) is None
    assert jsonscan.lex(b'{"scan": [1, 2, 3]}', 2) is None and jsonscan.lex(b'{"scan": [1]}', 2) is None  # lengths
    assert jsonscan.lex(b'{"scan": [1, 2', 2) is None and jsonscan.lex(b'{"scan', 2) is None  # cut short
    # the edges of the exact range are inside: w = 2^53, 10^22, 10^-22 (the first two clipped at 1e6)
    assert _lex_rows('{"scan": [9007199254740992, 1e22, 5e-22]}', 3)[1] == [[1e6, 1e6, float(np.float32(5e-22))]]


@pytest.mark.skipif(not jsonscan.ENABLED, reason="the compiled kernels are off")
def test_the_lexer_equals_float_bit_for_bit_on_random_numbers():
    rng = np.random.default_rng(5)
    xs = np.concatenate([rng.uniform(0, 40, 9000), 10 ** rng.uniform(-8, 7, 9000)])
    taken = 0
    for fmt in ("%.3f", "%.6g", "%.15g", "%.9e", "%.2E", "%d"):
        for s in range(0, len(xs), 180):
            words = [fmt % x for x in xs[s:s + 180]]
            got = jsonscan.lex(('{"scan": [' + ", ".join(words) + "]}").encode(), 180)
            want = np.minimum(np.array([float(w) for w in words]), 1e6).astype(np.float32)
            if got is not None:
                taken += 1
                assert got[1][0].tobytes() == want.tobytes(), fmt
    assert taken == 6 * 100  # each has at most 15 significant digits and |e| <= 22: all read here


def _pydantic_item(body: bytes) -> StepInput:
    req = _parse(body, ActRequest)
    assert isinstance(req, ActRequest), req
    return _step_input(req, False)


@pytest.mark.skipif(not jsonscan.ENABLED, reason="the compiled kernels are off")
def test_fast_act_gives_pydantic_s_values():
    rng = np.random.default_rng(4)
    bodies = []
    for i in range(6):
        r = _wire(rng, f"v{i}")
        r["scan"] = [round(x, 3) for x in r["scan"]]
        r["scan"][:6] = [0, 1, 0.0, 2e6, 1e-20, 12]
        bodies.append(r)
    bodies[1]["goal"] = {"distance": 4, "angle": -3, "x": None, "y": None}
    bodies[2].update(correct=True, reset=True, scans=None, laser_scan=None, pose=None)
    bodies[3].update(correct=None, reset=False)
    bodies[4]["velocity"] = {"omega": 0, "v": 1}
    bodies[5]["goal"]["angle"] = 3.141592653589793
    for r in bodies:
        body = json.dumps(r).encode()
        fast = _fast_act(body, False)
        assert fast is not None and len(fast) == 1 and _same(fast[0], _pydantic_item(body))
        # the same robot in a batch, through the lexer too
        batch = _fast_batch(json.dumps({"robots": [r]}).encode(), False)
        assert batch is not None and _same(batch[0], fast[0])


@pytest.mark.parametrize("path,value", _INVALID, ids=[f"{p}={v!r}"[:40] for p, v in _INVALID])
def test_fast_act_leaves_invalid_bodies_to_pydantic(path, value):
    body = json.dumps(_with(path, value)).encode()
    assert _fast_act(body, False) is None
    assert _parse(body, ActRequest).status == 422


def test_fast_act_leaves_other_forms_and_extra_scans_to_pydantic():
    others = [_base() | {"pose": {"x": 0.0, "y": 0.0, "yaw": 0.0}}, _base() | {"goal": {"x": 3.0, "y": 1.0}},
              {"robots": [_base()]}, _base() | {"scan": [1.5] * 179 + [1.5e300]}]
    for other in others:
        assert _fast_act(json.dumps(other).encode(), False) is None
    two = json.dumps(_base())[:-1] + ', "scan": ' + json.dumps([2.0] * 180) + "}"  # a repeated key
    assert _fast_act(two.encode(), False) is None
