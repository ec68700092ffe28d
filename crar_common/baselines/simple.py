"""Sanity baselines. Each policy: ``reset(env)`` at episode start, ``act(obs, info) -> (v, omega)``."""

from __future__ import annotations

import numpy as np


class GoalSeekPolicy:
    """Straight to the goal: turn towards it, drive at v_max scaled by cos(bearing). Blind."""

    name = "goal"

    def reset(self, env) -> None:
        self.robot = env.cfg.robot

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        r = self.robot
        phi = info["goal_bearing"]
        omega = float(np.clip(phi / r.dt, -r.omega_max, r.omega_max))  # turn fully within one step if possible
        v = r.v_max * max(0.0, float(np.cos(phi)))
        return np.array([v, omega], dtype=np.float32)


class RandomPolicy:
    name = "random"

    def reset(self, env) -> None:
        self.space = env.action_space
        self.rng = np.random.default_rng(int(env.np_random.integers(2**31)))

    def act(self, obs, info) -> np.ndarray:
        return self.rng.uniform(self.space.low, self.space.high).astype(np.float32)


class StopPolicy:
    name = "stop"

    def reset(self, env) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return np.zeros(2, dtype=np.float32)
