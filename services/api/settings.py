"""API process settings: ``CRAR_`` environment variables, overridden by command-line flags.

Built in ``main()`` (``services.api.cli``) or by the caller of ``create_app``, never at import.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pydantic import Field, SecretStr, field_validator

from services.settings import SettingsBase, check_redis_url


class APISettings(SettingsBase):
    """Everything the API reads at start. Units: seconds, bytes."""

    # a checkpoint dir (pinned), a run dir or a checkpoints dir (newest valid one, followed)
    checkpoint: Path = Field(description="CRAR_CHECKPOINT: checkpoint, run or checkpoints directory")
    redis_url: str | None = Field(None, description="CRAR_REDIS_URL; unset: no Redis (files only)")
    api_token: SecretStr | None = Field(None, description="CRAR_API_TOKEN: bearer token for /act and "
                                                          "mutating endpoints; unset: no auth")
    follow_newest: bool = Field(True, description="CRAR_FOLLOW_NEWEST: swap in newer weights as they "
                                                  "appear (Redis weight store, else the directory)")
    poll_s: float = Field(2.0, gt=0, le=3600, description="seconds between looks for newer weights")
    robot_ttl_s: float = Field(30.0, gt=0, description="a robot's scan stack is dropped after this "
                                                       "many seconds without a call")
    max_robots: int = Field(10_000, ge=1, description="robots tracked at once (oldest dropped first)")
    max_body_bytes: int = Field(2 * 1024 * 1024, ge=1024, description="larger request bodies get 413")
    max_batch: int = Field(256, ge=1, le=256, description="robots per /act/batch call")
    correct_default: bool = Field(False, description="CRAR_CORRECT_DEFAULT: deploy-time Risk "
                                                     "Correction when a request does not say")
    rho_max: float | None = Field(None, gt=0, description="metres; default: the checkpoint config's "
                                                          "env.rho_max (training hall diagonal, eq. 22)")
    redis_timeout_s: float = Field(0.5, gt=0, le=30, description="per Redis call")
    # the run's algorithm config (SettingsBase: variant, seed, scene, utd, config_file) is used
    # only to accept Redis weights before any checkpoint exists

    @field_validator("redis_url")
    @classmethod
    def _url(cls, v: str | None) -> str | None:
        if v in (None, ""):
            return None
        return check_redis_url(v)

    @field_validator("api_token")
    @classmethod
    def _token(cls, v: SecretStr | None) -> SecretStr | None:
        if v is None or v.get_secret_value().strip() == "":
            return None
        return v

    @property
    def token(self) -> str | None:
        return None if self.api_token is None else self.api_token.get_secret_value()


def build_settings(**flags) -> APISettings:
    """Settings from the environment with the non-None flags on top; exit 2 saying what is wrong."""
    from pydantic import ValidationError

    try:
        return APISettings(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as e:
        msgs = "; ".join(f"{'.'.join(map(str, err['loc'])) or 'settings'}: {err['msg']}" for err in e.errors())
        print(f"crar api: invalid settings: {msgs}", file=sys.stderr)
        raise SystemExit(2) from None
