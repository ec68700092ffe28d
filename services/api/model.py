"""The served model and its holder: load a checkpoint or Redis weights, swap atomically.

A ``ServedModel`` is immutable once built: the run config, NumPy copies of the policy and the
risk predictor (the batched fast paths ``/act`` runs), the curriculum's trusted horizons, and
where the weights came from. ``ModelHolder.current`` is one attribute: a swap is a single
assignment on the event loop thread, and a batch of ``/act`` calls reads it once, so every
request is answered entirely by the old or entirely by the new model and none is dropped.

Follow mode (the default): the holder looks every ``poll_s`` seconds for newer weights - in the
Redis weight store when a Redis URL is configured, else the newest valid checkpoint in the
directory - and swaps them in. With Redis and no checkpoint yet (a learner that has published
weights but not written a checkpoint), the config comes from the settings (CRAR_VARIANT,
CRAR_SEED, CRAR_SCENE, CRAR_UTD or CRAR_CONFIG_FILE, as the learner reads them). ``POST /checkpoints/{id}/activate`` pins one checkpoint (no
following) until ``POST /model/follow``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from crar_common.agents.networks import FastRiskPredictor, PolicyNet
from crar_common.agents.policy import InferencePolicy
from crar_common.env.scene import load_scene
from crar_common.run_config import CRARConfig
from crar_common.training import checkpoint as ckpt
from crar_common.transport.codec import WeightsBlob

log = logging.getLogger("crar.api.model")
N_BEAMS = 180  # the API's wire format; a checkpoint for another LiDAR is refused at load


# ---------------------------------------------------------------------------- fast kernels
class NumpyPolicy:
    """PolicyNet as NumPy: obs float32[B, 35] -> normalised action float32[B, 2] in [-1, 1].

    Same maths as ``PolicyNet.forward`` (Linear + ReLU hidden layers, Linear + tanh out); eager
    torch spends ~150 us per call in dispatch on this machine, this ~20 us. Equal to torch
    within float32 rounding (tests check 1e-5).
    """

    def __init__(self, net: PolicyNet) -> None:
        linears = [m for m in net.net if isinstance(m, torch.nn.Linear)]
        self.layers = [(m.weight.detach().numpy().T.astype(np.float32).copy(),
                        m.bias.detach().numpy().astype(np.float32).copy()) for m in linears]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, np.float32)
        for w, b in self.layers[:-1]:
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
        w, b = self.layers[-1]
        out = h @ w
        out += b
        return np.tanh(out, out=out)


class BatchRiskPredictor(FastRiskPredictor):
    """``FastRiskPredictor``'s weights over a batch: scans float32[B, 3, 180] metres, feats
    float32[B, 6] -> risk' float32[B, 3] in [0, 1].

    Each convolution is one gather with precomputed indices (padding folded in: circular
    indices wrap, zero padding reads an appended zero row) and one matmul, instead of
    concatenate + sliding_window_view per call: about 4x less Python overhead at B = 1.
    Equal to the torch forward within float32 rounding (tests check 1e-5).
    """

    def __init__(self, net) -> None:
        super().__init__(net)
        length = net.cfg.n_beams
        self._gathers = []  # (index int[L_out, k], weight [k*C, out] in (tap, channel) order, bias)
        for w, b in self.convs:
            c_in = w.shape[0] // self.kernel
            pos = np.arange(0, length + 2 * self.pad - self.kernel + 1, self.stride)[:, None] \
                + np.arange(self.kernel)[None, :] - self.pad
            if self.circular:
                idx = pos % length
            else:
                idx = np.where((pos < 0) | (pos >= length), length, pos)
            w_tc = w.reshape(c_in, self.kernel, -1).transpose(1, 0, 2).reshape(self.kernel * c_in, -1)
            self._gathers.append((idx, np.ascontiguousarray(w_tc), b))
            length = idx.shape[0]

    def batch(self, scans: np.ndarray, feats: np.ndarray) -> np.ndarray:
        h = np.asarray(scans, np.float32) * self.inv_l_max
        np.maximum(h, 0.0, out=h)  # clip(h, 0, 1) without np.clip's wrapper cost
        np.minimum(h, 1.0, out=h)
        h = h.transpose(0, 2, 1)  # [B, L, C]
        n = h.shape[0]
        for idx, w, b in self._gathers:
            if not self.circular:
                h = np.concatenate([h, np.zeros((n, 1, h.shape[2]), np.float32)], axis=1)
            win = h[:, idx]  # [B, L_out, k, C]
            h = win.reshape(n, idx.shape[0], -1) @ w
            h += b
            np.maximum(h, 0.0, out=h)
        g = h @ self.gate_w
        g += self.gate_b
        h = h / (1.0 + np.exp(-g))  # ScanAttention: h * sigmoid(gate(h))
        length, c = h.shape[1], h.shape[2]
        lp = length // self.pool
        h = h[:, : lp * self.pool].reshape(n, lp, self.pool, c).max(axis=2)
        s = h.reshape(n, -1) @ self.scan_w
        s += self.scan_b
        np.maximum(s, 0.0, out=s)
        r = np.asarray(feats, np.float32)
        for w, b in self.robot:
            r = r @ w
            r += b
            np.maximum(r, 0.0, out=r)
        z = np.concatenate([s, r], axis=1) @ self.fuse_w
        z += self.fuse_b
        np.maximum(z, 0.0, out=z)
        out = z @ self.head_w
        out += self.head_b
        np.maximum(out, 0.0, out=out)
        return np.minimum(out, 1.0, out=out)


# ---------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class ServedModel:
    cfg: CRARConfig
    config_hash: str
    policy: NumpyPolicy
    predictor: BatchRiskPredictor | None
    trusted: tuple[bool, bool, bool]
    version: int  # weights version (learner's counter)
    source: str  # "checkpoint" | "redis"
    model_id: str  # "ckpt-000040" or "redis:v17"
    checkpoint: str | None  # checkpoint name when source == "checkpoint"
    rho_max: float  # metres, eq. (22): the training hall's diagonal (EnvConfig.rho_max)
    sigma_stage: int
    meta: dict[str, Any] = field(default_factory=dict, repr=False)  # small counters for /status
    loaded_at: float = field(default_factory=time.time)

    def info(self) -> dict[str, Any]:
        r = self.cfg.env.robot
        return {"model_id": self.model_id, "version": self.version, "source": self.source,
                "checkpoint": self.checkpoint, "config_hash": self.config_hash,
                "variant": self.cfg.variant.name, "sigma_stage": self.sigma_stage,
                "trusted": list(self.trusted), "rho_max": self.rho_max, "loaded_at": self.loaded_at,
                "has_predictor": self.predictor is not None,
                "correction_available": bool(self.cfg.variant.correction),
                "robot": {"v_max": r.v_max, "omega_max": r.omega_max, "l_min": r.l_min,
                          "l_max": r.l_max, "n_beams": r.n_beams, "dt": r.dt},
                **{k: v for k, v in self.meta.items() if k in ("episode", "updates", "env_steps")}}


def _check_config(cfg: CRARConfig, where: str) -> None:
    r = cfg.env.robot
    if r.n_beams != N_BEAMS or r.n_beams % r.n_alpha:
        raise ValueError(f"{where}: made for a {r.n_beams}-beam LiDAR; this API serves {N_BEAMS} beams")


def _build(cfg: CRARConfig, tensors: dict[str, torch.Tensor]) -> tuple[NumpyPolicy, BatchRiskPredictor | None]:
    pol = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
    try:
        pol.load_state_dict(tensors)
    except (KeyError, RuntimeError) as e:  # names or shapes that do not fit the config
        raise ValueError(f"weights do not fit the config: {e}") from e
    pred = BatchRiskPredictor(pol.predictor) if pol.predictor is not None else None
    return NumpyPolicy(pol.net), pred


def training_rho_max(cfg: CRARConfig, override: float | None = None) -> float:
    """rho_max of eq. (22) the policy was trained with (metres): the config's ``env.rho_max``
    (the training hall's diagonal, 72.1 m), else - a config that leaves it <= 0 - the training
    scene's diagonal, as ``NavEnv`` does."""
    if override is not None:
        return float(override)
    fixed = float(getattr(cfg.env, "rho_max", 0.0) or 0.0)
    if fixed > 0:
        return fixed
    try:
        return float(load_scene(cfg.train.scene).diagonal)
    except (ValueError, OSError) as e:
        raise ValueError(f"cannot load training scene {cfg.train.scene!r} for rho_max ({e}); "
                         "set CRAR_RHO_MAX to its diagonal in metres") from e


def _trusted(value, default=(False, False, False)) -> tuple[bool, bool, bool]:
    try:
        t = tuple(bool(x) for x in value)
    except TypeError:
        return tuple(default)
    return t if len(t) == 3 else tuple(default)


def load_checkpoint_model(path: Path, rho_max: float | None = None) -> ServedModel:
    """A verified checkpoint directory -> ServedModel. Raises ValueError when it is not usable."""
    meta = ckpt.read_meta(path)  # verifies every file's checksum
    try:
        cfg = CRARConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: meta.json has no usable config ({e})") from e
    _check_config(cfg, str(path))
    policy, predictor = _build(cfg, ckpt.load_weights(path))
    return ServedModel(cfg=cfg, config_hash=cfg.hash, policy=policy, predictor=predictor,
                       trusted=_trusted(meta.get("trusted")), version=int(meta.get("weights_version", 0)),
                       source="checkpoint", model_id=path.name, checkpoint=path.name,
                       rho_max=training_rho_max(cfg, rho_max), sigma_stage=int(meta.get("sigma_stage", 0)),
                       meta={k: meta[k] for k in ("episode", "updates", "env_steps") if k in meta})


def model_from_blob(cfg: CRARConfig, blob: WeightsBlob, rho_max: float,
                    previous: ServedModel | None = None) -> ServedModel:
    """Weights from the Redis weight store (made under ``cfg``: the store checked the hash).
    Trust and stage come with the blob, else from the model served before."""
    policy, predictor = _build(cfg, blob.tensors)
    m = blob.meta or {}
    trusted0 = previous.trusted if previous is not None else (False, False, False)
    stage0 = previous.sigma_stage if previous is not None else 0
    return ServedModel(cfg=cfg, config_hash=cfg.hash, policy=policy, predictor=predictor,
                       trusted=_trusted(m.get("trusted"), trusted0), version=int(blob.version),
                       source="redis", model_id=f"redis:v{int(blob.version)}", checkpoint=None,
                       rho_max=rho_max, sigma_stage=int(m.get("sigma_stage", stage0)),
                       meta={"updates": m["updates"]} if "updates" in m else {})


def checkpoints_dir(path: Path) -> Path:
    """The directory whose checkpoints /checkpoints lists, from CRAR_CHECKPOINT."""
    if (path / "meta.json").exists():
        return path.parent
    if (path / "checkpoints").is_dir():
        return path / "checkpoints"
    return path


# ---------------------------------------------------------------------------- the holder
class ModelHolder:
    """The model /act serves, how it was chosen, and the follow loop.

    ``current`` is read without a lock (one attribute read); changes go through ``_swap`` on
    the event loop thread. Loading (file reads, checksum, weight copies) runs in a worker
    thread so requests keep flowing meanwhile.
    """

    def __init__(self, settings, redis_client=None, on_swap=None) -> None:
        self.settings = settings
        root = Path(settings.checkpoint)
        self.root = root.parent if root.name == "weights.safetensors" else root
        self.directory = checkpoints_dir(self.root)
        self.current: ServedModel | None = None
        self.pinned: str | None = None  # checkpoint name when pinned
        self.follow = bool(settings.follow_newest)
        self.swaps = 0
        self.redis = redis_client
        self.redis_seen = 0  # last Redis weights version looked at (loaded or refused)
        self.redis_refused = 0
        self.last_error: str | None = None
        self._lock = asyncio.Lock()
        self._on_swap = on_swap
        self._store = None
        self._bad: set[tuple[str, int]] = set()
        self._settings_cfg: CRARConfig | None = None

    # ----- start
    async def start(self) -> None:
        """Load the first model. A directory without a checkpoint yet is fine in follow mode (not
        ready until one appears); otherwise a bad path fails the start."""
        explicit = (self.root / "meta.json").exists()
        if explicit or not self.follow:
            path = await asyncio.to_thread(ckpt.resolve_checkpoint, self.root)
            model = await asyncio.to_thread(load_checkpoint_model, path, self.settings.rho_max)
            self._swap(model)
            if explicit:
                self.pinned = path.name  # a named checkpoint is served as given
            else:
                self.follow = False
            return
        if not self.directory.exists():  # e.g. the learner has not written its first checkpoint
            log.warning("CRAR_CHECKPOINT %s does not exist (yet): waiting for a checkpoint", self.root)
        try:
            await self.poll()
        except Exception as e:  # the follow loop retries
            log.warning("no model yet: %s", e)
        if self.current is None:
            log.warning("no valid checkpoint in %s yet: /readyz answers 503 until one appears", self.directory)

    # ----- swaps
    def _swap(self, model: ServedModel) -> None:
        old = self.current
        self.current = model
        self.swaps += old is not None
        log.info("serving %s (version %d, config %s)", model.model_id, model.version, model.config_hash)
        if self._on_swap is not None:
            self._on_swap(model)

    async def activate(self, path: Path) -> ServedModel:
        """Pin the checkpoint at ``path`` (ValueError when it is not usable)."""
        async with self._lock:
            model = await asyncio.to_thread(load_checkpoint_model, path, self.settings.rho_max)
            self.pinned = path.name
            self._swap(model)
            return model

    async def unpin(self) -> ServedModel | None:
        """Follow the newest weights again (and look for them now)."""
        self.pinned = None
        self.follow = True
        self.redis_seen = 0  # re-read the store: the pinned model may be older than its weights
        await self.poll()
        return self.current

    # ----- follow
    def _config(self) -> CRARConfig:
        """The config weights are expected under: the served model's, else (nothing loaded yet)
        the one the settings name, exactly as the learner builds it."""
        if self.current is not None:
            return self.current.cfg
        if self._settings_cfg is None:
            self._settings_cfg = self.settings.algorithm_config()
        return self._settings_cfg

    def _weight_store(self):
        if self.redis is None:
            return None
        from crar_common.transport.keys import Keys
        from crar_common.transport.weights import RedisWeightStore

        chash = self._config().hash
        if self._store is None or self._store.config_hash != chash:
            self._store = RedisWeightStore(self.redis, Keys(self.settings.run_id), chash)
            self.redis_seen = 0
        return self._store

    def _fetch_redis(self, store) -> WeightsBlob | None:
        latest = store.latest_version()
        if latest <= self.redis_seen:
            return None
        refused = store.refused
        blob = store.fetch_if_newer(self.redis_seen)
        self.redis_seen = latest  # a refused blob is not fetched again
        if blob is None and store.refused > refused:
            self.redis_refused += 1
            self.last_error = f"Redis weights v{latest} refused: config hash differs from {store.config_hash}"
        return blob

    def _newer_checkpoint(self) -> ServedModel | None:
        """The newest usable ``ckpt-*`` when it is newer than the one served, else None."""
        cur = self.current
        cur_name = cur.checkpoint if cur is not None and cur.source == "checkpoint" else None
        for p in reversed(ckpt.list_checkpoints(self.directory)):
            if p.name == cur_name or (cur_name and cur_name.startswith("ckpt-") and p.name < cur_name):
                return None  # never step back to an older checkpoint
            try:
                key = (p.name, (p / "meta.json").stat().st_mtime_ns)
            except OSError:
                continue  # being replaced right now
            if key in self._bad:
                continue
            try:
                return load_checkpoint_model(p, self.settings.rho_max)
            except ValueError as e:
                self._bad.add(key)
                self.last_error = str(e)
                log.warning("skipping checkpoint: %s", e)
        return None

    def _any_checkpoint(self) -> ServedModel | None:
        """A run dir with only ``best`` (no ``ckpt-*``): what resolve_checkpoint picks."""
        if ckpt.list_checkpoints(self.directory):
            return None  # the ckpt-* path above decides (and remembers corrupt ones)
        try:
            return load_checkpoint_model(ckpt.resolve_checkpoint(self.root), self.settings.rho_max)
        except ValueError:
            return None

    async def poll(self) -> bool:
        """One look for newer weights; True when a new model was swapped in."""
        if not self.follow or self.pinned is not None:
            return False
        async with self._lock:
            if self.pinned is not None:
                return False
            model = None
            if self.current is None:  # nothing yet: the newest checkpoint gives the config
                model = await asyncio.to_thread(self._newer_checkpoint) or \
                    await asyncio.to_thread(self._any_checkpoint)
                if model is not None:
                    self._swap(model)
                model = None
            store = self._weight_store()
            if store is not None:  # Redis: its weights are the newest (no checkpoint needed)
                blob = await asyncio.to_thread(self._fetch_redis, store)
                if blob is not None:
                    cfg = self._config()
                    rho = self.current.rho_max if self.current is not None else \
                        training_rho_max(cfg, self.settings.rho_max)
                    model = await asyncio.to_thread(model_from_blob, cfg, blob, rho, self.current)
            elif self.current is not None:
                model = await asyncio.to_thread(self._newer_checkpoint)
            if model is not None and not self.pinned:
                self._swap(model)
                return True
            return False


def finite_or_none(x: Any) -> Any:
    """JSON-safe copy: non-finite floats (inf held-out errors before evaluation) become None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    if isinstance(x, np.generic):
        return finite_or_none(x.item())
    return x
