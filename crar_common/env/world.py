"""The pybullet world: static bodies, walking pedestrians, sudden obstacles and the LiDAR.

One physics client per World (``p.connect(p.DIRECT)``), every call passes
``physicsClientId``, so many worlds live in one process. Bodies are kinematic: their poses are
set each control step and the LiDAR is cast with ``rayTestBatch``; no dynamics are stepped.
Collision and clearance use the exact 2D footprints of what cuts the body plane (numpy), which is
the same set of shapes the rays see (a shelf's top plate lies above the robot and the scan plane).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from crar_common.config import RobotConfig
from crar_common.env import geometry
from crar_common.env.scene import EpisodeSpec, Scene


class World:
    def __init__(self, scene: Scene, robot: RobotConfig):
        self.scene = scene
        self.robot = robot
        self.client = p.connect(p.DIRECT)
        self._names: list[str] = []  # name of primitive i (boxes first, then circles)
        self._build_static()
        self._build_dynamic()
        beams = np.arange(robot.n_beams) * (2.0 * math.pi / robot.n_beams)
        self._beam_cos, self._beam_sin = np.cos(beams), np.sin(beams)
        self._ray_from = np.zeros((robot.n_beams, 3))
        self._ray_to = np.zeros((robot.n_beams, 3))
        self._ray_from[:, 2] = self._ray_to[:, 2] = robot.lidar_height
        self.t = 0.0

    # ------------------------------------------------------------------ building
    def _box_body(self, cx, cy, hx, hy, yaw, z0, z1) -> int:
        cid = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, (z1 - z0) / 2], physicsClientId=self.client)
        return p.createMultiBody(0, cid, -1, [cx, cy, (z0 + z1) / 2], p.getQuaternionFromEuler([0, 0, yaw]),
                                 physicsClientId=self.client)

    def _cyl_body(self, cx, cy, r, h) -> int:
        cid = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=self.client)
        return p.createMultiBody(0, cid, -1, [cx, cy, h / 2], physicsClientId=self.client)

    def _build_static(self) -> None:
        boxes, circles, bnames, cnames = [], [], [], []
        self._body_name: dict[int, str] = {}
        for k, o in enumerate(self.scene.obstacles):
            if o.moving:
                continue
            name = o.name or f"{o.kind}{k}"
            b, c = o.footprint()
            for bx in b:
                bid = self._box_body(*bx, 0.0, o.height if o.kind != "shelf" else o.height)
                self._body_name[bid] = name
            for cx, cy, r in c:
                self._body_name[self._cyl_body(cx, cy, r, o.height)] = name
            if o.kind == "shelf":  # top plate: above the robot, invisible to the 2D scan
                top = self._box_body(o.center[0], o.center[1], o.size[0] / 2, o.size[1] / 2, o.yaw,
                                     o.height - 0.05, o.height)
                self._body_name[top] = name
            boxes += b
            circles += c
            bnames += [name] * len(b)
            cnames += [name] * len(c)
        self._static_boxes = np.array(boxes, dtype=np.float64).reshape(-1, 5)
        self._static_circles = np.array(circles, dtype=np.float64).reshape(-1, 3)
        self._static_box_names, self._static_circle_names = bnames, cnames

    def _build_dynamic(self) -> None:
        self.peds = self.scene.pedestrians
        self._ped_routes = [np.asarray(q.route, dtype=np.float64) for q in self.peds]
        self._ped_ids = [self._cyl_body(*q.route[0], q.radius, q.height) for q in self.peds]
        for i, bid in enumerate(self._ped_ids):
            self._body_name[bid] = f"pedestrian{i}"
        self.movers = [o for o in self.scene.obstacles if o.moving]
        self._mover_ids = []
        for k, o in enumerate(self.movers):
            name = o.name or f"mover{k}"
            if o.kind == "cylinder":
                bid = self._cyl_body(*o.center, o.radius, o.height)
            else:
                bid = self._box_body(o.center[0], o.center[1], o.size[0] / 2, o.size[1] / 2, o.yaw, 0.0, o.height)
            self._body_name[bid] = name
            self._mover_ids.append(bid)
        self.ped_pos = np.zeros((len(self.peds), 2))
        self.ped_vel = np.zeros((len(self.peds), 2))
        self.mover_pos = np.array([o.center for o in self.movers], dtype=np.float64).reshape(-1, 2)
        self.mover_vel = np.zeros_like(self.mover_pos)
        self._ped_radii = np.array([q.radius for q in self.peds], dtype=np.float64)
        self._mover_is_cyl = np.array([o.kind == "cylinder" for o in self.movers], dtype=bool)

    # ------------------------------------------------------------------ dynamics
    def reset(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        self.update(0.0)

    def update(self, t: float) -> None:
        """Move pedestrians and sudden obstacles to their poses at time t (seconds)."""
        self.t = t
        spec = self.spec
        for i, route in enumerate(self._ped_routes):
            pos, u = geometry.pingpong_position(route, spec.ped_phases[i] + spec.ped_speeds[i] * t)
            self.ped_pos[i] = pos
            self.ped_vel[i] = u * spec.ped_speeds[i]
            p.resetBasePositionAndOrientation(self._ped_ids[i], [pos[0], pos[1], self.peds[i].height / 2],
                                              [0, 0, 0, 1], physicsClientId=self.client)
        for k, o in enumerate(self.movers):
            elapsed = t - spec.mover_start_s[k]
            speed = spec.mover_speeds[k]
            u = np.array([math.cos(o.direction), math.sin(o.direction)])
            if elapsed <= 0:
                d, vel = 0.0, np.zeros(2)
            elif speed * elapsed < o.distance:
                d, vel = speed * elapsed, u * speed
            else:
                d, vel = o.distance, np.zeros(2)
            pos = np.asarray(o.center) + u * d
            self.mover_pos[k] = pos
            self.mover_vel[k] = vel
            p.resetBasePositionAndOrientation(self._mover_ids[k], [pos[0], pos[1], o.height / 2],
                                              p.getQuaternionFromEuler([0, 0, o.yaw]), physicsClientId=self.client)

    # ------------------------------------------------------------------ sensing
    def scan(self, x: float, y: float, yaw: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """180-beam LiDAR: float32[180] metres, beam k at +2k deg (CCW) from the heading."""
        r = self.robot
        c, s = math.cos(yaw), math.sin(yaw)
        dx = c * self._beam_cos - s * self._beam_sin
        dy = s * self._beam_cos + c * self._beam_sin
        self._ray_from[:, 0] = x
        self._ray_from[:, 1] = y
        self._ray_to[:, 0] = x + r.l_max * dx
        self._ray_to[:, 1] = y + r.l_max * dy
        hits = p.rayTestBatch(self._ray_from, self._ray_to, numThreads=1, physicsClientId=self.client)
        frac = np.fromiter((h[2] for h in hits), dtype=np.float64, count=r.n_beams)
        ranges = frac * r.l_max
        if r.lidar_noise_std > 0 and rng is not None:
            ranges = ranges + rng.normal(0.0, r.lidar_noise_std, size=ranges.shape) * (frac < 1.0)
        return np.clip(ranges, r.l_min, r.l_max).astype(np.float32)

    def dynamic_primitives(self) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
        boxes, circles, bn, cn = [], [], [], []
        for k, o in enumerate(self.movers):
            name = o.name or f"mover{k}"
            if self._mover_is_cyl[k]:
                circles.append((*self.mover_pos[k], o.radius))
                cn.append(name)
            else:
                boxes.append((*self.mover_pos[k], o.size[0] / 2, o.size[1] / 2, o.yaw))
                bn.append(name)
        for i in range(len(self.peds)):
            circles.append((*self.ped_pos[i], self._ped_radii[i]))
            cn.append(f"pedestrian{i}")
        return (np.array(boxes, dtype=np.float64).reshape(-1, 5), np.array(circles, dtype=np.float64).reshape(-1, 3),
                bn, cn)

    def clearance(self, x: float, y: float) -> tuple[float, str]:
        """Distance from the robot's body (a disc) to the nearest entity, and that entity's name."""
        pt = np.array([x, y])
        db, dc, bn, cn = self.dynamic_primitives()
        d = np.concatenate([
            geometry.box_distances(pt, self._static_boxes), geometry.circle_distances(pt, self._static_circles),
            geometry.box_distances(pt, db), geometry.circle_distances(pt, dc),
        ])
        if len(d) == 0:
            return math.inf, ""
        i = int(np.argmin(d))
        names = self._static_box_names + self._static_circle_names + bn + cn
        return float(d[i]) - self.robot.radius, names[i]

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = None
