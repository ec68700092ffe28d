"""The policy's observation, built in one place from raw sensor data (eq. 20-26).

Layout of s_t, float32[obs_dim] with obs_dim = n_sectors x (1 + past_frames) + 5 (35 for the
paper's 180-beam LiDAR averaged over n_alpha = 6 beams, past_frames = 0):
    [SECTORS]  LiDAR sectors, eq. (3): mean of n_alpha consecutive beams, / l_max    in [0, 1]
               (their minimum with ``RobotConfig.sector_pool = "min"``)
    [PAST]     the same sectors of the scans at t-1, then t-2 (``RobotConfig.past_frames``
               of them, none in eq. 26; the first step of an episode repeats the scan at t)
    [RHO]      rho'   = min(1, distance to goal / rho_max) (eq. 20, 22)              in [0, 1]
    [PHI]      phi'   = bearing of the goal / pi (eq. 21, 23; + = counter-clockwise)  in [-1, 1]
    [V]        v'     = clip(v / v_max, 0, 1) (eq. 24)                               in [0, 1]
    [OMEGA]    omega' = clip(omega / omega_max, -1, 1) (eq. 24)                      in [-1, 1]
    [RISK]     risk'  (eq. 25): 0 from the sensor; the acting core fills it          in [0, 1]
The slots after the sectors are counted from the end, so they hold for any sector count.
The env, the acting core (actors, evaluation, ``/act``, the Python API) and the ONNX helper's
constants all come from here; no other module indexes the observation by number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crar_common.config import RobotConfig

RHO, PHI, V, OMEGA, RISK = -5, -4, -3, -2, -1  # slots counted from the end of s_t (RobotConfig.obs_dim)
N_FEATS = 6  # the predictor's robot branch (Sec. IV-A), see robot_features


def obs_dim(robot: RobotConfig) -> int:
    """Length of s_t for this LiDAR: n_sectors + 5 (eq. 26; ``RobotConfig.obs_dim``)."""
    return robot.obs_dim


def slot(index: int, robot: RobotConfig) -> int:
    """A named slot (RHO ... RISK) as a non-negative index into s_t."""
    return obs_dim(robot) + index


@dataclass(frozen=True, slots=True)
class SensorInput:
    """What a robot knows at one control step, in SI units.

    scan: float32[n_beams] metres, beam k at +k * 360/n_beams degrees counter-clockwise from
    straight ahead; rho: m to the goal; phi: rad bearing of the goal (+ = counter-clockwise,
    any value, wrapped here to [-pi, pi)); v: m/s and omega: rad/s the robot moves with now.
    """

    scan: np.ndarray
    rho: float
    phi: float
    v: float
    omega: float

    @classmethod
    def from_info(cls, info: dict) -> SensorInput:
        """From ``NavEnv``'s info dict (scan, goal_distance, goal_bearing, velocity)."""
        v, omega = info["velocity"]
        return cls(info["scan"], float(info["goal_distance"]), float(info["goal_bearing"]), float(v),
                   float(omega))


def wrap_angle(a: float) -> float:
    """Radians to [-pi, pi); a value already there is returned unchanged (bit for bit)."""
    return a if -math.pi <= a < math.pi else (a + math.pi) % (2.0 * math.pi) - math.pi


def goal_polar(x: float, y: float, yaw: float, goal: tuple[float, float]) -> tuple[float, float]:
    """(rho, phi) of eq. (20)-(21) from a pose and a goal in the same frame: distance (m) and
    signed bearing (rad, + = counter-clockwise) of the goal."""
    dx, dy = goal[0] - x, goal[1] - y
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - yaw)


