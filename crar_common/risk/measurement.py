"""Risk measurement, eq. (8)-(10): a layer x part (5 x 20) score grid over the LiDAR disc.

Grid geometry
* Rings i = 0..layer-1, equally spaced over [0, l_max]: r_i = i * l_max / layer (0.7 m wide).
* Sectors ("columns") j = 0..part-1 of 360/part = 18 deg, numbered CLOCKWISE as in the paper
  (so eq. (15) holds with its minus sign): column j is centred at bearing -18*j deg (CCW
  positive, 0 = heading; j_r = 0) and holds the n_l = 9 beams k with 2k deg within +-9 deg of
  it, modulo 360. Column 5 is the robot's right, column 15 its left.

Score (docs/PAPER_READING.md, reading 1: higher = riskier), every term in [0, 1]:
  score(i, j) = w_lidar * Psi_lidar + w_area * Psi_area + w_angle * Psi_angle      # eq. (8)
* Psi_lidar (eq. 9, read on the BLOCKED part of each ray): ray h of column j has free length
  f = clip(l_h - r_i, 0, w) inside ring i (w = ring width) and blocked fraction b = 1 - f/w;
  Psi_lidar = k_min * max_h b + (1 - k_min) * mean of the other n_l - 1 values of b.
  (eq. 9's min-ray + rest-of-rays structure, with "shorter ray" turned into "more blocked".)
* Psi_area (docs/PAPER_READING.md, reading 2): fraction of the cell's area beyond the hit points, per ray
  wedge: for ray h the wedge of ring i beyond the hit is (r_{i+1}^2 - c^2) / (r_{i+1}^2 - r_i^2),
  c = clip(l_h, r_i, r_{i+1}); averaged over the n_l equal wedges.
* Psi_angle = |theta| / pi (eq. 10), theta = angle between column j's centre bearing and the
  goal bearing, wrapped to [-pi, pi); the same for every ring.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from crar_common import jit
from crar_common.risk.config import RiskConfig


class _Geometry(NamedTuple):
    idx: np.ndarray  # int[part, n_l]: beam indices of each column
    r_lo: np.ndarray  # float[layer, 1, 1] inner radius of ring i, m
    r_hi: np.ndarray  # float[layer, 1, 1] outer radius, m
    r_hi2: np.ndarray  # float[layer, 1] r_hi^2
    inv_area: np.ndarray  # float[layer, 1] 1 / (r_hi^2 - r_lo^2)
    bearing: np.ndarray  # float[part] column centre bearing, rad, CCW positive
    u0: np.ndarray  # float[part] (bearing + pi) / pi, for the wrapped angle term
    # fused form of eq. (8) (see compute_score_grid): score = k0 + k1 * min_c + sum_h c (k2 + k3 c)
    k0: np.ndarray  # float[layer, 1]
    k1: float
    k2: float
    k3: np.ndarray  # float[layer, 1, 1]
    ones: np.ndarray  # float[n_l]
    flat: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # r_lo, r_hi, k0, k3 as float[layer]


@lru_cache(maxsize=16)
def _geometry(cfg: RiskConfig) -> _Geometry:
    part, n_l, layer = cfg.part, cfg.n_l, cfg.layer
    step = cfg.n_beams // part  # beams per 360/part degrees
    half = (n_l - 1) // 2
    j = np.arange(part)
    # column j is centred on beam -step*j (mod N_l); beams -half..+half around it
    idx = (-step * j[:, None] + np.arange(-half, half + 1)[None, :]) % cfg.n_beams
    radii = np.linspace(0.0, cfg.l_max, layer + 1)
    r_lo, r_hi = radii[:-1], radii[1:]
    inv_area = 1.0 / (r_hi**2 - r_lo**2)
    bearing = -j * cfg.theta_bar  # clockwise numbering
    # Psi_lidar = r_hi/w - alpha * min_h c - beta * sum_h c, c = clip(l_h, r_lo, r_hi):
    #   max_h b = (r_hi - min_h c)/w and sum_h b = (n_l r_hi - sum_h c)/w, b = blocked fraction
    # Psi_area = r_hi^2 inv_area - inv_area/n_l * sum_h c^2
    w, k = cfg.ring_width, cfg.k_min
    beta = (1.0 - k) / (w * (n_l - 1))
    alpha = k / w - beta
    k0 = cfg.w_lidar * r_hi / w + cfg.w_area * r_hi**2 * inv_area
    return _Geometry(idx=idx, r_lo=r_lo[:, None, None], r_hi=r_hi[:, None, None],
                     r_hi2=(r_hi**2)[:, None], inv_area=inv_area[:, None], bearing=bearing,
                     u0=(bearing + math.pi) / math.pi, k0=k0[:, None],
                     k1=-cfg.w_lidar * alpha, k2=-cfg.w_lidar * beta,
                     k3=(-cfg.w_area * inv_area / n_l)[:, None, None], ones=np.ones(n_l),
                     flat=(r_lo.copy(), r_hi.copy(), k0.copy(), -cfg.w_area * inv_area / n_l))


def column_bearings(cfg: RiskConfig) -> np.ndarray:
    """float[part]: centre bearing of each column, rad, CCW positive (column j -> -j*theta_bar)."""
    return _geometry(cfg).bearing.copy()


def column_beams(cfg: RiskConfig) -> np.ndarray:
    """int[part, n_l]: the beam indices of each column."""
    return _geometry(cfg).idx.copy()


def _angle(g: _Geometry, goal_bearing: float) -> np.ndarray:
    # |wrap(bearing - goal)| / pi = |((bearing + pi - goal)/pi mod 2) - 1|          eq. (10)
    return np.abs((g.u0 - goal_bearing * (1.0 / math.pi)) % 2.0 - 1.0)


def angle_term(goal_bearing: float, cfg: RiskConfig) -> np.ndarray:
    """Psi_angle of eq. (10) per column: float[part] in [0, 1].

    goal_bearing: rad, CCW positive, relative to the heading.
    """
    return _angle(_geometry(cfg), goal_bearing)


def score_terms(scan: np.ndarray, goal_bearing: float,
                cfg: RiskConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three terms of eq. (8), unweighted, each in [0, 1] (reference implementation;
    compute_score_grid evaluates the same sum in a fused form).

    scan: float[N_l] metres (beam k at +2k deg CCW); goal_bearing: rad, CCW positive.
    Returns (psi_lidar float[layer, part], psi_area float[layer, part], psi_angle float[part]).
    """
    g = _geometry(cfg)
    rays = np.asarray(scan, dtype=np.float64)[g.idx]  # (part, n_l)
    c = np.minimum(np.maximum(rays, g.r_lo), g.r_hi)  # (layer, part, n_l): clip(l_h, r_i, r_i+1)
    # eq. (9) on the blocked fraction b = (r_{i+1} - c) / w = 1 - clip(l_h - r_i, 0, w) / w
    b = (g.r_hi - c) * (1.0 / cfg.ring_width)
    b_max = b.max(axis=2)
    b_rest = (b.sum(axis=2) - b_max) * (1.0 / (cfg.n_l - 1))
    psi_lidar = cfg.k_min * b_max + (1.0 - cfg.k_min) * b_rest
    # Psi_area: mean over the ray wedges of the shadowed fraction (r_hi^2 - c^2) / (r_hi^2 - r_lo^2)
    c2_mean = (c * c).sum(axis=2) * (1.0 / cfg.n_l)
    psi_area = (g.r_hi2 - c2_mean) * g.inv_area
    return psi_lidar, psi_area, _angle(g, goal_bearing)  # eq. (10)


