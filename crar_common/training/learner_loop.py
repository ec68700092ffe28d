"""The distributed learner loop: ingest replay, hold an explicit update-to-data ratio, train TD3 and
the predictor (sigma curriculum), publish weights every N updates, checkpoint atomically, report.

Transport-agnostic: ``source`` (poll / sample / len / received / offset / rebuild), a weight store
(publish) and a status sink are passed in. On start it resumes from the newest valid checkpoint
in ``ckpt_dir`` with every counter and its replay offset, and rebuilds its sampling buffer from the
replay that is still retained.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from threading import Event
from typing import Any

import numpy as np

from crar_common import checkpoint as ckpt
from crar_common.run_config import CRARConfig
from crar_common.training.learner import CRARLearner

log = logging.getLogger(__name__)


def _transport_errors() -> tuple[type[BaseException], ...]:
    try:
        import redis  # optional dependency (the services extra): local training runs without it

        return (redis.RedisError, ConnectionError, OSError)
    except ImportError:  # pragma: no cover
        return (ConnectionError, OSError)


RATE_WINDOW_S = 10.0  # seconds over which status reports updates/s and transitions/s


class LearnerService:
    def __init__(self, cfg: CRARConfig, source, weights, ckpt_dir: str | Path,
                 status_sink: Callable[[dict], None] | None = None,
                 checkpoint_sink: Callable[[str, dict], None] | None = None,
                 publish_every: int = 50, checkpoint_every: int = 2000, min_replay: int | None = None,
                 tensorboard_dir: str | Path | None = None, resume: bool = True, device: str | None = None,
                 episodes=None):
        self.cfg = cfg
        # the fleet's episode records -> metrics.jsonl (training/episode_log.FleetEpisodes; the
        # distributed wiring): checkpoints are then named by the run-wide episode, as local ones
        self.episodes = episodes
        self.wall_base = 0.0  # training wall time before this process (from the checkpoint)
        self.source, self.weights = source, weights
        self.ckpt_dir = Path(ckpt_dir)
        self.status_sink, self.checkpoint_sink = status_sink, checkpoint_sink
        self.publish_every, self.checkpoint_every = publish_every, checkpoint_every
        self.min_replay = cfg.train.learning_starts if min_replay is None else min_replay
        self.learner = CRARLearner(cfg, device)
        self.rng = np.random.default_rng([cfg.train.seed, 31337])
        self.received_base = 0  # transitions received before this process (from the checkpoint)
        self.weights_version = 0
        self.version_updates: dict[int, int] = {}  # weights version -> learner updates when published
        self.lags: deque[int] = deque(maxlen=512)
        self.metrics: dict[str, float] = {}
        self._t0 = time.monotonic()
        self.rates = {"updates_per_s": 0.0, "transitions_per_s": 0.0}
        self.redis_ok = True
        self.last_checkpoint: str | None = None
        self._tb = None
        if tensorboard_dir is not None:
            # lazy: 0.46 s (measured), paid only when TensorBoard logs are written
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(tensorboard_dir))
        self._published_warm: bool | None = None
        self.resumed_meta: dict[str, Any] | None = None  # the checkpoint's meta when resumed (wirings read theirs)
        if resume:
            self._resume()
        # (time, updates, received) at each report, over the last RATE_WINDOW_S: from the counters
        # as restored, so a resumed learner's first rate is not its whole history
        self._rate_marks: deque[tuple[float, int, int]] = deque([(time.monotonic(), self.updates, self.received)])

    # ------------------------------------------------------------------ counters
    @property
    def updates(self) -> int:
        return self.learner.updates

    @property
    def received(self) -> int:
        return self.received_base + self.source.received

    def allowed_updates(self) -> int:
        """Updates the update-to-data ratio allows now: floor(utd * (received - min_replay)) - updates
        done, i.e. credit is earned from the moment updates may start (as in local training)."""
        if len(self.source) < self.min_replay:
            return 0
        return int(self.cfg.train.utd * (self.received - self.min_replay)) - self.updates

    # ------------------------------------------------------------------ resume / checkpoints
    def _resume(self) -> None:
        found = ckpt.resumable(self.ckpt_dir, self.cfg.hash, " (point CRAR_CHECKPOINT_DIR elsewhere)",
                               self.cfg.to_dict())
        if found is None:
            return
        path, meta = found
        self.learner.load_state_dict(ckpt.load_trainer_state(path))
        self.resumed_meta = meta
        self.received_base = int(meta["received"])
        self.weights_version = int(meta["weights_version"])
        self.wall_base = float(meta.get("wall_s") or 0.0)
        if self.episodes is not None and meta.get("fleet_episodes"):
            self.episodes.load_state_dict(meta["fleet_episodes"])
        if hasattr(self.weights, "floor"):  # publish above every version consumers may hold
            self.weights.floor = self.weights_version
        self.rng.bit_generator.state = meta["rng"]
        restored = self.source.rebuild(meta["replay_offset"]) if meta["replay_offset"] != "0-0" else 0
        rp = path / "replay.npz"
        if rp.exists() and hasattr(self.source, "load_state_dict"):  # a saved replay: exact continuation
            with np.load(rp) as z:
                self.source.load_state_dict(z)
            restored = len(self.source)
        self.source.received = 0
        self.last_checkpoint = path.name
        log.info("resumed from %s: %d updates, %d transitions received, sigma stage %d, offset %s "
                 "(%d transitions restored from the stream)", path, self.updates, self.received,
                 self.learner.sigma_stage, meta["replay_offset"], restored)

    def checkpoint_meta(self) -> dict[str, Any]:
        """The one checkpoint metadata format of both wirings; a wiring adds its own keys
        (the local one: episode, its actor's state, its driver's counters)."""
        return {"config": self.cfg.to_dict(), "config_hash": self.cfg.hash, "variant": self.cfg.variant.name,
                "updates": self.updates, "received": self.received, "replay_offset": self.source.offset,
                "weights_version": self.weights_version, "sigma_stage": self.learner.sigma_stage,
                "heldout_mse": self.learner.heldout_mse(), "trusted": self.learner.trusted(),
                "rng": self.rng.bit_generator.state, "env_steps": self.received, "wall_s": self.wall_s,
                **({"episode": self.episodes.episode, "fleet_episodes": self.episodes.state_dict()}
                   if self.episodes is not None else {"episode": None})}

    @property
    def wall_s(self) -> float:
        """Training wall time of the run, over every learner process (kept in checkpoints)."""
        return self.wall_base + time.monotonic() - self._t0

    def save_checkpoint(self, name: str | None = None, extra_meta: dict[str, Any] | None = None,
                        save_replay: bool = False, prune: bool = True) -> Path:
        """Write checkpoint ``name`` atomically (default: ``ckpt-<episode:06d>`` after the run-wide
        episode, as local training names them, where the learner logs the fleet's episodes; else
        ``ckpt-<updates:09d>``); with ``save_replay`` the sampling buffers go in too (an exact
        continuation on resume)."""
        if name is None:
            name = f"ckpt-{self.episodes.episode:06d}" if self.episodes is not None else f"ckpt-{self.updates:09d}"
        meta = {**self.checkpoint_meta(), **(extra_meta or {})}
        replay = self.source.state_dict() if save_replay and hasattr(self.source, "state_dict") else None
        path = ckpt.write_checkpoint(self.ckpt_dir, name, self.learner.weights(), meta, self.learner.state_dict(),
                                     replay)
        if prune:
            ckpt.prune(self.ckpt_dir, self.cfg.train.keep_last)
        self.last_checkpoint = name
        if self.checkpoint_sink is not None:
            try:
                self.checkpoint_sink(name, {"path": str(path.resolve()), "updates": self.updates,
                                            "weights_version": self.weights_version, "time": time.time(),
                                            "sigma_stage": self.learner.sigma_stage})
            except _transport_errors() as e:
                log.warning("could not list checkpoint %s in Redis: %s", name, e)
        return path

    def _safe_checkpoint(self) -> None:
        try:
            self.save_checkpoint()
        except OSError as e:  # a full or failing disk must not kill training
            log.error("checkpoint at %d updates failed: %s", self.updates, e)

    # ------------------------------------------------------------------ weights / status
    def publish(self) -> None:
        try:
            warm = self.received < self.cfg.train.warmup_steps
            self.weights_version = self.weights.publish(
                self.learner.weights(), sigma_stage=self.learner.sigma_stage, trusted=self.learner.trusted(),
                updates=self.updates, warmup=warm)
            self.version_updates[self.weights_version] = self.updates
            self._published_warm = warm
            self.redis_ok = True
        except _transport_errors() as e:
            self.redis_ok = False
            log.warning("weights publish failed: %s", e)

    def status(self) -> dict[str, Any]:
        return {"updates": self.updates, "received": self.received, "replay_size": len(self.source),
                "sigma_stage": self.learner.sigma_stage, "heldout_mse": self.learner.heldout_mse(),
                "trusted": self.learner.trusted(), "losses": {k: v for k, v in self.metrics.items()},
                **self.rates, "policy_lag": float(np.mean(self.lags)) if self.lags else 0.0,
                "weights_version": self.weights_version, "time": time.time(), "checkpoint": self.last_checkpoint,
                "bad_messages": getattr(self.source, "bad", 0), "offset": self.source.offset,
                "duplicates": getattr(self.source, "duplicates", 0),  # resends skipped
                "id_collisions": getattr(self.source, "id_collisions", 0),  # two live actors with one id
                "missing_rows": getattr(self.source, "missing_rows", 0),  # gaps in an actor's sequence
                "env_steps": self.received}

    def _report(self, force: bool = False) -> None:
        now = time.monotonic()
        due = now - self._rate_marks[-1][0] >= 1.0
        if not due and not force:
            return
        if due:
            # rates over the last RATE_WINDOW_S seconds, not the last report's 1 s: actors deliver in
            # bursts (chunks, back-pressure), so a 1 s window read 0.0 transitions/s most of the time
            self._rate_marks.append((now, self.updates, self.received))
            while len(self._rate_marks) > 2 and now - self._rate_marks[1][0] >= RATE_WINDOW_S:
                self._rate_marks.popleft()
            t0, u0, r0 = self._rate_marks[0]
            dt = max(1e-9, now - t0)
            self.rates = {"updates_per_s": (self.updates - u0) / dt, "transitions_per_s": (self.received - r0) / dt}
        st = self.status()
        if self.episodes is not None:
            try:
                self.episodes.poll({"sigma_stage": self.learner.sigma_stage, "updates": self.updates,
                                    "wall_s": self.wall_s, "steps_per_s": self.rates["transitions_per_s"],
                                    "updates_per_s": self.rates["updates_per_s"]})
            except _transport_errors() as e:
                log.debug("episode records unreadable: %s", e)
            st["episodes"] = self.episodes.episode
            st["last_eval"] = self.episodes.last_eval  # the evaluator's newest validation, if any
        if self._tb is not None:
            for k in ("replay_size", "sigma_stage", "updates_per_s", "transitions_per_s", "policy_lag"):
                self._tb.add_scalar(f"learner/{k}", float(st[k]), self.updates)
            for k, v in self.metrics.items():
                self._tb.add_scalar(k, v, self.updates)
        if self.status_sink is not None:
            try:
                self.status_sink(st)
                self.redis_ok = True
            except _transport_errors() as e:
                self.redis_ok = False
                log.debug("status write failed: %s", e)

    # ------------------------------------------------------------------ loop
    def _poll(self, block_ms: int) -> int:
        n = self.source.poll(block_ms=block_ms)
        versions = getattr(self.source, "new_versions", None)
        if versions:
            # policy lag: learner updates between the weights that acted and now (when consumed)
            for v in versions:
                self.lags.append(self.updates - self.version_updates.get(v, self.updates))
            versions.clear()
        return n

    def step(self, block_ms: int = 0, max_updates: int | None = 8) -> int:
        """Ingest what arrived, then the updates the update-to-data ratio allows (at most
        ``max_updates``; None: all). Publishes every ``publish_every`` updates and whenever the
        warm-up ends, checkpoints every ``checkpoint_every``. Returns the updates done.
        Transport errors propagate (``run`` retries them)."""
        allowed = self.allowed_updates()
        self._poll(block_ms=0 if allowed > 0 else block_ms)
        allowed = self.allowed_updates()
        n = allowed if max_updates is None else min(allowed, max_updates)
        for _ in range(max(0, n)):
            batch = self.source.sample(self.cfg.td3.batch_size, self.rng)
            self.metrics = self.learner.update(batch, getattr(self.source, "heldout", None))
            if self.updates % self.publish_every == 0:
                self.publish()
            if self.checkpoint_every and self.updates % self.checkpoint_every == 0:
                self._safe_checkpoint()
        if self._published_warm and self.received >= self.cfg.train.warmup_steps:
            self.publish()  # the actors leave warm-up as soon as the fleet's data passes warmup_steps
        return max(0, n)

    def run(self, stop: Event | None = None, max_updates: int | None = None, max_seconds: float | None = None) -> dict:
        stop = stop or Event()
        errors = _transport_errors()
        self.publish()
        deadline = None if max_seconds is None else time.monotonic() + max_seconds
        delay, waiting_logged = 0.1, 0.0
        try:
            while not stop.is_set():
                if max_updates is not None and self.updates >= max_updates:
                    break
                if deadline is not None and time.monotonic() > deadline:
                    break
                try:
                    n = self.step(block_ms=100)
                    self.redis_ok, delay = True, 0.1
                except errors as e:
                    self.redis_ok = False
                    log.warning("replay read failed (%s); retrying in %.1f s", e, delay)
                    stop.wait(delay)
                    delay = min(2.0, delay * 2)
                    continue
                if n == 0 and len(self.source) < self.min_replay and time.monotonic() - waiting_logged > 10:
                    waiting_logged = time.monotonic()
                    log.info("waiting for replay: %d / %d transitions", len(self.source), self.min_replay)
                self._report()
        finally:
            try:  # take in what the actors flushed on their way out, so it is counted
                for _ in range(50):
                    if self._poll(block_ms=50) == 0:
                        break
            except errors as e:
                log.warning("final replay read failed: %s", e)
            self._report(force=True)  # the last episode records, before the final checkpoint
            if self.updates:
                self._safe_checkpoint()
                self.publish()
            self._report(force=True)
            if self._tb is not None:
                self._tb.close()
            if self.episodes is not None and self.episodes.log is not None:
                self.episodes.log.close()
        return self.status()
