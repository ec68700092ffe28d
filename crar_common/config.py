"""Typed, frozen configuration: the single source of defaults.

Every constant the paper leaves open is chosen here and listed in docs/DECISIONS.md
(paper says / we do / why). Units are SI (metres, seconds, radians) unless noted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

# A field added to a config after runs were made under it carries this metadata: at its default
# it is left out of the hash, so every config made before it keeps its hash (resume, the weight
# store and the reproduction's archive compare hashes), and a changed value still changes it.
ADDED = {"hash": "omit at default"}


def added_field(default: Any = dataclasses.MISSING, **kw) -> Any:
    """``dataclasses.field`` of a field added later: left out of the hash at its default."""
    return field(default=default, metadata=ADDED, **kw)


@dataclass(frozen=True)
class RobotConfig:
    """Differential-drive robot and its LiDAR (Table I)."""

    v_max: float = 2.0  # m/s, Table I
    omega_max: float = 2.0  # rad/s, Table I
    dt: float = 0.1  # s; 0.1 s x 2 m/s = max(d) = 0.2 m, x 2 rad/s = max(theta) = 0.2 rad
    radius: float = 0.2  # m, body radius (not in the paper)
    height: float = 0.4  # m, body height; shelves are higher than this
    lidar_height: float = 0.3  # m, the plane the 2D LiDAR scans
    n_beams: int = 180  # N_l, Table I
    l_min: float = 0.12  # m, Table I
    l_max: float = 3.5  # m, Table I
    n_alpha: int = 6  # beams per sector, eq. (3) -> 30 sectors (averaged; see sector_pool)
    lidar_noise_std: float = 0.0  # m, optional Gaussian range noise
    # LiDAR frames before t whose sectors also enter s_t (t-1, then t-2): 0 is eq. (26) as written,
    # one scan, so the policy sees no motion; at most 2, the predictor's stack (Sec. IV-A)
    past_frames: int = added_field(0)
    # how a sector joins its n_alpha beams: "mean" is eq. (3) as written; "min" keeps the nearest
    # return of each sector (a thin obstacle beside free beams is not averaged away), as public
    # LiDAR navigation work bins its scans (DRL-robot-navigation takes each bin's minimum)
    sector_pool: str = added_field("mean")

    def __post_init__(self) -> None:
        if self.sector_pool not in ("mean", "min"):
            raise ValueError(f"RobotConfig.sector_pool must be 'mean' (eq. 3) or 'min', got {self.sector_pool!r}")
        if not 0 <= self.past_frames <= 2:
            raise ValueError(f"RobotConfig.past_frames must be 0, 1 or 2 (the scan stack holds t-2..t), "
                             f"got {self.past_frames}")

    @property
    def n_sectors(self) -> int:
        return self.n_beams // self.n_alpha

    @property
    def obs_dim(self) -> int:
        """Length of the state s_t (eq. 26): the sectors (of t, then of each past frame) + rho',
        phi', v', omega', risk'."""
        return self.n_sectors * (1 + self.past_frames) + 5

    @property
    def max_d(self) -> float:
        """max(d): the largest distance covered in one step (eq. 31)."""
        return self.v_max * self.dt

    @property
    def max_theta(self) -> float:
        """max(theta): the largest heading change in one step (eq. 31)."""
        return self.omega_max * self.dt


@dataclass(frozen=True)
class RewardConfig:
    """Constants of eq. (27)-(34). The paper names them but gives no values."""

    r_collision: float = -100.0  # eq. (28); public TD3 navigation convention
    r_arrival: float = 100.0  # eq. (28)
    r_overtime: float = -50.0  # eq. (28); smaller than a collision so timeouts are preferred
    r_risk: float = 5.0  # eq. (28), scaled by e^{-sigma}
    t_cons: int = 3  # eq. (28): consecutive over-threshold steps before the risk penalty
    k_d: float = 1.0  # eq. (31) progress towards the goal, per max(d)
    k_a: float = 0.1  # eq. (31) heading improvement, per max(theta)
    k_o: float = 0.1  # eq. (31) heading deviation penalty
    k_b: float = 1.0  # eq. (32) approaching-obstacle penalty, per max(d)
    k_r: float = 0.1  # eq. (34) velocity shaping
    r_m: float = -0.05  # eq. (29) per-step penalty
    l_crit: float = 0.6  # m, l_risk of Table I = k_crit * l_max (eq. 7, 32)
    # chosen: how learning treats the time limit. "terminal": r_overtime of eq. (28) is a
    # terminal outcome like a collision (no bootstrap through it), so the penalty means
    # something; "bootstrap": the time limit is a truncation (bootstrap) and r_overtime is left
    # out of the learned reward, because the state holds no time (docs/DECISIONS.md).
    overtime: str = "terminal"
    # not in the paper (a lever for the pedestrians that walk into a robot standing in their way,
    # docs/DECISIONS.md): a penalty of k_path per step, scaled by how soon a pedestrian on its
    # current course would touch the robot's body plus path_margin, 1 now to 0 at path_horizon_s
    # (a time-to-collision under constant velocities). It reads the simulator's true pedestrian
    # velocities, as a reward may; the policy's state is unchanged. 0 = off (both profiles).
    k_path: float = added_field(0.0)
    path_horizon_s: float = added_field(1.5)
    path_margin: float = added_field(0.3)

    def __post_init__(self) -> None:
        if self.overtime not in ("terminal", "bootstrap"):
            raise ValueError("RewardConfig.overtime must be 'terminal' or 'bootstrap'")
        if self.k_path < 0 or self.path_horizon_s <= 0 or self.path_margin < 0:
            raise ValueError("RewardConfig: k_path and path_margin must be >= 0, path_horizon_s > 0")


@dataclass(frozen=True)
class EpisodeConfig:
    """Termination: success, collision, timeout (Sec. V-A-2; docs/PAPER_READING.md, reading 9)."""

    goal_radius: float = 1.0  # m: within 1 m of the target is success
    collision_clearance: float = 0.0  # m: body clearance at or under this is a collision
    # time limits are per scene (scene file 'time_limit_s'); this overrides when > 0
    time_limit_s: float = 0.0
    # not in the paper (a lever for the collisions left on held-out worlds, docs/DECISIONS.md): the
    # training episodes end as a collision already at a clearance of collision_clearance +
    # train_margin, so the policy learns to keep that margin; validation, evaluation and
    # deployment count collisions at collision_clearance. 0 = off (both profiles)
    train_margin: float = added_field(0.0)

    def __post_init__(self) -> None:
        if not self.train_margin >= 0.0:
            raise ValueError(f"EpisodeConfig.train_margin must be >= 0 (m), got {self.train_margin}")

    def for_training(self) -> EpisodeConfig:
        """The termination of a training episode: collisions at collision_clearance + train_margin."""
        if self.train_margin == 0.0:
            return self
        return dataclasses.replace(self, collision_clearance=self.collision_clearance + self.train_margin)


@dataclass(frozen=True)
class EnvConfig:
    # rho_max of eq. (22). The paper: "the diagonal length of the environment". We fix it to the
    # diagonal of the 40 x 60 m training environment for every scene (and for deployment), so a
    # given distance is the same input in every test scene and on a real robot; per-scene
    # diagonals made test env 1 (20 x 30 m) look like distances the policy never saw.
    rho_max: float = math.hypot(40.0, 60.0)
    robot: RobotConfig = field(default_factory=RobotConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def _hashed(cfg: Any, d: dict) -> dict:
    """``to_dict(cfg)`` without the added fields that hold their default (recursively)."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.metadata.get("hash") == ADDED["hash"]:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            if v == default:
                d.pop(f.name)
                continue
        if dataclasses.is_dataclass(v) and isinstance(d.get(f.name), dict):
            _hashed(v, d[f.name])
    return d


def config_hash(cfg: Any) -> str:
    """Stable short hash of a config dataclass (actors refuse weights of another hash)."""
    blob = json.dumps(_hashed(cfg, to_dict(cfg)), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def from_dict(cls: type, data: dict) -> Any:
    """Rebuild a (nested) frozen dataclass from a dict, rejecting unknown keys."""
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in data.items():
        if key not in fields:
            raise ValueError(f"unknown config key {key!r} for {cls.__name__}")
        ftype = fields[key].type
        sub = _DATACLASSES.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        kwargs[key] = from_dict(sub, value) if sub is not None and isinstance(value, dict) else value
    return cls(**kwargs)


_DATACLASSES: dict[str, type] = {
    "RobotConfig": RobotConfig,
    "RewardConfig": RewardConfig,
    "EpisodeConfig": EpisodeConfig,
    "EnvConfig": EnvConfig,
}


def register_config(cls: type) -> type:
    """Let from_dict rebuild nested configs defined in other modules."""
    _DATACLASSES[cls.__name__] = cls
    return cls


TWO_PI = 2.0 * math.pi
