"""The pybullet world: static bodies, walking pedestrians, sudden obstacles and the LiDAR.

One physics client per World (``p.connect(p.DIRECT)``), every call passes
``physicsClientId``, so many worlds live in one process. Bodies are kinematic: their poses are
set each control step and the LiDAR is cast with ``rayTestBatch``; no dynamics are stepped.
Collision and clearance use the exact 2D footprints of what cuts the body plane (numpy), which is
the same set of shapes the rays see (a shelf's top plate lies above the robot and the scan plane).
"""

from __future__ import annotations

import bisect
import math
import operator

import numpy as np

from crar_common import geometry
from crar_common.config import RobotConfig
from crar_common.env._quiet import import_pybullet
from crar_common.scenes import EpisodeSpec, Scene

p = import_pybullet()


_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_HIT_FRACTION = operator.itemgetter(2)  # rayTestBatch's hit fraction (1.0: nothing within the ray)


class _Route:
    """A pedestrian route with its segment table precomputed (plain floats: 10 calls a step)."""

    def __init__(self, pts: np.ndarray):
        self.pts = [(float(x), float(y)) for x, y in pts]
        self.cum, self.units = [0.0], []
        for (x0, y0), (x1, y1) in zip(self.pts[:-1], self.pts[1:], strict=True):
            n = math.hypot(x1 - x0, y1 - y0)
            self.units.append(((x1 - x0) / n, (y1 - y0) / n) if n > 0 else (0.0, 0.0))
            self.cum.append(self.cum[-1] + n)
        self.total = self.cum[-1]


def _pingpong(route: _Route, s: float) -> tuple[float, float, float, float]:
    """Same as geometry.pingpong_position for a precomputed route: (x, y, ux, uy)."""
    if route.total <= 0.0:
        return route.pts[0][0], route.pts[0][1], 0.0, 0.0
    s %= 2.0 * route.total
    sign = 1.0
    if s > route.total:
        s, sign = 2.0 * route.total - s, -1.0
    i = min(max(bisect.bisect_right(route.cum, s) - 1, 0), len(route.units) - 1)
    ux, uy = route.units[i]
    x0, y0 = route.pts[i]
    d = s - route.cum[i]
    return x0 + ux * d, y0 + uy * d, sign * ux, sign * uy


