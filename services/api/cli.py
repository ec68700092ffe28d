"""``crar api``: serve the API with uvicorn. Register with ``app.command("api")(api)``."""

from __future__ import annotations

import ipaddress
import logging
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

log = logging.getLogger("crar.api")


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def api(
    host: Annotated[str, typer.Option(help="bind address; keep loopback unless behind a TLS proxy")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=1, max=65535, help="TCP port")] = 8000,
    checkpoint: Annotated[Path | None, typer.Option(
        help="env CRAR_CHECKPOINT: a checkpoint dir (pinned), or a run / checkpoints dir (newest, followed)")] = None,
    redis_url: Annotated[str | None, typer.Option(help="env CRAR_REDIS_URL: status and live weights")] = None,
    run_id: Annotated[str | None, typer.Option(help="env CRAR_RUN_ID: namespaces every Redis key")] = None,
    wait_for_checkpoint: Annotated[bool, typer.Option(
        help="start even when --checkpoint does not exist yet, and serve once a checkpoint appears")] = False,
) -> None:
    """Serve /act, /status and /checkpoints over HTTP (OpenAPI docs at /docs)."""
    if checkpoint is not None and not checkpoint.exists() and not wait_for_checkpoint:
        typer.echo(f"error: --checkpoint {checkpoint}: no such path (pass --wait-for-checkpoint to start anyway "
                   "and serve once a learner writes one)", err=True)
        raise typer.Exit(2)
    raise typer.Exit(main(host=host, port=port, checkpoint=checkpoint, redis_url=redis_url, run_id=run_id))


def limit_math_threads() -> None:
    """One BLAS / OpenMP thread. /act multiplies small matrices on the event loop thread; a
    multi-threaded OpenBLAS spins its helpers on every call and, on a busy 2-core machine,
    turned a 60 us matmul into 2-4 ms. Must run before NumPy is imported; env values set by
    the user win."""
    if "numpy" in sys.modules:
        log.warning("NumPy already imported: BLAS may use several threads (set OPENBLAS_NUM_THREADS=1)")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def main(host: str = "127.0.0.1", port: int = 8000, http: str = "auto", loop: str = "auto", **flags) -> int:
    """Serve until stopped. ``http`` / ``loop``: uvicorn's implementations ("auto": httptools,
    /act answered in the protocol and each response in one write (services.api.server), and
    uvloop when installed, else h11 and asyncio); ``flags``: settings, as ``build_settings``
    takes."""
    limit_math_threads()
    # imported here, not at the top: they load NumPy, whose OpenBLAS reads its thread count once,
    # when it loads (limit_math_threads must come first); and `crar`, which imports this module
    # for every command, would pay for them (import services.cli: 0.7 s; with these: 5.3 s)
    from services.api.settings import build_settings

    settings = build_settings(**flags)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if settings.token is None and not _loopback(host):
        log.warning("listening on %s without CRAR_API_TOKEN: anyone who reaches the port can drive "
                    "robots and swap the model; set a token and put a TLS proxy in front", host)
    import torch
    import uvicorn

    from services.api.app import create_app
    from services.api.server import http_protocol

    torch.set_num_threads(1)  # torch only loads weights here; keep its pool from competing

    app = create_app(settings)
    uvicorn.run(app, host=host, port=port, http=http_protocol(http, app), loop=loop,
                log_level=settings.log_level.lower(),
                access_log=False, server_header=False, timeout_keep_alive=15)
    return 0
