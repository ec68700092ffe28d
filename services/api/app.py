"""App factory: ``create_app(settings)``. The model is loaded in the lifespan, not at import."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import time
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi_offline import FastAPIOffline
from pydantic.json_schema import models_json_schema

from crar_common.transport.keys import Keys
from services.api import jsonscan
from services.api.acting import Batcher, RobotRegistry
from services.api.deps import AppState
from services.api.model import ModelHolder
from services.api.routes import acting as acting_routes
from services.api.routes import checkpoints as checkpoint_routes
from services.api.routes import dashboard as dashboard_routes
from services.api.routes import model as model_routes
from services.api.routes import status as status_routes
from services.api.routes.common import validation_detail
from services.api.schemas import ActRequest, BatchRequest, ErrorList
from services.api.settings import APISettings
from services.api.status import make_redis_client
from services.api.telemetry import MIDDLEWARE_ANSWERS, APIMiddleware, Telemetry, route_path
from services.settings import redact_url

log = logging.getLogger("crar.api")

DESCRIPTION = """Serves a trained CRAR policy to robots (`/act`, `/act/batch`) and shows the
training cluster (`/status`, `/checkpoints`). Units: metres, radians (CCW positive), m/s, rad/s.
When the server sets `CRAR_API_TOKEN`, `/act`, weight downloads and every POST need
`Authorization: Bearer <token>`. See docs/API.md."""


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": validation_detail(exc.errors())})


async def _background(state: AppState) -> None:
    """Every poll_s: drop expired robots, ping Redis, look for newer weights."""
    s = state.settings
    last_err = None
    while True:
        await asyncio.sleep(s.poll_s)
        state.registry.sweep(time.monotonic())
        state.telemetry.robots.set(len(state.registry))
        if state.redis is not None:
            try:
                await asyncio.to_thread(state.redis.ping)
                state.redis_result(True)
            except Exception as e:  # redis.RedisError, OSError
                state.redis_result(False, f"{type(e).__name__}: {e}")
                continue  # keep serving the model we have
        try:
            await state.holder.poll()
            last_err = None
        except Exception as e:
            msg = f"{type(e).__name__}: {e}"
            if msg != last_err:  # once per distinct problem, not every poll
                log.warning("looking for newer weights failed: %s", msg)
            last_err = msg


class _API(FastAPI):
    """The FastAPI app, with ``POST /act`` and ``POST /act/batch`` handed to ``APIMiddleware``
    (the same checks, metrics and answers as inside the stack) before FastAPI's and Starlette's
    own layers - the telemetry check, the error and body-size middleware - which cost ~23 us of
    each /act, measured in process (x86_64, 2 cores). What those layers would do there, they
    do not do for these routes: an exception is answered 500 by uvicorn instead, and FastAPI's
    OpenTelemetry hook does not see them (the Prometheus metrics do). Every other request goes
    through the whole app."""

    front: APIMiddleware | None = None

    async def __call__(self, scope, receive, send) -> None:
        front = self.front
        if (front is not None and scope["type"] == "http" and scope["method"] == "POST" and not self.root_path
                and route_path(scope) in front.direct):
            scope["app"] = self
            await front(scope, receive, send)
            return
        await super().__call__(scope, receive, send)


def _openapi(app: FastAPI) -> dict:
    """FastAPI's schema plus the request bodies of the raw-Request /act routes, and on every
    operation the answers the middleware gives before any route runs."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, description=app.description,
                             routes=app.routes)
        _, defs = models_json_schema([(m, "validation") for m in (ActRequest, BatchRequest, ErrorList)],
                                     ref_template="#/components/schemas/{model}")
        schema.setdefault("components", {}).setdefault("schemas", {}).update(defs.get("$defs", {}))
        body = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorList"}}}
        for ops in schema["paths"].values():
            for method, op in ops.items():
                for code, (methods, text) in MIDDLEWARE_ANSWERS.items():
                    if method.upper() in methods:
                        op["responses"].setdefault(str(code), {"description": text, "content": body})
        app.openapi_schema = schema
    return app.openapi_schema


def create_app(settings: APISettings) -> FastAPI:
    telemetry = Telemetry()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        redis_client = make_redis_client(settings.redis_url, settings.redis_timeout_s) if settings.redis_url else None

        def on_swap(model):
            telemetry.on_swap(model)
            if holder.swaps:
                telemetry.model_swaps.inc()

        holder = ModelHolder(settings, redis_client, on_swap=on_swap)
        registry = RobotRegistry(settings.robot_ttl_s, settings.max_robots)
        state = AppState(settings=settings, holder=holder, registry=registry,
                         batcher=Batcher(holder, registry, telemetry.on_batch), telemetry=telemetry,
                         redis=redis_client, keys=Keys(settings.run_id))
        app.state.crar = state
        token = settings.token
        if token is not None and (len(token) < 16 or token in ("change-me", "changeme")):
            log.warning("CRAR_API_TOKEN is short or a placeholder: use e.g. `openssl rand -hex 32`")
        if redis_client is not None:
            try:
                await asyncio.to_thread(redis_client.ping)
                state.redis_result(True)
            except Exception as e:
                state.redis_result(False, f"{type(e).__name__}: {e}")
                log.warning("Redis at %s not reachable (%s): serving files until it is", redact_url(settings.redis_url), e)
        await holder.start()
        jsonscan.warm_up()  # the body lexer compiled (or loaded from its cache) before the first /act
        # everything loaded so far (torch, numpy, the model) lives as long as the process: keep
        # it out of the cyclic GC so a full collection does not walk it in the middle of /act
        gc.collect()
        gc.freeze()
        task = asyncio.create_task(_background(state))
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            if redis_client is not None:
                redis_client.close()

    # /docs and /redoc from assets in the fastapi-offline package: they render with no internet
    # (FastAPI's own pages load Swagger UI and ReDoc from a CDN)
    app = FastAPIOffline(title="crar API", version="1", description=DESCRIPTION, lifespan=lifespan)
    # /act first: the router tries routes in order, and it is the hot path
    for routes in (acting_routes, status_routes, model_routes, checkpoint_routes, dashboard_routes):
        app.include_router(routes.router)
    # the router tries routes in order: ours (/act first) before /docs, /redoc, /openapi.json
    app.router.routes.sort(key=lambda r: getattr(r, "include_in_schema", True) is False)
    app.openapi = lambda: _openapi(app)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_middleware(APIMiddleware, telemetry=telemetry, max_body=settings.max_body_bytes,
                       direct=acting_routes.DIRECT)
    app.__class__ = _API  # FastAPIOffline builds a FastAPI; this one adds the /act front door
    app.front = APIMiddleware(super(_API, app).__call__, telemetry=telemetry, max_body=settings.max_body_bytes,
                              direct=acting_routes.DIRECT)
    return app
