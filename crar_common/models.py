"""The one way to load a trained model for acting.

``load_model(spec)`` takes any of
  * a shipped model's name (looked up in ``$CRAR_MODELS_DIR``, else ``./models``, else the
    ``models/`` folder of this checkout): ``crar`` and ``td3`` are the ``general`` profile's
    (generated worlds), ``paper/crar``, ``paper/td3``, ``paper/crar-s0``, ... the ``paper``
    profile's (the fixed training hall; ``crar reproduce --export models/paper``);
  * a model or checkpoint directory (one with ``meta.json``), or its ``weights.safetensors``;
  * a run directory or a checkpoints directory (its ``best``, else its newest valid checkpoint);
  * ``models/paper/crar`` where only seeded copies ship (``models/paper/crar-s0``, ...): the
    copy whose model card has the best validation score;
and returns the verified checkpoint's ``ActingParams`` with its ``meta.json``. Evaluation, the API,
``Navigator``, export and the reproduction all load through it, so they run the same weights the
same way.
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crar_common import checkpoint as ckpt
from crar_common.acting.params import ActingParams
from crar_common.run_config import CRARConfig

log = logging.getLogger(__name__)

_CHECKOUT_MODELS = Path(__file__).resolve().parents[1] / "models"


@dataclass(frozen=True)
class LoadedModel:
    """What ``load_model`` returns: the acting parameters, the checkpoint's meta.json and where
    it was found."""

    params: ActingParams
    meta: dict[str, Any]
    path: Path

    @property
    def cfg(self) -> CRARConfig:
        return self.params.cfg


def models_dirs() -> list[Path]:
    """Where shipped model names are looked up, first match wins."""
    dirs = [Path(os.environ["CRAR_MODELS_DIR"])] if os.environ.get("CRAR_MODELS_DIR") else []
    return [*dirs, Path("models"), _CHECKOUT_MODELS]


def seeded_copy(path: Path) -> Path | None:
    """``models/paper/crar`` when only seeded copies ship (``models/paper/crar-s0``, ...): the one
    whose model card has the best validation score (then the lowest seed), or None."""
    if not path.parent.is_dir():
        return None
    found = []
    for p in path.parent.iterdir():
        m = re.fullmatch(re.escape(path.name) + r"-s(\d+)", p.name)
        if m and (p / "meta.json").exists():
            card = json.loads((p / "meta.json").read_text()).get("card") or {}
            best = (card.get("validation") or {}).get("best_sr")
            found.append((-(best if best is not None else -1.0), int(m.group(1)), p))
    if not found:
        return None
    pick = min(found)[2]
    log.info("%s: using %s (the shipped seed with the best validation score)", path, pick)
    return pick


def find_model(spec: str | Path) -> Path | None:
    """The directory ``spec`` names (a path, a seeded family or a shipped name), or None."""
    p = Path(spec)
    if p.exists():
        return p
    if (s := seeded_copy(p)) is not None:
        return s
    if p.is_absolute() or str(spec).startswith((".", "~")):
        return None
    for base in models_dirs():
        cand = base / p
        if cand.exists():
            return cand
        if (s := seeded_copy(cand)) is not None:
            return s
    return None


def resolve_model(spec: str | Path) -> Path:
    """The checkpoint directory ``spec`` resolves to; ValueError saying what was tried."""
    found = find_model(spec)
    if found is None:
        raise ValueError(f"no model {str(spec)!r}: not a path, and not a shipped model in "
                         f"{', '.join(str(d) for d in models_dirs())}")
    return ckpt.resolve_checkpoint(found)


def load_model(spec: str | Path, rho_max: float | None = None) -> LoadedModel:
    """A shipped name, model, checkpoint or run directory -> its verified weights as acting
    parameters. ValueError when it is not usable (missing, corrupt, weights that do not fit)."""
    p = resolve_model(spec)
    meta = ckpt.read_meta(p)  # verifies every file's checksum
    try:
        cfg = CRARConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{p}: meta.json has no usable config ({e})") from e
    params = ActingParams.from_weights(cfg, ckpt.load_weights(p), meta.get("trusted", (False,) * 3),
                                       int(meta.get("weights_version", 0)), rho_max)
    return LoadedModel(params, {**meta, "path": str(p)}, p)
