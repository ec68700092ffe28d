"""``/act`` and ``/act/batch``: one control step for one robot, or for many.

The hot path. Each route is a ``Route`` of two halves around the batched step: ``items``
(auth, then the body parsed into steps, or an answer without a step: 401, 422) and ``answer``
(the steps' results as JSON). ``crar api``'s HTTP protocol (``services.api.server``) runs them
itself for a request on an idle connection, with no ASGI cycle; under any other server, and for
a request pipelined behind another, ``APIMiddleware`` (``services.api.telemetry``) answers
``POST /act`` and ``POST /act/batch`` through ``DIRECT`` once it has the whole body: one await
of the ``Route``, not FastAPI's routing, dependency solving and exception middleware, which
took more of the server's time per call than the acting core, profiled. The answers are the
ones the routes below give (the same functions; the routes document the operations in the
OpenAPI schema, request-body components added in ``app.py``): the same auth, 401 / 422 / 503
bodies and headers.

A body whose robots are all in the common form (``scan`` of 180 numbers, a polar goal, a
velocity, optional ``correct`` / ``reset``) takes a fast path: ``services.api.jsonscan`` reads
its scans straight from the bytes into one float32 array (a compiled loop, exact: the float64
``float()`` gives, or it declines), orjson parses the rest, and the fields are checked by hand.
Measured in process on an AMD EPYC, 2 cores: a batch of 16 ~105 us against ~230 us for orjson
plus the list-to-array copy and ~340 us for pydantic; one ``/act`` 10.6 us against pydantic's
22.5 (``python bench/bench_parse.py``). It accepts exactly what the schema accepts in that form;
a body the lexer declines (a scan number whose digits exceed 2^53, as ``repr`` of a float writes them; a sign; another
length) is parsed by orjson and the same hand checks (``/act/batch``) or by pydantic (``/act``),
and any other body - another form, or any violation - goes to pydantic (``model_validate_json``),
which answers it and writes the 422 detail, so the errors are pydantic's whichever way the body
came.
"""

from __future__ import annotations

import math
import re
from array import array
from typing import NamedTuple

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import BaseModel, ValidationError

from crar_common.acting.laser import LaserScan, resample
from crar_common.acting.observation import goal_polar, wrap_angle
from crar_common.config import RobotConfig
from services.api import jsonscan
from services.api.acting import ModelNotReady, StepInput
from services.api.deps import AppState, bearer_ok
from services.api.routes.common import answers, dumps, validation_detail
from services.api.schemas import (
    ANGLE_MAX,
    MAX_BATCH,
    N_BEAMS,
    ActRequest,
    ActResponse,
    BatchRequest,
    BatchResponse,
)

try:  # in the services extra; without it every body goes through pydantic
    from orjson import JSONDecodeError as _DecodeError
    from orjson import loads as _loads
except ImportError:  # pragma: no cover - depends on the environment
    _loads, _DecodeError = None, ValueError

router = APIRouter(tags=["act"])

_ACT_ANSWERS = answers(401, 422, 503)


class Answer(NamedTuple):
    status: int
    body: bytes
    headers: tuple[tuple[bytes, bytes], ...] = ()


_UNAUTHORIZED = Answer(401, dumps({"detail": "missing or wrong bearer token"}), ((b"www-authenticate", b"Bearer"),))
NOT_READY = Answer(503, dumps({"detail": "no model loaded yet"}))


