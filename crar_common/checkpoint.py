"""Checkpoints: safetensors weights + JSON metadata (+ full trainer state), written atomically.

Layout of one checkpoint directory ``<dir>/ckpt-<episode:06d>/``:
    weights.safetensors  inference weights (policy.*, predictor.*) - what eval and /act load
    trainer.pt           learner state: networks, targets, optimisers, counters (torch.save of
                         tensors and plain types only; loaded with weights_only=True)
    replay.npz           optional replay contents
    meta.json            config, config hash, counters, curriculum stage, k_eta, RNG states, the
                         sha256 of every other file; written last - a directory without a valid
                         meta.json, or whose hashes do not match, is not a checkpoint.
A checkpoint is built in ``ckpt-<n>.tmp`` and renamed into place, so readers never see half of one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

log = logging.getLogger(__name__)
SCHEMA = 1


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_checkpoint(directory: Path, name: str, weights: dict[str, torch.Tensor], meta: dict[str, Any],
                     trainer_state: dict[str, Any] | None = None, replay: dict[str, np.ndarray] | None = None) -> Path:
    """Write checkpoint ``directory/name`` atomically and return its path."""
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / name
    tmp = directory / f"{name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    save_file({k: v.contiguous() for k, v in weights.items()}, str(tmp / "weights.safetensors"))
    if trainer_state is not None:
        torch.save(trainer_state, tmp / "trainer.pt")
    if replay is not None:
        np.savez(tmp / "replay.npz", **replay)
    files = {p.name: _sha256(p) for p in sorted(tmp.iterdir())}
    meta = {**meta, "schema": SCHEMA, "files": files, "written_at": time.time()}
    with (tmp / "meta.json").open("w") as f:
        json.dump(meta, f, indent=1, default=_json_default)
        f.flush()
        os.fsync(f.fileno())
    if final.exists():
        old = directory / f"{name}.old"
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old)
    else:
        tmp.rename(final)
    return final


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def read_meta(path: Path, verify: bool = True) -> dict[str, Any]:
    """Metadata of a checkpoint directory; raises ValueError when it is incomplete or corrupt."""
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: no readable meta.json ({e})") from e
    if verify:
        for fname, digest in meta.get("files", {}).items():
            f = path / fname
            if not f.exists() or _sha256(f) != digest:
                raise ValueError(f"{path}: {fname} is missing or does not match its checksum")
    return meta


def list_checkpoints(directory: Path) -> list[Path]:
    """Checkpoint directories (complete or not) by name, oldest first; temp dirs excluded."""
    if not directory.exists():
        return []
    return sorted(p for p in directory.iterdir() if p.is_dir() and p.name.startswith("ckpt-")
                  and not p.name.endswith((".tmp", ".old")))


def latest_valid(directory: Path) -> Path | None:
    """The newest checkpoint that verifies; corrupt ones are skipped with a log line."""
    for p in reversed(list_checkpoints(directory)):
        try:
            read_meta(p)
            return p
        except ValueError as e:
            log.warning("skipping corrupt checkpoint: %s", e)
    return None


def config_differences(stored: dict[str, Any], current: dict[str, Any], prefix: str = "") -> list[str]:
    """The settings two config dicts (``CRARConfig.to_dict``) disagree on, as "section.field: stored
    -> current"; a field one of them lacks (added later, so stored only when set) shows as "<default>"."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key, "<default>"), current.get(key, "<default>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out


# settings that only say how long a run goes on: a run resumed with more episodes continues the same
# run (no step of it reads the episode budget; the trainer stops on it), so they may differ on resume
RUN_LENGTH = ("train.episodes",)


def resumable(directory: Path, config_hash: str, hint: str = "",
              config: dict[str, Any] | None = None) -> tuple[Path, dict[str, Any]] | None:
    """The newest valid checkpoint in ``directory`` and its metadata, or None when there is none.
    Raises ValueError when it was made under another config (resuming would mix settings), naming
    the settings that differ when ``config`` (this run's, as a dict) is given. A checkpoint whose
    config differs from this run's only in the run's length (``RUN_LENGTH``: a run extended to more
    episodes) resumes."""
    path = latest_valid(directory)
    if path is None:
        log.info("no checkpoint in %s: starting fresh", directory)
        return None
    meta = read_meta(path)
    if meta["config_hash"] != config_hash:
        # through JSON, as the checkpoint's was stored: tuples as lists
        diff = config_differences(meta.get("config") or {}, json.loads(json.dumps(config))) if config else []
        if diff and all(d.split(":", 1)[0] in RUN_LENGTH for d in diff):
            log.info("resuming %s with another run length (%s)", path, "; ".join(diff))
            return path, meta
        what = f" (the checkpoint's -> this run's: {'; '.join(diff)})" if diff else ""
        raise ValueError(f"checkpoint {path} was made with config {meta['config_hash']}, this run is "
                         f"{config_hash}{what}: refusing to resume with different settings{hint}")
    return path, meta


def prune(directory: Path, keep_last: int) -> None:
    for p in list_checkpoints(directory)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(p, ignore_errors=True)


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    return load_file(str(path / "weights.safetensors"))


def load_trainer_state(path: Path) -> dict[str, Any]:
    # map to the CPU: a checkpoint written by a learner on a GPU loads on a machine without one;
    # load_state_dict then copies each tensor onto the learner's device
    return torch.load(path / "trainer.pt", weights_only=True, map_location="cpu")


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint dir, a run dir (its best, else newest valid checkpoint) or a checkpoints dir."""
    p = Path(path)
    if p.is_file() and p.name == "weights.safetensors":
        p = p.parent
    if (p / "meta.json").exists():
        return p
    for cand in (p / "checkpoints" / "best", p / "best"):
        if (cand / "meta.json").exists():
            return cand
    for d in (p / "checkpoints", p):
        found = latest_valid(d)
        if found is not None:
            return found
    raise ValueError(f"no valid checkpoint at {path}")
