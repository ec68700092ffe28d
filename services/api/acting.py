"""``/act``: per-robot acting state and the batched step that answers many robots at once.

Each robot (``robot_id``) has a ``RobotState`` of the acting core (``crar_common.acting``): its
3-scan stack, previous action, risk streak and corrector counters. A batch of calls is one
``act_batch`` over those states - the same function, kernels and observation builder that
actors and ``crar eval`` run - so a robot gets over REST exactly what evaluation computes; the
policy computes each robot's row as it is computed alone (``NumpyPolicy``), so the answer
does not depend on which calls were stepped together.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np

from crar_common.acting.core import RobotState, act_batch, initial_state
from crar_common.acting.observation import SensorInput
from services.api.model import ModelHolder, ServedModel

log = logging.getLogger("crar.api.acting")
MAX_ITEMS_PER_TICK = 256  # robots stepped per event-loop callback (bounds the loop's pause)


class ModelNotReady(RuntimeError):
    """No model loaded yet (a directory without a valid checkpoint, in follow mode)."""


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
    coverage: float = 1.0  # share of the circle the robot's LiDAR saw (laser_scan)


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
    coverage: float = 1.0

    def as_dict(self) -> dict:
        return {"robot_id": self.robot_id, "v": self.v, "omega": self.omega,
                "predicted_risk": self.predicted, "risk_now": self.risk_now, "corrected": self.corrected,
                "correction_requested": self.correct, "scan_coverage": self.coverage, "model_id": self.model_id,
                "model_version": self.model_version}


@dataclass(slots=True)
class RobotEntry:
    state: RobotState
    config_hash: str
    last_seen: float


class RobotRegistry:
    """robot_id -> RobotEntry, least recently seen first; expired after ``ttl_s`` idle seconds,
    and the oldest dropped beyond ``max_robots``."""

    def __init__(self, ttl_s: float, max_robots: int) -> None:
        self.ttl_s, self.max_robots = ttl_s, max_robots
        self._robots: OrderedDict[str, RobotEntry] = OrderedDict()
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

    def get(self, robot_id: str, model: ServedModel, now: float) -> RobotEntry:
        st = self._robots.get(robot_id)
        if st is None or st.config_hash != model.config_hash:
            # a new robot, or a model with another config: a fresh state (empty stack)
            st = RobotEntry(initial_state(model.params), model.config_hash, now)
            self._robots[robot_id] = st
            if len(self._robots) > self.max_robots:
                self._robots.popitem(last=False)
                self.evicted += 1
        st.last_seen = now
        self._robots.move_to_end(robot_id)
        return st

    def drop(self, robot_id: str) -> bool:
        return self._robots.pop(robot_id, None) is not None


def step_batch(model: ServedModel, items: list[StepInput], registry: RobotRegistry,
               now: float) -> list[StepResult]:
    """One control step for robots that are all distinct: one ``act_batch`` of the acting core."""
    params = model.params
    entries = [registry.get(it.robot_id, model, now) for it in items]
    states = []
    for e, it in zip(entries, items, strict=True):
        st = e.state
        if it.reset:  # a new episode: empty stack, and the deploy-time correction re-armed (eq. 13)
            st = st.new_episode(rearm=True)
        if it.prev_scans is not None:  # the robot sent t-2, t-1 itself: they replace the stack
            st = st.with_scans(it.prev_scans, params)
        states.append(st)
    inputs = [SensorInput(it.scan, it.rho, it.phi, it.v, it.omega) for it in items]
    observed, results, states = act_batch(params, states, inputs, correct=[it.correct for it in items])
    out = []
    for e, st, o, res, it in zip(entries, states, observed, results, items, strict=True):
        e.state = st
        out.append(StepResult(it.robot_id, float(res.action[0]), float(res.action[1]),
                              o.predicted.tolist(), float(o.risk_now), bool(res.corrected),
                              it.correct, model.model_id, model.version, it.coverage))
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
        return await self.enqueue(items)

    def enqueue(self, items: list[StepInput]) -> asyncio.Future:
        """The future of the steps' results, stepped with whatever else is pending at the end of
        this event-loop turn (on the loop's thread)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._pending.append((items, fut))
        if not self._scheduled:
            self._scheduled = True
            loop.call_soon(self._flush)
        return fut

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