@lru_cache(maxsize=4)
def _relative_bearings(n: int) -> tuple[np.ndarray, np.ndarray]:
    ang = np.arange(n) * (2.0 * np.pi / n)
    rel = ang[None, :] - ang[:, None]  # [k, h]: bearing of beam h seen from direction k
    return np.cos(rel), np.sin(rel)


def body_free_scan(scan: np.ndarray, radius: float, l_max: float, hit_eps: float = 1e-3) -> np.ndarray:
    """How far the robot's disc (``radius`` metres) can move along each beam direction before
    it touches a LiDAR return: float64[N_l] metres, in [0, scan]. The score grid sees the robot
    as a point; fed this scan instead, a column is free only when the whole body fits
    through it. For a return h at range l_h and bearing b_h, direction k is blocked at
    s - sqrt(R^2 - d^2), with s = l_h cos(b_h - b_k) > 0 and lateral offset d = l_h sin(b_h - b_k),
    |d| < R (the standard configuration-space scan of local planners)."""
    scan = np.asarray(scan, dtype=np.float64)
    if radius <= 0.0:
        return scan
    cos, sin = _relative_bearings(len(scan))
    if jit.ENABLED:  # the same operations as loops (tests/test_jit.py): 8-20 us for 180 beams, NumPy 250-800
        out = np.empty_like(scan)
        jit.body_free(np.ascontiguousarray(scan), cos, sin, radius * radius, float(radius), l_max - hit_eps, out)
        return out
    return _body_free_numpy(scan, cos, sin, radius, l_max, hit_eps)


