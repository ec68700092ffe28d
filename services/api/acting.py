"""``/act``: per-robot acting state and the batched step that answers many robots at once.

Each robot (``robot_id``) has its own ``CRARAgent`` - the one acting function, used verbatim for
sensing (real risk eq. 5-7, risk' eq. 25), the 3-scan stack, the previous action and the gated
Risk Correction (Algorithm 1). Only the two networks are taken out of it and run batched over
every robot in the batch: the risk predictor (``BatchRiskPredictor``) before
``agent.observe`` (which receives the precomputed prediction through ``_PredictionSlot``), and
the policy (``NumpyPolicy``) before ``agent.act(..., a_n=...)``.

Observation for a robot that sends a raw scan (``crar_common.env.nav_env`` layout, float32[35]):
    [0:30] lidar_sectors(clip(scan, l_min, l_max), n_alpha, l_max) / l_max
    [30]   min(1, rho / rho_max)     rho_max: the config's EnvConfig.rho_max, the TRAINING
                                     hall's diagonal (eq. 22), never the robot's building
    [31]   phi / pi                  goal bearing wrapped to [-pi, pi), + = counter-clockwise
    [32]   clip(v / v_max, 0, 1)     the robot's current velocity
    [33]   clip(omega / omega_max, -1, 1)
    [34]   risk', filled by agent.observe
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np

from crar_common.agent import CRARAgent
from crar_common.env.nav_env import OBS_DIM, lidar_sectors, robot_features
from services.api.model import ModelHolder, ServedModel

log = logging.getLogger("crar.api.acting")
MAX_ITEMS_PER_TICK = 256  # robots stepped per event-loop callback (bounds the loop's pause)


class ModelNotReady(RuntimeError):
    """No model loaded yet (a directory without a valid checkpoint, in follow mode)."""


def wrap_angle(a: float) -> float:
    """Radians to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(slots=True)
class StepInput:
    robot_id: str
    scan: np.ndarray  # float32[180], metres at t (validated finite, >= 0; clipped here)
    prev_scans: np.ndarray | None  # float32[2, 180] t-2, t-1 when the robot sends all three
    rho: float  # m, distance to the goal
    phi: float  # rad, goal bearing, + = counter-clockwise
    v: float  # m/s, current velocity
    omega: float  # rad/s
    correct: bool  # deploy-time Risk Correction for this step
    reset: bool  # start of a new episode: empty stack, zero previous action


@dataclass(slots=True)
class StepResult:
    robot_id: str
    v: float
    omega: float
    predicted: list[float]  # risk' at t+1..t+3
    risk_now: float  # normalised real risk at t
    corrected: bool
    correct: bool
    model_id: str
    model_version: int

    def as_dict(self) -> dict:
        return {"robot_id": self.robot_id, "v": self.v, "omega": self.omega,
                "predicted_risk": self.predicted, "risk_now": self.risk_now, "corrected": self.corrected,
                "correction_requested": self.correct, "model_id": self.model_id,
                "model_version": self.model_version}


class _PredictionSlot:
    """The agent's ``policy`` as far as ``CRARAgent.observe`` sees it: it hands back the
    prediction the batch computed for this robot's stack just before the call, or (a batch of
    one) runs the predictor on the stack and features observe passes."""

    __slots__ = ("predictor", "value", "compute")

    def __init__(self, has_predictor: bool) -> None:
        self.predictor = True if has_predictor else None  # CRARAgent tests `is not None`
        self.value: np.ndarray | None = None
        self.compute = None  # BatchRiskPredictor for a batch of one

    def predict_risk(self, scans: np.ndarray, feats: np.ndarray) -> np.ndarray:
        if self.compute is not None:
            pred, self.compute = self.compute, None
            return pred.batch(scans[None], feats[None])[0]
        value, self.value = self.value, None
        if value is None:
            raise RuntimeError("prediction slot read twice or never filled")
        return value

    def act_norm(self, obs, explore_std=0.0, rng=None):
        raise RuntimeError("/act computes actions in batches; pass a_n to CRARAgent.act")


@dataclass(slots=True)
class RobotState:
    agent: CRARAgent
    slot: _PredictionSlot
    config_hash: str
    model_id: str
    last_seen: float


