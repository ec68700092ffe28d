"""The Python API for robot developers: a trained policy on raw sensor data, no simulator.

    from crar_common.navigator import Navigator

    nav = Navigator.load("models/crar")           # a shipped model, a checkpoint or a run dir
    cmd = nav.act(scan, goal_distance=4.2, goal_angle=0.3, v=0.5, omega=0.0)
    robot.drive(cmd.v, cmd.omega)                 # m/s, rad/s

``scan`` is the policy's LiDAR convention: ``n_beams`` (180) ranges in metres, beam k at
+k * 360 / n_beams degrees counter-clockwise from straight ahead; values are clipped to
[l_min, l_max]. Or pass a ``crar_common.acting.laser.LaserScan`` (any beam count, field of view,
first angle, inf and NaN, mounting yaw): it is resampled to that convention first, and
``Command.scan_coverage`` says how much of the circle the sensor saw. The goal is given in the robot's frame: distance in metres and bearing in
radians (+ = counter-clockwise). ``v``, ``omega`` are the robot's current velocities.

A navigator keeps each robot's state (its 3-scan stack, previous action, risk streak and the
correction's counters) under a ``robot`` name, so one object can drive a fleet;
``act_many`` steps several robots in one batched call. It runs the acting core that training,
``crar eval`` and ``/act`` run, so it gives the same numbers. It imports neither pybullet nor
gymnasium.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crar_common.acting.core import RobotState, act_batch, initial_state
from crar_common.acting.laser import LaserScan, resample
from crar_common.acting.observation import SensorInput
from crar_common.acting.params import ActingParams
from crar_common.models import load_model


@dataclass(frozen=True)
class Command:
    v: float  # m/s to execute
    omega: float  # rad/s to execute
    predicted_risk: tuple[float, float, float]  # normalised risk' at t+1..t+3 (zeros without predictor)
    risk_now: float  # normalised real risk of this scan (eq. 5-7)
    corrected: bool  # the Risk Correction module replaced the policy's action
    scan_coverage: float = 1.0  # share of the circle a LaserScan covered (1 for a native scan)


class Navigator:
    def __init__(self, params: ActingParams, correct: bool = False):
        """``correct``: apply CRAR's Risk Correction at deploy time (Algorithm 1) by default."""
        self.params = params
        self.correct = bool(correct)
        self._robots: dict[str, RobotState] = {}

    @classmethod
    def load(cls, path: str | Path, correct: bool = False) -> Navigator:
        return cls(load_model(path).params, correct)

    @property
    def n_beams(self) -> int:
        return self.params.cfg.env.robot.n_beams

    def reset(self, robot: str = "robot") -> None:
        """A new goal or episode: empty scan stack, zero previous action, correction re-armed."""
        st = self._robots.get(robot)
        if st is not None:
            self._robots[robot] = st.new_episode(rearm=True)

    def act(self, scan, goal_distance: float, goal_angle: float, v: float = 0.0, omega: float = 0.0,
            robot: str = "robot", correct: bool | None = None) -> Command:
        """One control step of one robot (see the module doc for units and conventions)."""
        return self.act_many({robot: (scan, goal_distance, goal_angle, v, omega)}, correct)[robot]

    def act_many(self, inputs: dict[str, tuple], correct: bool | None = None) -> dict[str, Command]:
        """One step of several robots: name -> (scan, goal_distance, goal_angle, v, omega)."""
        names = list(inputs)
        sensors, coverage = [], {}
        r = self.params.cfg.env.robot
        for name in names:
            scan, rho, phi, v, omega = inputs[name]
            if isinstance(scan, LaserScan):
                scan, coverage[name] = resample(scan, r.n_beams, r.l_min, r.l_max)
            arr = np.asarray(scan, np.float32)
            if arr.shape != (self.n_beams,):
                raise ValueError(f"robot {name!r}: scan must have {self.n_beams} ranges, got shape {arr.shape}")
            vals = np.array([rho, phi, v, omega], np.float64)
            if not (np.isfinite(arr).all() and np.isfinite(vals).all()):
                raise ValueError(f"robot {name!r}: scan, goal and velocity must be finite")
            sensors.append(SensorInput(arr, float(rho), float(phi), float(v), float(omega)))
        states = [self._robots.get(n) or initial_state(self.params) for n in names]
        flag = self.correct if correct is None else bool(correct)
        observed, results, states = act_batch(self.params, states, sensors, correct=flag)
        out = {}
        for name, st, o, res in zip(names, states, observed, results, strict=True):
            self._robots[name] = st
            out[name] = Command(float(res.action[0]), float(res.action[1]),
                                tuple(float(x) for x in o.predicted), float(o.risk_now), bool(res.corrected),
                                coverage.get(name, 1.0))
        return out
