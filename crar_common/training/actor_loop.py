"""The collection loop of one actor: env + acting function (with exploration and the k_eta-gated
correction) -> labelled transitions -> chunks to a replay writer; weights pulled every K steps.

Transport-agnostic: the writer (in-memory or Redis), the weight store and the status sink are
passed in. The correction's k_eta counter lives per actor (each actor decides on its own data)
and is reported in its status.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from threading import Event

import numpy as np
import torch

from crar_common.agent import CRARAgent
from crar_common.agents.policy import InferencePolicy
from crar_common.env.nav_env import NavEnv
from crar_common.replay.memory import RiskLabeler, stack_transitions
from crar_common.run_config import CRARConfig

log = logging.getLogger(__name__)


def actor_explore_std(base: float, actor_id: int) -> float:
    """Per-actor exploration noise: actors cycle through 0.5x, 1x, 1.5x, 2x the base std so the
    fleet explores at several scales (Ape-X style diversity, kept mild for a 2-D action)."""
    return base * (0.5 + 0.5 * (actor_id % 4))


@dataclass
class ActorStats:
    env_steps: int = 0
    episodes: int = 0
    produced: int = 0  # transitions handed to the writer
    outcomes: list[str] = field(default_factory=list)

    def success_rate(self, last: int = 20) -> float:
        tail = self.outcomes[-last:]
        return sum(o == "success" for o in tail) / max(1, len(tail))


class ActorWorker:
    def __init__(self, cfg: CRARConfig, actor_id: int, writer, weights, status_sink: Callable[[dict], None] | None = None,
                 chunk_size: int = 32, pull_every: int = 200, explore_std: float | None = None,
                 weights_timeout_s: float = 120.0, progress: Callable[[], dict | None] | None = None,
                 max_ahead: int = 2000):
        self.cfg, self.actor_id = cfg, actor_id
        self.writer, self.weights, self.status_sink = writer, weights, status_sink
        self.chunk_size, self.pull_every = chunk_size, pull_every
        self.explore_std = actor_explore_std(cfg.td3.explore_std, actor_id) if explore_std is None else explore_std
        self.weights_timeout_s = weights_timeout_s
        self.progress, self.max_ahead = progress, max_ahead
        self.max_throttle_s = 60.0
        self.throttled_s = 0.0
        self.env = NavEnv(cfg.train.scene, cfg.env)
        self.policy = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
        self.agent = CRARAgent(cfg, self.policy)
        self.rng = np.random.default_rng([cfg.train.seed, 104729, actor_id])
        self.weights_version = 0
        self.warmup = True
        self.stats = ActorStats()
        self._chunk: list[dict] = []
        self._last_status = 0.0

    # ------------------------------------------------------------------ weights
    def pull_weights(self) -> bool:
        try:
            blob = self.weights.fetch_if_newer(self.weights_version)
        except Exception as e:  # transport down: keep acting with the weights we have
            log.debug("weights pull failed: %s", e)
            return False
        if blob is None:
            return False
        if not all(bool(torch.isfinite(t).all()) for t in blob.tensors.values() if t.is_floating_point()):
            log.error("actor %d: refusing weights version %d with non-finite values", self.actor_id, blob.version)
            self.weights_version = blob.version  # do not fetch the same bad version again
            return False
        self.policy.load_state_dict(blob.tensors)
        self.agent.set_trusted(blob.meta.get("trusted", [False] * 3))
        self.warmup = bool(blob.meta.get("warmup", False))
        self.weights_version = blob.version
        return True

    def wait_for_weights(self, stop: Event) -> bool:
        deadline = time.monotonic() + self.weights_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            if self.pull_weights():
                return True
            log.info("actor %d waiting for the learner's first weights", self.actor_id)
            stop.wait(1.0)
        return self.weights_version > 0

    def throttle(self, stop: Event) -> None:
        """Back-pressure (samples-per-insert): pause while the fleet's data runs more than
        ``max_ahead`` transitions ahead of what the learner's update-to-data ratio has consumed."""
        if self.progress is None:
            return
        t0 = time.monotonic()
        while not stop.is_set():
            if time.monotonic() - t0 > self.max_throttle_s:  # never wait forever on a learner
                log.warning("actor %d: learner far behind for %.0f s; collecting anyway", self.actor_id,
                            self.max_throttle_s)
                break
            try:
                p = self.progress()
            except Exception:
                return
            if not p or p.get("replay_size", 0) < self.cfg.train.learning_starts:
                break
            stale = time.time() - p.get("time", time.time()) > 5.0  # a stalled learner: wait for it
            ahead = p.get("received", 0) - (self.cfg.train.learning_starts + p.get("updates", 0) / self.cfg.train.utd)
            if not stale and ahead <= self.max_ahead:
                break
            self._heartbeat()
            stop.wait(0.05)
        self.throttled_s += time.monotonic() - t0

    # ------------------------------------------------------------------ sending
    def _emit(self, transitions: list[dict]) -> None:
        self._chunk.extend(transitions)
        if len(self._chunk) >= self.chunk_size:
            self._send_chunk()

    def _send_chunk(self) -> None:
        if not self._chunk:
            return
        batch = stack_transitions(self._chunk)
        self.writer.add_batch(batch, weights_version=self.weights_version)
        self.stats.produced += len(self._chunk)
        self._chunk = []
        self.writer.flush()

    def _drain(self, stop: Event | None, deadline: float | None = None) -> None:
        """Retry sending with backoff. Without a deadline it only blocks while the writer's bounded
        queue is full (transport down: collection pauses, nothing is dropped); with one it tries
        until everything is sent or the deadline passes (shutdown)."""
        delay = 0.1
        while self.writer.pending_rows:
            if self.writer.flush():
                return
            if deadline is None:
                if not getattr(self.writer, "full", False) or (stop is not None and stop.is_set()):
                    return
            elif time.monotonic() > deadline:
                log.error("actor %d: %d transitions could not be sent before shutdown", self.actor_id,
                          self.writer.pending_rows)
                return
            time.sleep(delay)
            delay = min(2.0, delay * 2)

    # ------------------------------------------------------------------ status
    def status(self) -> dict:
        c = self.agent.corrector
        return {"actor_id": self.actor_id, "time": time.time(), "env_steps": self.stats.env_steps,
                "episodes": self.stats.episodes, "success_rate": self.stats.success_rate(), "k_eta": c.k_eta,
                "correction_on": c.active(), "weights_version": self.weights_version,
                "pending_rows": self.writer.pending_rows, "sent": getattr(self.writer, "sent", 0),
                "produced": self.stats.produced, "explore_std": self.explore_std,
                "throttled_s": round(self.throttled_s, 1)}

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.status_sink is not None and (force or now - self._last_status >= 1.0):
            self._last_status = now
            try:
                self.status_sink(self.status())
            except Exception as e:
                log.debug("status write failed: %s", e)

    # ------------------------------------------------------------------ loop
    def run(self, stop: Event | None = None, max_steps: int | None = None, max_episodes: int | None = None) -> ActorStats:
        stop = stop or Event()
        if not self.wait_for_weights(stop):
            log.warning("actor %d: no weights from the learner; acting with initial weights", self.actor_id)
        cfg = self.cfg
        try:
            while not stop.is_set():
                if max_episodes is not None and self.stats.episodes >= max_episodes:
                    break
                self._episode(stop, max_steps)
                if max_steps is not None and self.stats.env_steps >= max_steps:
                    break
        finally:
            self._send_chunk()
            self._drain(None, deadline=time.monotonic() + 10.0)  # SIGTERM / end: flush what we hold
            self._heartbeat(force=True)
            self.env.close()
        log.info("actor %d done: %d steps, %d episodes, %d transitions produced", self.actor_id,
                 self.stats.env_steps, self.stats.episodes, self.stats.produced)
        del cfg
        return self.stats

    def _episode(self, stop: Event, max_steps: int | None) -> None:
        env, agent, s = self.env, self.agent, self.stats
        seed = int(np.random.SeedSequence([self.cfg.train.seed, 104729, self.actor_id, s.episodes]).generate_state(1)[0])
        obs, info = env.reset(seed=seed)
        agent.reset()
        labeler = RiskLabeler()
        o = agent.observe(obs, info["scan"], info["goal_bearing"])
        while True:
            a_n = self.rng.uniform(-1.0, 1.0, 2).astype(np.float32) if self.warmup else None
            res = agent.act(o, self.explore_std, self.rng, a_n=a_n)
            obs, reward, term, trunc, info = env.step(res.action)
            no = agent.observe(obs, info["scan"], info["goal_bearing"])
            self._emit(labeler.push({
                "obs": o.obs, "action": res.action_norm, "reward": np.float32(reward + res.risk_penalty),
                "next_obs": no.obs, "terminated": term, "truncated": trunc, "scans": o.scans, "feats": o.feats},
                no.risk_now))
            o = no
            s.env_steps += 1
            if s.env_steps % self.pull_every == 0:
                self.pull_weights()
                self.throttle(stop)
            self._drain(stop)
            self._heartbeat()
            if term or trunc:
                break
            if stop.is_set() or (max_steps is not None and s.env_steps >= max_steps):
                self._emit(labeler.flush())  # an interrupted episode: labels masked past its end
                return
        s.episodes += 1
        s.outcomes.append(info["event"])
        del s.outcomes[:-100]
