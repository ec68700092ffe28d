"""The collection loop of one actor: env + acting function (with exploration and the k_eta-gated
correction) -> labelled transitions -> chunks to a replay writer; weights pulled every K steps.

Transport-agnostic: the writer (in-memory or Redis), the weight store and the status sink are
passed in. The correction's k_eta counter lives per actor (each actor decides on its own data)
and is reported in its status.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from threading import Event

import numpy as np
import torch

from crar_common.acting.core import decide_batch, initial_state, observe_batch
from crar_common.acting.observation import SensorInput
from crar_common.acting.params import ActingParams
from crar_common.agents.policy import InferencePolicy
from crar_common.env.nav_env import NavEnv
from crar_common.replay.adder import TransitionAdder
from crar_common.run_config import CRARConfig

log = logging.getLogger(__name__)
_EXPLORE_SCALES = (1.0, 0.5, 1.5, 2.0)
_SEED_SALT = 104729


def actor_explore_std(base: float, actor_id: int) -> float:
    """Per-actor exploration noise: actors cycle through 1x, 0.5x, 1.5x, 2x the base std so the
    fleet explores at several scales (Ape-X style diversity, kept mild for a 2-D action). Actor 0,
    the only one of a local run, explores at the config's std."""
    return base * _EXPLORE_SCALES[actor_id % len(_EXPLORE_SCALES)]


def train_episode_seed(seed: int, actor_id: int, episode: int, incarnation: int = 0) -> int:
    """The reset seed of training episode ``episode`` of actor ``actor_id`` (process
    ``incarnation``) in a run seeded ``seed``: one rule for both wirings, disjoint from
    evaluation's ``episode_seed``; a restarted actor (a new incarnation) draws new episodes."""
    extra = [incarnation & 0xFFFFFFFF, incarnation >> 32] if incarnation else []
    return int(np.random.SeedSequence([seed, _SEED_SALT, actor_id, episode, *extra]).generate_state(1)[0])


