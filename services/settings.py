"""Process settings shared by the actor and learner services: environment variables with the
``CRAR_`` prefix, overridden by command-line flags; validated at start with clear messages."""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlparse

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from crar_common.run_config import TrainConfig

log = logging.getLogger("crar")


def redact_url(url: str) -> str:
    """The URL without its password, for logs."""
    u = urlparse(url)
    if u.password is None:
        return url
    host = u.hostname or ""
    netloc = f"{u.username or ''}:***@{host}" + (f":{u.port}" if u.port else "")
    return u._replace(netloc=netloc).geturl()


def check_variant(v: str) -> str:
    """A known method variant, else ValueError naming the choices (imports lazily)."""
    from crar_common.run_config import VARIANTS

    if v not in VARIANTS:
        raise ValueError(f"unknown variant {v!r}; choose from {', '.join(VARIANTS)}")
    return v


def algorithm_config(config_file: Path | None, variant: str, seed: int, scene: str, utd: float):
    """The CRARConfig every service builds the same way (so actor, learner and API agree on the hash)."""
    from crar_common.run_config import CRARConfig, make_config

    if config_file is not None:
        return CRARConfig.from_dict(json.loads(Path(config_file).read_text()))
    return make_config(variant, seed=seed, scene=scene, utd=utd)


def check_redis_url(v: str) -> str:
    u = urlparse(v)
    if u.scheme not in ("redis", "rediss", "unix") or (u.scheme != "unix" and not u.hostname):
        raise ValueError(f"CRAR_REDIS_URL must look like redis://host:port/db, got {v!r}")
    return v


_T = TrainConfig()


class SettingsBase(BaseSettings):
    """What every crar process reads (``CRAR_`` variables): the run's namespace and the algorithm
    config, whose defaults are the config dataclasses' (so actor, learner and API agree on the hash)."""

    model_config = SettingsConfigDict(env_prefix="CRAR_", extra="ignore")

    run_id: str = Field("default", description="CRAR_RUN_ID: Redis key namespace")
    variant: str = "crar"
    seed: int = _T.seed
    scene: str = _T.scene
    utd: float = Field(_T.utd, gt=0)
    config_file: Path | None = None  # a CRARConfig as JSON; replaces variant/seed/scene/utd
    log_level: str = "INFO"

    @field_validator("run_id")
    @classmethod
    def _run_id(cls, v: str) -> str:
        from crar_common.transport.keys import Keys

        Keys(v)  # raises ValueError with the allowed alphabet
        return v

    @field_validator("variant")
    @classmethod
    def _variant(cls, v: str) -> str:
        return check_variant(v)

    def algorithm_config(self):
        """The CRARConfig, built the same way by every process (same hash)."""
        return algorithm_config(self.config_file, self.variant, self.seed, self.scene, self.utd)


class CommonSettings(SettingsBase):
    """The actor's and the learner's: a Redis they cannot run without."""

    redis_url: str = "redis://127.0.0.1:6379/0"
    redis_wait_s: float = Field(30.0, ge=0)  # how long to wait for Redis at start
    heartbeat_file: Path | None = Field(None, description="CRAR_HEARTBEAT_FILE: touched at every status "
                                                          "report, for container healthchecks (crar alive)")

    @field_validator("redis_url")
    @classmethod
    def _url(cls, v: str) -> str:
        return check_redis_url(v)


def build_settings(cls, flags: dict):
    """Settings from the environment with non-None flags on top; exit 2 with the reason if invalid."""
    from pydantic import ValidationError

    try:
        return cls(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as e:
        msgs = "; ".join(f"{'.'.join(map(str, err['loc'])) or 'settings'}: {err['msg']}" for err in e.errors())
        print(f"crar: invalid settings: {msgs}", file=sys.stderr)
        raise SystemExit(2) from None


def connect_redis(url: str, wait_s: float):
    """A client whose server answered PING within wait_s seconds, else exit 2 saying so."""
    import redis

    client = redis.Redis.from_url(url, socket_timeout=5, socket_connect_timeout=2, health_check_interval=10)
    deadline = time.monotonic() + wait_s
    delay, last = 0.2, None
    while True:
        try:
            client.ping()
            return client
        except (redis.ConnectionError, redis.TimeoutError, OSError) as e:
            last = e
        except redis.AuthenticationError as e:
            print(f"crar: Redis at {redact_url(url)} refused the credentials: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        if time.monotonic() + delay > deadline:
            print(f"crar: cannot reach Redis at {redact_url(url)} ({last}); set CRAR_REDIS_URL or --redis-url",
                  file=sys.stderr)
            raise SystemExit(2)
        time.sleep(delay)
        delay = min(2.0, delay * 2)


def setup_logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def install_stop_handlers(stop) -> None:
    import signal

    def _handler(signum, frame):
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


def with_heartbeat(sink: Callable[[dict], None], path: Path | None) -> Callable[[dict], None]:
    """``sink`` that first touches ``path`` (when set): the loop is alive even while Redis is away,
    so a healthcheck on the file's age (``crar alive``) restarts only a process that stopped."""
    if path is None:
        return sink
    path.parent.mkdir(parents=True, exist_ok=True)

    def beat(status: dict) -> None:
        path.touch()
        sink(status)

    return beat