class RobotRegistry:
    """robot_id -> RobotState, least recently seen first; expired after ``ttl_s`` idle seconds,
    and the oldest dropped beyond ``max_robots``."""

    def __init__(self, ttl_s: float, max_robots: int) -> None:
        self.ttl_s, self.max_robots = ttl_s, max_robots
        self._robots: OrderedDict[str, RobotState] = OrderedDict()
        self.expired = 0
        self.evicted = 0

    def __len__(self) -> int:
        return len(self._robots)

    def sweep(self, now: float) -> None:
        cutoff = now - self.ttl_s
        robots = self._robots
        while robots:
            rid, st = next(iter(robots.items()))
            if st.last_seen >= cutoff:
                break
            del robots[rid]
            self.expired += 1

    def get(self, robot_id: str, model: ServedModel, now: float) -> RobotState:
        st = self._robots.get(robot_id)
        if st is None or st.config_hash != model.config_hash:
            # a new robot, or a model with another config: a fresh agent (empty stack)
            slot = _PredictionSlot(model.predictor is not None)
            agent = CRARAgent(model.cfg, slot)
            agent.set_trusted(model.trusted)
            st = RobotState(agent, slot, model.config_hash, model.model_id, now)
            self._robots[robot_id] = st
            if len(self._robots) > self.max_robots:
                self._robots.popitem(last=False)
                self.evicted += 1
        elif st.model_id != model.model_id:  # new weights: the curriculum's trust may differ
            st.agent.set_trusted(model.trusted)
            st.model_id = model.model_id
        st.last_seen = now
        self._robots.move_to_end(robot_id)
        return st

    def drop(self, robot_id: str) -> bool:
        return self._robots.pop(robot_id, None) is not None


def _next_stack(agent: CRARAgent, scan: np.ndarray) -> np.ndarray:
    """The float32[3, 180] stack ``agent.observe(scan)`` is about to build (same rule: the first
    frame of an episode is repeated to fill t-2, t-1)."""
    tmp = deque(agent._scans, maxlen=3)  # noqa: SLF001 - the agent's documented 3-scan stack
    if not tmp:
        tmp.extend([scan, scan])
    tmp.append(scan)
    return np.stack(tmp)


def build_observations(model: ServedModel, items: list[StepInput]) -> tuple[np.ndarray, np.ndarray]:
    """(obs float32[B, 35] with risk' = 0, clipped scans float32[B, 180]) for a batch."""
    r = model.cfg.env.robot
    n = len(items)
    if n > 1:
        scans = np.stack([it.scan for it in items])
        np.maximum(scans, r.l_min, out=scans)
    else:
        scans = np.maximum(items[0].scan, r.l_min)[None]
    np.minimum(scans, r.l_max, out=scans)  # = np.clip(scan, l_min, l_max), without its wrapper cost
    obs = np.zeros((n, OBS_DIM), np.float32)
    obs[:, :30] = lidar_sectors(scans, r.n_alpha, r.l_max).reshape(n, -1) / r.l_max  # eq. (3), (22)
    for i, it in enumerate(items):
        o = obs[i]
        o[30] = min(1.0, it.rho / model.rho_max)  # eq. (22)
        o[31] = it.phi / math.pi  # eq. (23)
        o[32] = min(max(it.v / r.v_max, 0.0), 1.0)  # eq. (24)
        o[33] = min(max(it.omega / r.omega_max, -1.0), 1.0)
    return obs, scans


