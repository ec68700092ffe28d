"""Reward of eq. (27)-(34) as a pure function of one step's quantities."""

from __future__ import annotations

import math
from dataclasses import dataclass

from crar_common.config import RewardConfig, RobotConfig
from crar_common.risk.gate import risk_penalty


@dataclass(frozen=True)
class RewardInputs:
    d_goal: float  # d_t: distance robot-target now, m
    d_goal_prev: float  # d_t^{t-1}
    theta: float  # theta_t: angle between heading and target now, rad in [-pi, pi]
    theta_prev: float  # theta_t^{t-1}
    d_obst: float  # d_o: nearest obstacle distance now (minimum LiDAR range), m
    d_obst_prev: float  # d_o^{t-1}
    v: float  # applied linear velocity, m/s
    omega: float  # applied angular velocity, rad/s
    collided: bool = False
    arrived: bool = False
    timed_out: bool = False
    # risk term of eq. (28): steps in a row with risk^{t+sigma} >= [k_risk], and that sigma.
    # None until a risk module exists: the term is then inert.
    risk_over_steps: int | None = None
    risk_sigma: int = 0
    # how soon a pedestrian on its course would touch the robot (World.path_threat): 1 now, 0 not
    # within RewardConfig.path_horizon_s; used only when RewardConfig.k_path > 0
    path_threat: float = 0.0


def risk_term(over_steps: int, sigma: int, cfg: RewardConfig) -> float:
    """eq. (28): -e^{-sigma} r_risk once risk^{t+sigma} >= [k_risk] held for t_cons steps in a row
    (the acting core computes it with ``crar_common.risk.gate.risk_penalty``)."""
    return risk_penalty(over_steps, sigma, cfg.r_risk, cfg.t_cons)


def compute_reward(x: RewardInputs, cfg: RewardConfig, robot: RobotConfig) -> tuple[float, dict[str, float]]:
    """Return the total reward (eq. 27) and its terms by name."""
    terms: dict[str, float] = {}
    # r_sparse, eq. (28): terminal cases are exclusive (collision first), the risk penalty and the
    # overtime penalty may join the dense terms.
    if x.collided:
        terms["collision"] = cfg.r_collision
    elif x.arrived:
        terms["arrival"] = cfg.r_arrival
    elif x.timed_out:
        terms["overtime"] = cfg.r_overtime
    if x.risk_over_steps is not None:
        risk = risk_term(x.risk_over_steps, x.risk_sigma, cfg)
        if risk:
            terms["risk"] = risk
    # r_t, eq. (30)-(31): progress, heading improvement (on |theta|), heading deviation
    terms["goal_distance"] = cfg.k_d * (x.d_goal_prev - x.d_goal) / robot.max_d
    terms["goal_heading"] = cfg.k_a * (abs(x.theta_prev) - abs(x.theta)) / robot.max_theta
    terms["heading_penalty"] = -cfg.k_o * abs(x.theta) / math.pi
    # r_c, eq. (32): penalise closing in on an obstacle inside l_crit
    if x.d_obst <= x.d_obst_prev <= cfg.l_crit:
        terms["obstacle"] = cfg.k_b * (x.d_obst - x.d_obst_prev) / robot.max_d
    else:
        terms["obstacle"] = 0.0
    # r_v, eq. (33)-(34)
    terms["velocity"] = cfg.k_r * (x.v / robot.v_max) - cfg.k_r * abs(x.omega / robot.omega_max)
    # r_m, eq. (29): slight per-step penalty
    terms["step"] = cfg.r_m
    if cfg.k_path > 0.0:  # not in the paper: standing or driving in a pedestrian's way (RewardConfig)
        terms["pedestrian_path"] = -cfg.k_path * x.path_threat
    return float(sum(terms.values())), terms
