"""Gymnasium environment: a differential-drive robot with a 180-beam LiDAR in a scene.

Observation (eq. 20-26): float32[35], built by ``crar_common.acting.observation`` from the robot's
raw sensor data (``NavEnv.sensor()``), risk' = 0 (the acting core fills it).
Action: float32[2] = (v in [0, v_max] m/s, omega in [-omega_max, omega_max] rad/s); clipped.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from crar_common import geometry
from crar_common.acting.observation import (
    OMEGA,
    PHI,
    SensorInput,
    build_observation,
    clip_scan,
    goal_polar,
    lidar_sectors,
    obs_dim,
    robot_features,
    slot,
)
from crar_common.config import EnvConfig
from crar_common.env.reward import RewardInputs, compute_reward
from crar_common.env.world import World
from crar_common.scenes import EpisodeSpec, Scene, load_scene, sample_episode
from crar_common.scenes.families import WorldSource, is_family

# the observation's layout and builder live in crar_common.acting.observation (one place)
__all__ = ["NavEnv", "goal_polar", "lidar_sectors", "robot_features"]


class NavEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scene: str | Scene = "train", config: EnvConfig | None = None, render_mode: str | None = None):
        self.cfg = config or EnvConfig()
        # a family name (``generated``, ``validation``, ``unseen``, ``longhall``): a world per episode
        self.worlds = WorldSource(scene) if is_family(scene) else None
        if self.worlds is not None:
            self.scene = self.worlds.first()
        else:
            self.scene = load_scene(scene) if isinstance(scene, str) else scene
        r = self.cfg.robot
        n_obs = obs_dim(r)
        low = np.zeros(n_obs, dtype=np.float32)
        low[slot(PHI, r)] = low[slot(OMEGA, r)] = -1.0
        self.observation_space = gym.spaces.Box(low=low, high=np.ones(n_obs, dtype=np.float32), dtype=np.float32)
        self.action_space = gym.spaces.Box(low=np.array([0.0, -r.omega_max], dtype=np.float32),
                                           high=np.array([r.v_max, r.omega_max], dtype=np.float32), dtype=np.float32)
        self.world = World(self.scene, r)
        self.render_mode = render_mode
        if self.worlds is not None and self.cfg.rho_max <= 0:
            raise ValueError(f"scene family {scene!r}: its worlds differ in size, so the config must fix "
                             "env.rho_max (the goal distance's scale, eq. 22)")
        self.rho_max = self.cfg.rho_max if self.cfg.rho_max > 0 else self.scene.diagonal
        self._limits()

    def _limits(self) -> None:
        limit = self.cfg.episode.time_limit_s or self.scene.time_limit_s
        self.max_steps = int(round(limit / self.cfg.robot.dt))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if self.worlds is not None:  # the episode's world: from the reset seed, or world `index`
            # (options "density_max": a drawn world's cap on the blocked floor share, a curriculum)
            scene = self.worlds.scene(seed if seed is not None else int(self.np_random.integers(2**62)),
                                      options.get("index"), options.get("density_max"))
            if scene is not self.scene:
                self.scene = scene
                self.world.load(scene)
                self._limits()
        spec = options.get("episode")
        self.episode: EpisodeSpec = spec or sample_episode(self.scene, self.np_random, self.cfg.robot.radius)
        self.world.reset(self.episode)
        self.x, self.y, self.yaw = self.episode.start
        self.goal = self.episode.goal
        self.v = self.omega = 0.0
        self.steps = 0
        self._past: tuple[np.ndarray, ...] = ()  # clipped scans before t, for RobotConfig.past_frames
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
        if r.past_frames:
            self._past = (*self._past, clip_scan(self.scan, r))[-2:]
        self.scan = self.world.scan(self.x, self.y, self.yaw, self.np_random)
        self.rho, self.phi = goal_polar(self.x, self.y, self.yaw, self.goal)
        self.min_range = float(self.scan.min())
        self.clearance, self.nearest = self.world.clearance(self.x, self.y)

        collided = self.clearance <= ep.collision_clearance
        arrived = (not collided) and self.rho <= ep.goal_radius
        terminated = collided or arrived
        truncated = (not terminated) and self.steps >= self.max_steps
        rw = self.cfg.reward
        threat = (self.world.path_threat(self.x, self.y, v * math.cos(self.yaw), v * math.sin(self.yaw),
                                         rw.path_horizon_s, rw.path_margin) if rw.k_path > 0.0 else 0.0)
        reward, terms = compute_reward(
            RewardInputs(d_goal=self.rho, d_goal_prev=prev_rho, theta=self.phi, theta_prev=prev_phi,
                         d_obst=self.min_range, d_obst_prev=prev_min, v=v, omega=omega,
                         collided=collided, arrived=arrived, timed_out=truncated, path_threat=threat),
            self.cfg.reward, r)
        event = "collision" if collided else "success" if arrived else "timeout" if truncated else None
        return self._obs(), reward, terminated, truncated, self._info(event, terms)

    def close(self):
        self.world.close()

    # ------------------------------------------------------------------ helpers
    def sensor(self) -> SensorInput:
        """What the robot's sensors and odometry report now (the acting core's input)."""
        return SensorInput(self.scan, self.rho, self.phi, self.v, self.omega)

    def _obs(self) -> np.ndarray:
        return build_observation(self.sensor(), self.cfg.robot, self.rho_max, self._past)  # eq. (20)-(26), risk' = 0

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