def _body(model: type[BaseModel]) -> dict:
    return {"requestBody": {"required": True, "content": {"application/json": {
        "schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}},
        "security": [{"HTTPBearer": []}]}


def _parse(body: bytes, model: type[BaseModel]):
    """The request, or the 422 Answer."""
    try:
        return model.model_validate_json(body)
    except ValidationError as e:
        errors = [{**err, "loc": ("body", *err["loc"])} for err in e.errors(include_url=False)]
        return Answer(422, dumps({"detail": validation_detail(errors)}))


# ---------------------------------------------------------------------------- the common form, by hand
_ROBOT_ID = re.compile(r"[A-Za-z0-9_.:-]{1,64}")  # RobotId's pattern (fullmatch: no trailing newline)
_FAST_KEYS = frozenset(("robot_id", "scan", "goal", "velocity", "correct", "reset", "scans", "laser_scan", "pose"))
_NULL_ONLY = ("scans", "laser_scan", "pose")  # other forms: taken here only when absent or null
_GOAL_KEYS = frozenset(("distance", "angle", "x", "y"))


def _real(x) -> bool:
    """A JSON number as a strict float field takes it (an int or a float, not a bool), finite."""
    t = type(x)
    return t is int or (t is float and math.isfinite(x))


def _fast_fields(d, row: int | None = None) -> tuple | None:
    """(robot_id, scan list, rho, phi, v, omega, correct, reset) of one robot's body in the common
    form, every rule of ActRequest checked except the scan's values (``_fast_scans``); None for
    anything else. ``row``: the scan was read by ``jsonscan.lex``, and the skeleton's ``scan``
    must be this row index."""
    if type(d) is not dict or not _FAST_KEYS.issuperset(d):
        return None
    for k in _NULL_ONLY:
        if d.get(k) is not None:
            return None
    rid, scan, goal, vel = d.get("robot_id"), d.get("scan"), d.get("goal"), d.get("velocity")
    if type(rid) is not str or _ROBOT_ID.fullmatch(rid) is None:
        return None
    if row is None:
        if type(scan) is not list or len(scan) != N_BEAMS:
            return None
    elif type(scan) is not int or scan != row:
        return None
    if type(goal) is not dict or not _GOAL_KEYS.issuperset(goal) or goal.get("x") is not None \
            or goal.get("y") is not None:
        return None
    rho, phi = goal.get("distance"), goal.get("angle")
    if not (_real(rho) and _real(phi) and rho >= 0.0 and -ANGLE_MAX <= phi <= ANGLE_MAX):
        return None
    if type(vel) is not dict or len(vel) != 2 or not _real(vel.get("v")) or not _real(vel.get("omega")):
        return None
    correct, reset = d.get("correct"), d.get("reset", False)
    if (correct is not None and type(correct) is not bool) or type(reset) is not bool:
        return None
    return rid, scan, float(rho), float(phi), float(vel["v"]), float(vel["omega"]), correct, reset


def _fast_scans(scans: list[list]) -> np.ndarray | None:
    """float32[n, 180] of n scans as ``_step_input`` makes them (clipped at 1e6 in float64, then
    float32), or None when a value is not a number >= 0 (pydantic then says which)."""
    buf = array("d")
    try:  # array('d') takes ints and floats in C and refuses strings, null, lists, objects
        for s in scans:  # each 180 long (_fast_fields)
            buf.fromlist(s)
    except TypeError:
        return None
    arr = np.frombuffer(buf, np.float64).reshape(len(scans), N_BEAMS)
    if not (arr.min() >= 0.0 and arr.max() < math.inf):  # also false for a NaN
        return None
    # a bool is an int to array('d') (true -> 1.0, false -> 0.0) and the schema refuses it: the
    # rows holding a 0 or a 1 are looked at value by value
    for i in np.flatnonzero(((arr == 0.0) | (arr == 1.0)).any(axis=1)):
        if any(type(x) is bool for x in scans[i]):
            return None
    return np.minimum(arr, 1e6).astype(np.float32)


def _fast_items(robots, correct_default: bool, rows: np.ndarray | None = None) -> list[StepInput] | None:
    """The steps of robots in the common form; ``rows``: their scans as ``jsonscan.lex`` read them
    (robot j's ``scan`` in the skeleton is then j), else the scans are the robots' lists."""
    if rows is None:
        fields = [_fast_fields(d) for d in robots]
        if None in fields:
            return None
        scans = _fast_scans([f[1] for f in fields])
        if scans is None:
            return None
    else:
        if len(rows) != len(robots):
            return None
        fields = [_fast_fields(d, j) for j, d in enumerate(robots)]
        if None in fields:
            return None
        scans = rows  # finite and >= 0 by the lexer's grammar (digits only, exact), clipped, float32
    return [StepInput(rid, scans[i], None, rho, wrap_angle(phi), v, omega,
                      correct_default if correct is None else correct, reset)
            for i, (rid, _, rho, phi, v, omega, correct, reset) in enumerate(fields)]


def _lexed(body: bytes):
    """(the body's JSON with its scans as row indices, the scans) from ``jsonscan.lex``, or None
    (then the body is parsed whole, as before)."""
    if _loads is None:
        return None
    lexed = jsonscan.lex(body, N_BEAMS)
    if lexed is None:
        return None
    try:
        return _loads(lexed[0]), lexed[1]
    except _DecodeError:
        return None


def _fast_act(body: bytes, correct_default: bool) -> list[StepInput] | None:
    """The step of a /act body in the common form whose scan ``jsonscan.lex`` reads, else None."""
    lexed = _lexed(body)
    if lexed is None:
        return None
    return _fast_items([lexed[0]], correct_default, lexed[1])


def _fast_batch(body: bytes, correct_default: bool) -> list[StepInput] | None:
    """The steps of a /act/batch body whose robots are all in the common form, None otherwise."""
    if _loads is None:
        return None
    lexed = _lexed(body)
    if lexed is not None:
        d, rows = lexed
    else:
        try:
            d = _loads(body)
        except _DecodeError:
            return None
        rows = None
    if type(d) is not dict or len(d) != 1 or type(robots := d.get("robots")) is not list \
            or not 1 <= len(robots) <= MAX_BATCH:
        return None
    items = _fast_items(robots, correct_default, rows)
    if items is None or len({it.robot_id for it in items}) != len(items):  # a repeated robot: pydantic's 422
        return None
    return items


def _step_input(req: ActRequest, correct_default: bool, robot: RobotConfig | None = None) -> StepInput:
    prev, coverage = None, 1.0
    if req.laser_scan is not None:  # the driver's scan, resampled by the acting core (docs/API.md)
        r, ls = robot or RobotConfig(), req.laser_scan
        scan, coverage = resample(LaserScan(ls.angle_min, ls.angle_increment, ls.as_array(), ls.range_min,
                                            ls.range_max, ls.angle_max, ls.mount_yaw), r.n_beams, r.l_min, r.l_max)
    elif req.scans is not None:
        arr = np.minimum(np.asarray(req.scans, np.float64), 1e6).astype(np.float32)
        scan, prev = arr[2], arr[:2]
    else:
        scan = np.minimum(np.asarray(req.scan, np.float64), 1e6).astype(np.float32)
    g = req.goal
    if g.distance is not None:
        rho, phi = g.distance, g.angle
    else:
        p = req.pose
        rho, phi = goal_polar(p.x, p.y, p.yaw, (g.x, g.y))
    return StepInput(req.robot_id, scan, prev, float(rho), wrap_angle(float(phi)), req.velocity.v,
                     req.velocity.omega, correct_default if req.correct is None else bool(req.correct),
                     bool(req.reset), coverage)


def _robot(state: AppState) -> RobotConfig | None:
    """The served model's robot (sensor limits for resampling a laser_scan), None before one."""
    m = state.holder.current
    return None if m is None else m.cfg.env.robot


def _authorized(headers, state: AppState) -> bool:
    for k, v in headers:
        if k == b"authorization":
            return bearer_ok(v.decode("latin-1"), state.settings.token)
    return bearer_ok("", state.settings.token)


def act_items(state: AppState, headers, body: bytes) -> Answer | list[StepInput]:
    """``POST /act`` up to the step: the steps to take, or the answer (401, 422) without one."""
    if not _authorized(headers, state):  # auth before validation: nothing about the schema leaks
        return _UNAUTHORIZED
    items = _fast_act(body, state.settings.correct_default)
    if items is not None:
        return items
    req = _parse(body, ActRequest)
    if isinstance(req, Answer):
        return req
    return [_step_input(req, state.settings.correct_default, _robot(state))]


def batch_items(state: AppState, headers, body: bytes) -> Answer | list[StepInput]:
    """``POST /act/batch`` up to the step: the steps to take, or the answer (401, 422) without one."""
    if not _authorized(headers, state):
        return _UNAUTHORIZED
    s = state.settings
    items = _fast_batch(body, s.correct_default)
    if items is None:
        req = _parse(body, BatchRequest)
        if isinstance(req, Answer):
            return req
        robots = req.robots
    else:
        robots = items
    if len(robots) > s.max_batch:
        return Answer(422, dumps({"detail": [{"type": "too_long", "loc": ["body", "robots"],
                                              "msg": f"at most {s.max_batch} robots per call"}]}))
    if items is None:
        robot = _robot(state)
        items = [_step_input(r, s.correct_default, robot) for r in robots]
    return items


def act_answer(results: list) -> Answer:
    return Answer(200, dumps(results[0].as_dict()))


def batch_answer(results: list) -> Answer:
    return Answer(200, dumps({"results": [r.as_dict() for r in results]}))



class Route(NamedTuple):
    """An /act route in two halves around the batched step: ``items(state, headers, body)`` gives
    the steps or an answer without one, ``answer(results)`` the answer of the steps taken."""

    items: object
    answer: object

    async def __call__(self, scope, body: bytes) -> Answer:
        state: AppState = scope["app"].state.crar
        items = self.items(state, scope["headers"], body)
        if isinstance(items, Answer):
            return items
        try:
            res = await state.batcher.submit(items)
        except ModelNotReady:
            return NOT_READY
        return self.answer(res)


answer_act = Route(act_items, act_answer)
answer_batch = Route(batch_items, batch_answer)


DIRECT = {"/act": answer_act, "/act/batch": answer_batch}  # POST path -> answer, for APIMiddleware


def _response(a: Answer) -> Response:
    return Response(a.body, status_code=a.status, media_type="application/json",
                    headers={k.decode(): v.decode() for k, v in a.headers})


@router.post("/act", response_model=ActResponse, responses=_ACT_ANSWERS, openapi_extra=_body(ActRequest),
             summary="One control step for one robot: scan, goal, velocity -> (v, omega), risk")
async def act(request: Request) -> Response:
    return _response(await answer_act(request.scope, await request.body()))


@router.post("/act/batch", response_model=BatchResponse, responses=_ACT_ANSWERS,
             openapi_extra=_body(BatchRequest), summary="One control step for many robots")
async def act_batch(request: Request) -> Response:
    return _response(await answer_batch(request.scope, await request.body()))