class World:
    def __init__(self, scene: Scene, robot: RobotConfig):
        self.scene = scene
        self.robot = robot
        self.client = p.connect(p.DIRECT)
        self._build(scene)
        beams = np.arange(robot.n_beams) * (2.0 * math.pi / robot.n_beams)
        self._beam_cos, self._beam_sin = np.cos(beams), np.sin(beams)
        self._ray_from = np.zeros((robot.n_beams, 3))
        self._ray_to = np.zeros((robot.n_beams, 3))
        self._ray_from[:, 2] = self._ray_to[:, 2] = robot.lidar_height
        self.t = 0.0

    # ------------------------------------------------------------------ building
    def _build(self, scene: Scene) -> None:
        self.scene = scene
        self._names: list[str] = []  # name of primitive i (boxes first, then circles)
        self._build_static()
        self._build_dynamic()

    def load(self, scene: Scene) -> None:
        """Replace every body by those of ``scene`` (a new world for the next episode)."""
        p.resetSimulation(physicsClientId=self.client)
        self._build(scene)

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
        self._mover_is_cyl = np.array([o.kind == "cylinder" for o in self.movers], dtype=bool).reshape(-1)
        self._ped_z = [q.height / 2 for q in self.peds]
        self._mover_dir = [(math.cos(o.direction), math.sin(o.direction)) for o in self.movers]
        self._mover_quat = [p.getQuaternionFromEuler([0, 0, o.yaw]) for o in self.movers]
        box_movers = [o for o in self.movers if o.kind != "cylinder"]
        cyl_movers = [o for o in self.movers if o.kind == "cylinder"]
        self._dyn_boxes = np.array([(*o.center, o.size[0] / 2, o.size[1] / 2, o.yaw) for o in box_movers],
                                   dtype=np.float64).reshape(-1, 5)
        self._dyn_circles = np.array([(*o.center, o.radius) for o in cyl_movers]
                                     + [(*q.route[0], q.radius) for q in self.peds], dtype=np.float64).reshape(-1, 3)
        mover_name = {id(o): o.name or f"mover{k}" for k, o in enumerate(self.movers)}
        self._dyn_box_names = [mover_name[id(o)] for o in box_movers]
        self._dyn_circle_names = [mover_name[id(o)] for o in cyl_movers] + [f"pedestrian{i}" for i in range(len(self.peds))]
        # clearance's footprints in two arrays, static then dynamic; the dynamic rows are views
        # (``update`` writes the poses through them) and no box ever turns, so cos / sin of each
        # yaw are computed here once
        ns, nc = len(self._static_boxes), len(self._static_circles)
        self._boxes = np.concatenate([self._static_boxes, self._dyn_boxes])
        self._circles = np.concatenate([self._static_circles, self._dyn_circles])
        self._dyn_boxes, self._dyn_circles = self._boxes[ns:], self._circles[nc:]
        self._box_cos, self._box_sin = np.cos(self._boxes[:, 4]), np.sin(self._boxes[:, 4])
        self._all_names = (self._static_box_names + self._dyn_box_names + self._static_circle_names
                           + self._dyn_circle_names)
        self._ped_routes = [_Route(r) for r in self._ped_routes]
        self._mover_set: list[tuple[float, float] | None] = [None] * len(self.movers)  # pose last sent to pybullet

    # ------------------------------------------------------------------ dynamics
    def reset(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        self.update(0.0)

    def update(self, t: float) -> None:
        """Move pedestrians and sudden obstacles to their poses at time t (seconds)."""
        self.t = t
        spec, cid = self.spec, self.client
        reset_pose = p.resetBasePositionAndOrientation
        for i, route in enumerate(self._ped_routes):
            speed = spec.ped_speeds[i]
            x, y, ux, uy = _pingpong(route, spec.ped_phases[i] + speed * t)
            self.ped_pos[i, 0], self.ped_pos[i, 1] = x, y
            self.ped_vel[i, 0], self.ped_vel[i, 1] = ux * speed, uy * speed
            reset_pose(self._ped_ids[i], (x, y, self._ped_z[i]), _IDENTITY, physicsClientId=cid)
        for k, o in enumerate(self.movers):
            elapsed = t - spec.mover_start_s[k]
            speed = spec.mover_speeds[k]
            ux, uy = self._mover_dir[k]
            if elapsed <= 0:
                d, vx, vy = 0.0, 0.0, 0.0
            elif speed * elapsed < o.distance:
                d, vx, vy = speed * elapsed, ux * speed, uy * speed
            else:
                d, vx, vy = o.distance, 0.0, 0.0
            x, y = o.center[0] + ux * d, o.center[1] + uy * d
            self.mover_pos[k, 0], self.mover_pos[k, 1] = x, y
            self.mover_vel[k, 0], self.mover_vel[k, 1] = vx, vy
            if self._mover_set[k] != (x, y):  # waiting or arrived: the body is already there
                reset_pose(self._mover_ids[k], (x, y, o.height / 2), self._mover_quat[k], physicsClientId=cid)
                self._mover_set[k] = (x, y)
        # dynamic footprints for clearance, updated in place
        self._dyn_boxes[:, :2] = self.mover_pos[~self._mover_is_cyl]
        nc = int(self._mover_is_cyl.sum())
        self._dyn_circles[:nc, :2] = self.mover_pos[self._mover_is_cyl]
        self._dyn_circles[nc:, :2] = self.ped_pos

    # ------------------------------------------------------------------ sensing
    def scan_angles(self, x: float, y: float, yaw: float, angles: np.ndarray, range_max: float) -> np.ndarray:
        """Another LiDAR at the same height: float64[N] metres along the bearings ``angles``
        (rad, robot frame, + = CCW), ``inf`` where nothing is hit within range_max (as a ROS
        driver reports it). For trying the resampler of real LiDARs in simulation."""
        a = yaw + np.asarray(angles, dtype=np.float64)
        h = self.robot.lidar_height
        frm = np.column_stack([np.full(len(a), x), np.full(len(a), y), np.full(len(a), h)])
        to = np.column_stack([x + range_max * np.cos(a), y + range_max * np.sin(a), np.full(len(a), h)])
        hits = p.rayTestBatch(frm, to, numThreads=1, physicsClientId=self.client)
        frac = np.fromiter(map(_HIT_FRACTION, hits), dtype=np.float64, count=len(a))
        return np.where(frac < 1.0, frac * range_max, np.inf)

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
        frac = np.fromiter(map(_HIT_FRACTION, hits), dtype=np.float64, count=r.n_beams)
        ranges = frac * r.l_max
        if r.lidar_noise_std > 0 and rng is not None:
            ranges += rng.normal(0.0, r.lidar_noise_std, size=ranges.shape) * (frac < 1.0)
        np.maximum(ranges, r.l_min, out=ranges)
        np.minimum(ranges, r.l_max, out=ranges)
        return ranges.astype(np.float32)

    def dynamic_primitives(self) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
        """Current footprints of sudden obstacles and pedestrians: boxes [N,5], circles [M,3], names."""
        return self._dyn_boxes, self._dyn_circles, self._dyn_box_names, self._dyn_circle_names

    def clearance(self, x: float, y: float) -> tuple[float, str]:
        """Distance from the robot's body (a disc) to the nearest entity, and that entity's name."""
        if len(self._all_names) == 0:
            return math.inf, ""
        pt = np.array([x, y])
        d = np.concatenate([geometry.box_distances_cs(pt, self._boxes, self._box_cos, self._box_sin),
                            geometry.circle_distances(pt, self._circles)])
        i = int(np.argmin(d))
        return float(d[i]) - self.robot.radius, self._all_names[i]

    def path_threat(self, x: float, y: float, vx: float, vy: float, horizon_s: float, margin: float) -> float:
        """How soon a pedestrian keeping its velocity would touch the robot's disc (radius plus
        ``margin``) while the robot keeps (vx, vy): max over pedestrians of 1 - t_c / horizon_s,
        1 when already within reach, 0 when none would within ``horizon_s`` (RewardConfig.k_path).
        t_c is the first root of |r + w t| = R, r the pedestrian's offset, w its relative velocity."""
        if len(self.peds) == 0:
            return 0.0
        r = self.ped_pos - (x, y)
        w = self.ped_vel - (vx, vy)
        reach = self.robot.radius + margin + self._ped_radii
        rr = np.einsum("ij,ij->i", r, r) - reach * reach  # > 0: not yet within reach
        if (rr <= 0.0).any():
            return 1.0
        rw = np.einsum("ij,ij->i", r, w)
        ww = np.einsum("ij,ij->i", w, w)
        disc = rw * rw - ww * rr
        closing = (rw < 0.0) & (disc >= 0.0) & (ww > 0.0)
        if not closing.any():
            return 0.0
        t_c = (-rw[closing] - np.sqrt(disc[closing])) / ww[closing]
        return float(max(0.0, 1.0 - float(t_c.min()) / horizon_s))

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = None