def clip_scan(scan: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """float32 copy of ``scan`` (any leading shape) clipped to [l_min, l_max] (Table I)."""
    out = np.maximum(np.asarray(scan, np.float32), np.float32(robot.l_min))
    return np.minimum(out, np.float32(robot.l_max), out=out)


def lidar_sectors(scan: np.ndarray, n_alpha: int, l_max: float, pool: str = "mean") -> np.ndarray:
    """eq. (3): mean of each run of n_alpha consecutive beams, capped at l_max; with pool "min"
    (``RobotConfig.sector_pool``) the run's minimum instead. scan float[..., N_l] -> float[..., N_l / n_alpha]."""
    s = np.asarray(scan)
    runs = s.reshape(*s.shape[:-1], -1, n_alpha)
    if pool == "min":
        return np.minimum(l_max, np.minimum.reduce(runs, axis=-1))
    # the sum then the division is what ndarray.mean does (bit for bit), without its wrapper's cost
    sums = np.add.reduce(runs, axis=-1)
    return np.minimum(l_max, sums / n_alpha)


def build_observations(scans: np.ndarray, rho: np.ndarray, phi: np.ndarray, v: np.ndarray,
                       omega: np.ndarray, robot: RobotConfig, rho_max: float,
                       stack: np.ndarray | None = None) -> np.ndarray:
    """s_t for B robots with risk' = 0: scans float32[B, n_beams] metres, already clipped to
    [l_min, l_max] (``clip_scan``); rho, phi, v, omega float[B] -> float32[B, obs_dim].
    ``stack`` float32[B, 3, n_beams] (t-2, t-1, t, clipped) fills the past frames' sectors; without
    it they repeat the scan at t (an episode's first step)."""
    n = scans.shape[0]
    obs = np.zeros((n, obs_dim(robot)), np.float32)
    obs[:, : robot.n_sectors] = lidar_sectors(scans, robot.n_alpha, robot.l_max,
                                              robot.sector_pool) / robot.l_max  # eq. (3), (22)
    if robot.past_frames:
        fill_past_sectors(obs, stack if stack is not None else np.repeat(scans[:, None], 3, axis=1), robot)
    for i in range(n):  # python floats per robot: the same rounding for a batch of one or many
        o = obs[i]
        o[RHO] = min(1.0, float(rho[i]) / rho_max)  # eq. (22)
        o[PHI] = wrap_angle(float(phi[i])) / math.pi  # eq. (23)
        o[V] = min(max(float(v[i]) / robot.v_max, 0.0), 1.0)  # eq. (24)
        o[OMEGA] = min(max(float(omega[i]) / robot.omega_max, -1.0), 1.0)
    return obs


def fill_past_sectors(obs: np.ndarray, stack: np.ndarray, robot: RobotConfig) -> None:
    """Write the [PAST] block of s_t in place: obs float32[B, obs_dim]; stack float32[B, 3, n_beams]
    clipped scans, oldest first (t-2, t-1, t). Past frame k (1 = t-1) lands in sectors block k."""
    ns = robot.n_sectors
    for k in range(1, robot.past_frames + 1):
        obs[:, ns * k: ns * (k + 1)] = lidar_sectors(stack[:, -1 - k], robot.n_alpha, robot.l_max,
                                                     robot.sector_pool) / robot.l_max


def build_observation(x: SensorInput, robot: RobotConfig, rho_max: float,
                      past: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """s_t of one robot (risk' = 0), float32[obs_dim]; the scan is clipped here. ``past``: the
    clipped scans before t, oldest first (the last two are used when ``robot.past_frames``)."""
    scan = clip_scan(x.scan, robot)
    stack = None
    if robot.past_frames:
        frames = (*(past if past else (scan, scan)), scan)[-3:]
        frames = (frames[0],) * (3 - len(frames)) + tuple(frames)
        stack = np.stack(frames)[None]
    return build_observations(scan[None], [x.rho], [x.phi], [x.v], [x.omega], robot, rho_max, stack)[0]


_BEAM_BEARINGS: dict[int, np.ndarray] = {}


def robot_features(obs: np.ndarray, scan: np.ndarray, l_max: float) -> np.ndarray:
    """The six features of the predictor's robot branch (Sec. IV-A), float32[6], from an
    observation and its raw scan: v', omega', rho', phi', nearest range / l_max, bearing of the
    nearest beam / pi (+ = counter-clockwise)."""
    k = int(np.argmin(scan))
    return np.array([obs[V], obs[OMEGA], obs[RHO], obs[PHI], scan[k] / l_max, beam_bearings(len(scan))[k] / math.pi],
                    dtype=np.float32)


def beam_bearings(n: int) -> np.ndarray:
    """float64[n]: the bearing of each beam in [-pi, pi) rad (beam k at +k * 2 pi / n)."""
    if n not in _BEAM_BEARINGS:
        ang = np.arange(n) * (2.0 * math.pi / n)
        _BEAM_BEARINGS[n] = (ang + math.pi) % (2.0 * math.pi) - math.pi
    return _BEAM_BEARINGS[n]