def _body_free_numpy(scan: np.ndarray, cos: np.ndarray, sin: np.ndarray, radius: float, l_max: float,
                     hit_eps: float) -> np.ndarray:
    """``body_free_scan`` with NumPy: the reference for ``jit.body_free``."""
    hit = scan < l_max - hit_eps  # beams without a return block nothing
    s = scan[None, :] * cos
    d = scan[None, :] * sin
    ok = (np.abs(d) < radius) & (s > 0.0) & hit[None, :]
    reach = np.where(ok, s - np.sqrt(np.maximum(radius * radius - d * d, 0.0)), np.inf).min(axis=1)
    return np.clip(np.minimum(scan, reach), 0.0, None)


def compute_score_grid(scan: np.ndarray, goal_bearing: float, cfg: RiskConfig) -> np.ndarray:
    """Risk score grid of eq. (8): float32[layer, part], higher = riskier.

    Row i is ring i (0 = innermost, 0..0.7 m), column j the sector centred at bearing
    -18*j deg (clockwise numbering, column 0 straight ahead). Each cell's score is in
    [0, w_lidar + w_area + w_angle] = [0, 3].

    scan: float[N_l] metres (beam k at +2k deg CCW, clipped to [l_min, l_max]).
    goal_bearing: rad, CCW positive, relative to the heading.

    Same value as w_lidar*Psi_lidar + w_area*Psi_area + w_angle*Psi_angle of score_terms, with
    the terms expanded into sums over the clipped rays c = clip(l_h, r_i, r_{i+1}):
    score = k0_i + k1 * min_h c + sum_h c (k2 + k3_i c) + w_angle * Psi_angle (coefficients
    in _geometry); about half the numpy calls of the reference form. With the compiled
    kernels on (``crar_common.jit``) the same sum runs as loops in ``jit.score_grid``.
    """
    g = _geometry(cfg)
    if jit.ENABLED:
        out = np.empty((cfg.layer, cfg.part), np.float32)
        r_lo, r_hi, k0, k3 = g.flat
        jit.score_grid(np.asarray(scan), float(goal_bearing), g.idx, r_lo, r_hi, k0, g.k1, g.k2, k3, g.u0,
                       float(cfg.w_angle), out)
        return out
    return _score_grid_numpy(scan, goal_bearing, cfg)


def _score_grid_numpy(scan: np.ndarray, goal_bearing: float, cfg: RiskConfig) -> np.ndarray:
    """compute_score_grid with NumPy (the reference for ``jit.score_grid``)."""
    g = _geometry(cfg)
    rays = np.asarray(scan)[g.idx]  # (part, n_l), beams of each column
    c = np.minimum(np.maximum(rays, g.r_lo), g.r_hi)  # (layer, part, n_l), float64
    min_c = np.minimum(np.maximum(rays.min(1), g.r_lo[:, 0]), g.r_hi[:, 0])  # = min_h c
    lin_quad = (c * (g.k3 * c + g.k2)).reshape(-1, c.shape[2]) @ g.ones  # sum_h c (k2 + k3 c)
    score = g.k0 + g.k1 * min_c
    score += lin_quad.reshape(score.shape)
    score += cfg.w_angle * _angle(g, goal_bearing)  # eq. (10)
    return score.astype(np.float32)
