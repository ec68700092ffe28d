"""Gymnasium environment: a differential-drive robot with a 180-beam LiDAR in a scene.

Observation (eq. 20-26), float32[35]:
    [0:30]  LiDAR sectors, eq. (3) averaged over n_alpha = 6 beams, / l_max      in [0, 1]
    [30]    rho'   = distance to goal / rho_max (eq. 20, 22; EnvConfig.rho_max)  in [0, 1]
    [31]    phi'   = bearing of the goal / pi (eq. 21, 23; + = counter-clockwise) in [-1, 1]
    [32]    v'     = last applied v / v_max (eq. 24)                             in [0, 1]
    [33]    omega' = last applied omega / omega_max (eq. 24)                     in [-1, 1]
    [34]    risk'  (eq. 25): 0 here; the risk module (crar_common.risk) fills it in [0, 1]
Action: float32[2] = (v in [0, v_max] m/s, omega in [-omega_max, omega_max] rad/s); clipped.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from crar_common.config import EnvConfig
from crar_common.env import geometry
from crar_common.env.reward import RewardInputs, compute_reward
from crar_common.env.scene import EpisodeSpec, Scene, load_scene, sample_episode
from crar_common.env.world import World

OBS_DIM = 35
RISK_INDEX = 34


def lidar_sectors(scan: np.ndarray, n_alpha: int, l_max: float) -> np.ndarray:
    """eq. (3): mean of each run of n_alpha consecutive beams, capped at l_max. float[N_l/n_alpha]."""
    return np.minimum(l_max, scan.reshape(-1, n_alpha).mean(axis=1))


def goal_polar(x: float, y: float, yaw: float, goal: tuple[float, float]) -> tuple[float, float]:
    """(rho, phi) of eq. (20)-(21): distance and signed bearing (+ = counter-clockwise) of the goal."""
    dx, dy = goal[0] - x, goal[1] - y
    return math.hypot(dx, dy), geometry.wrap_angle(math.atan2(dy, dx) - yaw)


_BEAM_BEARINGS = {}


def robot_features(obs: np.ndarray, scan: np.ndarray, l_max: float) -> np.ndarray:
    """The six features of the predictor's robot branch (Sec. IV-A), float32[6], from an
    observation and its raw scan: v', omega', rho', phi', nearest range / l_max, bearing of the
    nearest beam / pi (+ = counter-clockwise)."""
    n = len(scan)
    if n not in _BEAM_BEARINGS:
        ang = np.arange(n) * (2.0 * math.pi / n)
        _BEAM_BEARINGS[n] = (ang + math.pi) % (2.0 * math.pi) - math.pi
    k = int(np.argmin(scan))
    return np.array([obs[32], obs[33], obs[30], obs[31], scan[k] / l_max, _BEAM_BEARINGS[n][k] / math.pi],
                    dtype=np.float32)


class NavEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scene: str | Scene = "train", config: EnvConfig | None = None, render_mode: str | None = None):
        self.cfg = config or EnvConfig()
        self.scene = load_scene(scene) if isinstance(scene, str) else scene
        r = self.cfg.robot
        low = np.zeros(OBS_DIM, dtype=np.float32)
        low[31] = low[33] = -1.0
        self.observation_space = gym.spaces.Box(low=low, high=np.ones(OBS_DIM, dtype=np.float32), dtype=np.float32)
        self.action_space = gym.spaces.Box(low=np.array([0.0, -r.omega_max], dtype=np.float32),
                                           high=np.array([r.v_max, r.omega_max], dtype=np.float32), dtype=np.float32)
        self.world = World(self.scene, r)
        limit = self.cfg.episode.time_limit_s or self.scene.time_limit_s
        self.max_steps = int(round(limit / r.dt))
        self.render_mode = render_mode
        self.rho_max = self.cfg.rho_max if self.cfg.rho_max > 0 else self.scene.diagonal

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        spec = (options or {}).get("episode")
        self.episode: EpisodeSpec = spec or sample_episode(self.scene, self.np_random, self.cfg.robot.radius)
        self.world.reset(self.episode)
        self.x, self.y, self.yaw = self.episode.start
        self.goal = self.episode.goal
        self.v = self.omega = 0.0
        self.steps = 0
        self.scan = self.world.scan(self.x, self.y, self.yaw, self.np_random)
        self.rho, self.phi = goal_polar(self.x, self.y, self.yaw, self.goal)
        self.min_range = float(self.scan.min())
        self.clearance, self.nearest = self.world.clearance(self.x, self.y)
        return self._obs(), self._info(event=None, terms={})

    def step(self, action):
        r, ep = self.cfg.robot, self.cfg.episode
        a0, a1 = (float(x) for x in np.asarray(action, dtype=np.float64).reshape(2))
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {(a0, a1)}")
        v = min(max(a0, 0.0), r.v_max)
        omega = min(max(a1, -r.omega_max), r.omega_max)
        prev_rho, prev_phi, prev_min = self.rho, self.phi, self.min_range
        # unicycle kinematics over one control step (midpoint heading)
        mid = self.yaw + 0.5 * omega * r.dt
        self.x += v * r.dt * math.cos(mid)
        self.y += v * r.dt * math.sin(mid)
        self.yaw = geometry.wrap_angle(self.yaw + omega * r.dt)
        self.v, self.omega = v, omega
        self.steps += 1
        self.world.update(self.steps * r.dt)
        self.scan = self.world.scan(self.x, self.y, self.yaw, self.np_random)
        self.rho, self.phi = goal_polar(self.x, self.y, self.yaw, self.goal)
        self.min_range = float(self.scan.min())
        self.clearance, self.nearest = self.world.clearance(self.x, self.y)

        collided = self.clearance <= ep.collision_clearance
        arrived = (not collided) and self.rho <= ep.goal_radius
        terminated = collided or arrived
        truncated = (not terminated) and self.steps >= self.max_steps
        reward, terms = compute_reward(
            RewardInputs(d_goal=self.rho, d_goal_prev=prev_rho, theta=self.phi, theta_prev=prev_phi,
                         d_obst=self.min_range, d_obst_prev=prev_min, v=v, omega=omega,
                         collided=collided, arrived=arrived, timed_out=truncated),
            self.cfg.reward, r)
        event = "collision" if collided else "success" if arrived else "timeout" if truncated else None
        return self._obs(), reward, terminated, truncated, self._info(event, terms)

    def close(self):
        self.world.close()

    # ------------------------------------------------------------------ helpers
    def _obs(self) -> np.ndarray:
        r = self.cfg.robot
        o = np.empty(OBS_DIM, dtype=np.float32)
        o[:30] = lidar_sectors(self.scan, r.n_alpha, r.l_max) / r.l_max  # eq. (3), (22)
        o[30] = min(1.0, self.rho / self.rho_max)  # eq. (22)
        o[31] = self.phi / math.pi  # eq. (23)
        o[32] = self.v / r.v_max  # eq. (24)
        o[33] = self.omega / r.omega_max
        o[34] = 0.0  # risk', eq. (25): filled by the risk module
        return o

    def robot_features(self) -> np.ndarray:
        """The predictor's six robot features for the current state (see `robot_features`)."""
        return robot_features(self._obs(), self.scan, self.cfg.robot.l_max)

    def _info(self, event, terms) -> dict[str, Any]:
        return {
            "pose": (self.x, self.y, self.yaw), "goal": self.goal, "scan": self.scan,
            "clearance": self.clearance, "nearest": self.nearest, "min_range": self.min_range,
            "goal_distance": self.rho, "goal_bearing": self.phi, "velocity": (self.v, self.omega),
            "t": self.steps * self.cfg.robot.dt, "event": event, "reward_terms": terms,
            "hit": self.nearest if event == "collision" else None,
        }
