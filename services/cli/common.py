"""What the command modules share: one-line errors with exit code 2, the checks of --scene and
--policy that produce them, and the settings tree read the same way by every command."""

from __future__ import annotations

import typer
from pydantic import ValidationError

from crar_common.run_config import CRARConfig
from services.settings import load_settings


def fail(msg: str) -> None:
    """One line on stderr, exit code 2, no traceback."""
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


def scene_or_fail(scene: str) -> None:
    # lazy: crar_common.scenes.families (scipy), adds 0.4 s to crar --help (measured)
    from crar_common.scenes.families import scene_or_family

    try:
        scene_or_family(scene)  # a shipped scene, a scene file or a world family
    except (ValueError, OSError) as e:
        fail(f"--scene: {e}")


def policy_or_fail(name: str, correct: bool = False):
    # lazy: crar_common.evaluation (torch, pybullet), adds 2.2 s to crar --help (measured)
    from crar_common.evaluation import make_policy

    try:
        return make_policy(name, correct=correct)
    except ValueError as e:
        fail(f"--policy: {e}")


def settings_or_fail(cls, flags: dict):
    """The settings tree for these flags, or exit 2 naming what is wrong."""
    try:
        return load_settings(cls, {k: v for k, v in flags.items() if v is not None})
    except ValidationError as e:
        fail("invalid settings: " + "; ".join(f"{'.'.join(map(str, err['loc'])) or 'settings'}: {err['msg']}"
                                              for err in e.errors()))
    except ValueError as e:
        fail(f"invalid settings: {e}")


def settings_config(cls, flags: dict) -> CRARConfig:
    """The run config these flags resolve to, or exit 2 naming what is wrong."""
    return settings_or_fail(cls, flags).algorithm_config()