def timeout_for_learning(reward: float, terminated: bool, truncated: bool, info: dict,
                         overtime: str) -> tuple[float, bool]:
    """(reward, terminated) as the learner sees a step. A time-limit step carries r_overtime
    (eq. 28): "terminal" stores it as a terminal outcome (no bootstrap); "bootstrap" keeps the
    truncation (bootstrap) and leaves r_overtime out, since the state holds no time."""
    if not truncated or terminated:
        return reward, terminated
    if overtime == "terminal":
        return reward, True
    return reward - float(info.get("reward_terms", {}).get("overtime", 0.0)), False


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
    """One env, the acting core with exploration and the k_eta-gated correction, an adder, a
    writer. ``step()`` is one control step (the local wiring interleaves it with the learner);
    ``run()`` loops it (the distributed wiring)."""

    def __init__(self, cfg: CRARConfig, actor_id: int, writer, weights, status_sink: Callable[[dict], None] | None = None,
                 episode_sink: Callable[[dict], None] | None = None,
                 chunk_size: int = 32, pull_every: int = 200, explore_std: float | None = None,
                 weights_timeout_s: float = 120.0, progress: Callable[[], dict | None] | None = None,
                 max_ahead: int = 2000, pull_after_wait: bool = True):
        self.cfg, self.actor_id = cfg, actor_id
        # take the newest weights after the back-pressure wait (False: before it, the old
        # order, kept only so that bench/bench_policy_lag.py can measure the difference)
        self.pull_after_wait = pull_after_wait
        self.writer, self.weights, self.status_sink = writer, weights, status_sink
        self.episode_sink = episode_sink  # each finished episode's record (the cluster's metrics.jsonl)
        self.chunk_size, self.pull_every = chunk_size, pull_every
        self.explore_std = actor_explore_std(cfg.td3.explore_std, actor_id) if explore_std is None else explore_std
        self.weights_timeout_s = weights_timeout_s
        self.progress, self.max_ahead = progress, max_ahead
        self.throttled_s = 0.0
        # the training episodes' termination (EpisodeConfig.train_margin); validation runs the plain one
        self.env = NavEnv(cfg.train.scene, replace(cfg.env, episode=cfg.env.episode.for_training()))
        if cfg.train.density_ramp_episodes and (self.env.worlds is None or self.env.worlds.family.size):
            self.env.close()
            raise ValueError(f"train.density_ramp_episodes: a density curriculum needs drawn training worlds "
                             f"(scene 'generated'), not {cfg.train.scene!r}")
        self.policy = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
        self.params = ActingParams.from_policy(cfg, self.policy, rho_max=self.env.rho_max)
        self.state = initial_state(self.params)
        self.adder = TransitionAdder(cfg.predictor.n_horizons, chunk_size)
        self.incarnation = int(getattr(writer, "incarnation", 0))  # the writer's process identity
        inc = [self.incarnation & 0xFFFFFFFF, self.incarnation >> 32] if self.incarnation else []
        self.rng = np.random.default_rng([cfg.train.seed, _SEED_SALT, actor_id, *inc])
        self.weights_version = 0
        self.warmup = True
        self.recent_returns: deque[float] = deque(maxlen=20)  # for the status (dashboard)
        self.stats = ActorStats()
        self._o = None  # the current observation; None between episodes
        self._episode_acc: dict = {}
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
        self.params = ActingParams.from_policy(self.cfg, self.policy, blob.meta.get("trusted", [False] * 3),
                                               blob.version, self.env.rho_max)
        self.warmup = bool(blob.meta.get("warmup", False))
        self.weights_version = blob.version
        return True

    @property
    def k_eta(self) -> int:
        return self.state.k_eta

    def correction_on(self) -> bool:
        return self.state.corrector(self.params).active()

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
        ``max_ahead`` transitions ahead of what the learner's update-to-data ratio has consumed.
        Fails closed: when the learner's status cannot be read, is missing or lacks a
        field, or is stale, the actor waits (heartbeating) instead of collecting at full speed;
        only a learner still filling its replay (under learning_starts) lets it run freely."""
        if self.progress is None:
            return
        t0, last_log = time.monotonic(), -1e9
        while not stop.is_set():
            try:
                p = self.progress()
            except Exception as e:  # Redis away: what the learner can take is unknown, so wait
                p, why = None, f"status unreadable ({e})"
            else:
                why = "no learner status" if not p else ""
            if p and all(k in p for k in ("replay_size", "received", "updates", "time")):
                if p["replay_size"] < self.cfg.train.learning_starts:
                    break
                stale = time.time() - p["time"] > 5.0  # a stalled learner: wait for it
                ahead = p["received"] - (self.cfg.train.learning_starts + p["updates"] / self.cfg.train.utd)
                if not stale and ahead <= self.max_ahead:
                    break
                why = "learner stalled" if stale else f"{ahead:.0f} transitions ahead of the learner"
            elif p:
                why = "learner status lacks fields"
            now = time.monotonic()
            ordinary = why.endswith("ahead of the learner")  # plain back-pressure: quiet for 30 s
            if now - last_log > 30.0 and (not ordinary or now - t0 > 30.0):
                last_log = now
                log.warning("actor %d waiting (%.0f s so far): %s", self.actor_id, now - t0, why)
            self._heartbeat()
            stop.wait(0.05)
        self.throttled_s += time.monotonic() - t0

    # ------------------------------------------------------------------ sending
    def _send(self, chunks: list[dict]) -> None:
        for batch in chunks:
            self.writer.add_batch(batch, weights_version=self.weights_version)
            self.stats.produced += len(batch["reward"])
        if chunks:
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
        return {"actor_id": self.actor_id, "time": time.time(), "env_steps": self.stats.env_steps,
                "episodes": self.stats.episodes, "success_rate": self.stats.success_rate(), "k_eta": self.k_eta,
                "correction_on": self.correction_on(), "weights_version": self.weights_version,
                "pending_rows": self.writer.pending_rows, "sent": getattr(self.writer, "sent", 0),
                "produced": self.stats.produced, "explore_std": self.explore_std,
                "throttled_s": round(self.throttled_s, 1),
                "mean_return": (sum(self.recent_returns) / len(self.recent_returns)) if self.recent_returns else None}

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
        try:
            while not stop.is_set():
                if max_episodes is not None and self.stats.episodes >= max_episodes:
                    break
                if max_steps is not None and self.stats.env_steps >= max_steps:
                    break
                record = self.step(stop)
                if record is not None and self.episode_sink is not None:
                    try:
                        self.episode_sink({**record, "actor_id": self.actor_id, "time": time.time()})
                    except Exception as e:  # metrics only: never stop collecting for them
                        log.warning("actor %d: episode record not sent: %s", self.actor_id, e)
        finally:
            self.end_episode()  # an interrupted episode: labels masked past its end
            self._drain(None, deadline=time.monotonic() + 10.0)  # SIGTERM / end: flush what we hold
            self._heartbeat(force=True)
            self.env.close()
        log.info("actor %d done: %d steps, %d episodes, %d transitions produced", self.actor_id,
                 self.stats.env_steps, self.stats.episodes, self.stats.produced)
        return self.stats

    def _begin_episode(self) -> None:
        cap = self.cfg.train.density_max(self.stats.episodes)  # the density curriculum, if any
        obs, info = self.env.reset(seed=train_episode_seed(self.cfg.train.seed, self.actor_id, self.stats.episodes,
                                                           self.incarnation),
                                   options=None if cap is None else {"density_max": cap})
        self.state = self.state.new_episode()
        (self._o,), (self.state,) = observe_batch(self.params, [self.state], [SensorInput.from_info(info)])
        self._episode_acc = {"return": 0.0, "steps": 0, "corrected": 0, "gap_v": [], "gap_w": [], "agreed": [],
                             "min_range": [], "warmup_activations": 0}

    def step(self, stop: Event | None = None) -> dict | None:
        """One control step: act (uniform actions during warm-up, else policy + noise, then the
        gated correction), step the env, hand the labelled transitions to the writer. Returns the
        episode's record when this step ended it, else None."""
        if self.stats.env_steps % self.pull_every == 0:
            if self.pull_after_wait:
                self.throttle(stop or Event())  # wait first, then take the newest weights
                self.pull_weights()
            else:
                self.pull_weights()
                self.throttle(stop or Event())
        if self._o is None:
            self._begin_episode()
        a_n = self.rng.uniform(-1.0, 1.0, 2).astype(np.float32) if self.warmup else None
        (res,), states = decide_batch(self.params, [self.state], [self._o], explore_std=self.explore_std,
                                      rng=self.rng, a_n=[a_n])
        _, reward, term, trunc, info = self.env.step(res.action)
        reward += res.risk_penalty  # eq. (28)'s risk term comes from the acting core
        (no,), (self.state,) = observe_batch(self.params, states, [SensorInput.from_info(info)])
        learn_reward, learn_term = timeout_for_learning(reward, term, trunc, info, self.cfg.env.reward.overtime)
        self._send(self.adder.add(self._o, res, learn_reward, no, learn_term, trunc))
        o, self._o = self._o, no
        acc, s = self._episode_acc, self.stats
        acc["return"] += reward
        acc["steps"] += 1
        if res.corrected:
            acc["corrected"] += 1
        if res.corrected and self.warmup:  # reported, not counted (RiskCorrector.decide's count)
            acc["warmup_activations"] += 1
        elif res.corrected:  # eq. (14)'s test on every counted activation: |v* - v|, |omega* - omega|
            g = res.gate
            acc["gap_v"].append(round(abs(g.v_star - g.v_policy), 4))
            acc["gap_w"].append(round(abs(g.omega_star - g.omega_policy), 4))
            acc["agreed"].append(int(g.agreed))
            acc["min_range"].append(round(float(o.scan.min()), 3))
        s.env_steps += 1
        self._drain(stop)
        self._heartbeat()
        if not (term or trunc):
            return None
        self._o = None
        s.episodes += 1
        self.recent_returns.append(acc["return"])
        s.outcomes.append(info["event"])
        del s.outcomes[:-100]
        return {"episode": s.episodes, "return": acc["return"], "steps": acc["steps"], "outcome": info["event"],
                "corrected_steps": acc["corrected"], "k_eta": self.k_eta, "correction_on": self.correction_on(),
                "correction_gap_v": float(np.mean(acc["gap_v"])) if acc["gap_v"] else None,
                "correction_gap_omega": float(np.mean(acc["gap_w"])) if acc["gap_w"] else None,
                # one entry per activation, in order (for calibrating eq. 14 from metrics.jsonl)
                "activations": {"agreed": acc["agreed"], "gap_v": acc["gap_v"], "gap_omega": acc["gap_w"],
                                "min_range": acc["min_range"]},
                "warmup_activations": acc["warmup_activations"],
                "env_steps": s.env_steps}

    def end_episode(self) -> None:
        """Abandon the current episode (stop, shutdown): send its transitions, labels masked past
        the last step; the next step starts a new episode with the same seed index."""
        self._send(self.adder.flush())
        self._o = None

    # ------------------------------------------------------------------ state (local checkpoints)
    def state_dict(self) -> dict:
        s = self.stats
        return {"actor_id": self.actor_id, "rng": self.rng.bit_generator.state, "corrector": self.state.corrector_state(),
                "env_steps": s.env_steps, "episodes": s.episodes, "produced": s.produced, "outcomes": list(s.outcomes),
                "weights_version": self.weights_version, "warmup": self.warmup,
                "writer_seq": int(getattr(self.writer, "seq", 0))}

    def load_state_dict(self, st: dict) -> None:
        self.rng.bit_generator.state = st["rng"]
        c = st["corrector"]
        self.state = replace(self.state, k_eta=int(c["k_eta"]), switched_off=bool(c["switched_off"]),
                             n_activations=int(c.get("n_activations", 0)), correction=bool(c["enabled"]))
        self.stats = ActorStats(int(st["env_steps"]), int(st["episodes"]), int(st["produced"]), list(st["outcomes"]))
        self.warmup = bool(st["warmup"])
        if hasattr(self.writer, "seq"):
            self.writer.seq = int(st["writer_seq"])