def step_batch(model: ServedModel, items: list[StepInput], registry: RobotRegistry,
               now: float) -> list[StepResult]:
    """One control step for robots that are all distinct. Predictor and policy run once over
    the batch; everything else is each robot's CRARAgent."""
    r = model.cfg.env.robot
    obs, scans = build_observations(model, items)
    states = [registry.get(it.robot_id, model, now) for it in items]
    for st, it in zip(states, items, strict=True):
        if it.reset:  # a new episode: empty stack, and the deploy-time correction re-armed (eq. 13)
            st.agent.reset()
            c = st.agent.corrector
            c.load_state_dict({"k_eta": 0, "switched_off": False, "n_activations": c.n_activations,
                               "enabled": c.enabled})
        if it.prev_scans is not None:  # the robot sent t-2, t-1 itself: they replace the stack
            st.agent._scans.clear()  # noqa: SLF001
            st.agent._scans.extend(np.clip(it.prev_scans, r.l_min, r.l_max))  # noqa: SLF001
    idx = [i for i, st in enumerate(states) if st.agent.use_predictor]
    if len(idx) == 1:
        states[idx[0]].slot.compute = model.predictor
    elif idx:
        stacks = np.stack([_next_stack(states[i].agent, scans[i]) for i in idx])
        feats = np.stack([robot_features(obs[i], scans[i], r.l_max) for i in idx])
        pred = model.predictor.batch(stacks, feats)
        for k, i in enumerate(idx):
            states[i].slot.value = pred[k]
    observed = [st.agent.observe(obs[i], scans[i], items[i].phi) for i, st in enumerate(states)]
    a_n = model.policy(np.stack([o.obs for o in observed]) if len(observed) > 1 else observed[0].obs[None])
    out = []
    for i, (st, o, it) in enumerate(zip(states, observed, items, strict=True)):
        res = st.agent.act(o, correct=it.correct, a_n=a_n[i])
        out.append(StepResult(it.robot_id, float(res.action[0]), float(res.action[1]),
                              o.predicted.tolist(), float(o.risk_now), bool(res.corrected),
                              it.correct, model.model_id, model.version))
    return out


class Batcher:
    """Collects the ``/act`` and ``/act/batch`` calls that are ready in the same event-loop turn
    and steps them together (no added wait: under load, calls pile up while a batch runs).

    A robot that appears twice among the pending calls is stepped twice, in arrival order, in
    successive sub-batches. Runs on the event loop thread, so a model swap (also on that thread)
    never lands inside a batch.
    """

    def __init__(self, holder: ModelHolder, registry: RobotRegistry, on_batch=None) -> None:
        self.holder, self.registry = holder, registry
        self._pending: deque[tuple[list[StepInput], asyncio.Future]] = deque()
        self._scheduled = False
        self._on_batch = on_batch

    async def submit(self, items: list[StepInput]) -> list[StepResult]:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._pending.append((items, fut))
        if not self._scheduled:
            self._scheduled = True
            loop.call_soon(self._flush)
        return await fut

    def _take(self) -> list[tuple[list[StepInput], asyncio.Future]]:
        taken, n = [], 0
        while self._pending and (not taken or n + len(self._pending[0][0]) <= MAX_ITEMS_PER_TICK):
            req = self._pending.popleft()
            taken.append(req)
            n += len(req[0])
        return taken

    def _flush(self) -> None:
        taken = self._take()
        if self._pending:  # the rest in a later turn, so other requests are served meanwhile
            asyncio.get_running_loop().call_soon(self._flush)
        else:
            self._scheduled = False
        model = self.holder.current
        if model is None:
            for _, fut in taken:
                if not fut.done():
                    fut.set_exception(ModelNotReady("no model loaded yet"))
            return
        now = time.monotonic()
        self.registry.sweep(now)
        # the k-th pending step of a robot goes into sub-batch k
        rounds: list[list[tuple[int, int]]] = []
        seen: dict[str, int] = {}
        for q, (items, _) in enumerate(taken):
            for j, it in enumerate(items):
                k = seen.get(it.robot_id, 0)
                seen[it.robot_id] = k + 1
                if k == len(rounds):
                    rounds.append([])
                rounds[k].append((q, j))
        results: list[list[StepResult | None]] = [[None] * len(items) for items, _ in taken]
        failed: dict[int, BaseException] = {}
        for rnd in rounds:
            rnd = [(q, j) for q, j in rnd if q not in failed]
            if not rnd:
                continue
            try:
                res = step_batch(model, [taken[q][0][j] for q, j in rnd], self.registry, now)
            except Exception as e:  # a bug, not bad input (that is rejected before): 500
                log.exception("batched step failed")
                for q, _ in rnd:
                    failed[q] = e
                continue
            for (q, j), r in zip(rnd, res, strict=True):
                results[q][j] = r
            if self._on_batch is not None:
                self._on_batch(res)
        for q, (_, fut) in enumerate(taken):
            if fut.done():  # the client went away
                continue
            if q in failed:
                fut.set_exception(failed[q])
            else:
                fut.set_result(results[q])
