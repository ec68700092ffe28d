"""Real (instantaneous) risk of one LiDAR scan, eq. (5)-(7), and its normalisation (eq. 25).

risk^real = mu_area + l_leng + n_o                                                  # eq. (5)

* mu_area: occluded fraction of the LiDAR disc of radius l_max. Beam k stands for a wedge of
  2*pi/N_l; the part of that wedge beyond the hit point is (l_max^2 - l_k^2) / l_max^2 of it
  (docs/PAPER_READING.md, reading 8), so mu_area = mean_k (1 - (l_k / l_max)^2), in [0, 1).
* n_o = k_num * (n_obst - 1)                                                          # eq. (6)
  n_obst: hit beams (l < l_max) split into runs at breakpoints (gaps between adjacent hit
  points), the scan taken as circular.
* l_leng = k_l / min(l) if min(l) < l_crit else 0                                     # eq. (7)
  (min(l) floored at RiskConfig.l_leng_floor, the body radius); with RiskConfig.l_leng_mode
  "reach" the larger of that and a linear ramp from 0 at l_reach to l_leng_max at contact.

k_num and k_l follow the monotone rules documented in RiskConfig. Input scans follow the
project convention: float[180] metres, beam k at +2k deg CCW, already clipped to
[l_min, l_max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from crar_common import jit
from crar_common.risk.config import RiskConfig


@dataclass(frozen=True)
class RealRiskTerms:
    """The terms of eq. (5) for one scan (for logging and tests)."""

    mu_area: float  # occluded fraction of the disc, [0, 1)
    n_obst: int  # distinct obstacles found in the scan (before clipping)
    k_num: float  # eq. (6) weight used
    n_o: float  # eq. (6)
    min_l: float  # m, shortest ray
    k_l: float  # eq. (7) weight used (0 when min(l) >= l_crit)
    l_leng: float  # eq. (7)
    risk: float  # eq. (5), clipped to [0, risk_max]
    risk_norm: float  # risk / risk_max, [0, 1] (eq. 25)


def count_obstacles(scan: np.ndarray, cfg: RiskConfig) -> int:
    """Number of distinct obstacles in a scan (eq. 6's n_obst), unclipped.

    A beam hits when l < l_max - hit_eps. Beams k-1 and k (circular: 179 and 0 are neighbours)
    are the same obstacle when both hit and the Euclidean gap between their hit points is at
    most range_jump_abs + breakpoint_rel * min(l_k, l_{k-1}) (adaptive breakpoint detector,
    see RiskConfig). Each hit beam not joined to its predecessor starts an obstacle; a closed
    ring of joined hits (no start at all) is one obstacle.

    scan: float[N_l] metres. Returns an int >= 0.
    """
    ranges = np.asarray(scan)
    return _count_obstacles(ranges, ranges < (cfg.l_max - cfg.hit_eps), cfg)


@lru_cache(maxsize=16)
def _scan_consts(n_beams: int) -> tuple[np.ndarray, float]:
    """(prev_idx int[N_l] with prev_idx[k] = k-1 mod N_l, 2 * (1 - cos dphi))."""
    prev_idx = (np.arange(n_beams) - 1) % n_beams
    return prev_idx, 2.0 * (1.0 - math.cos(2.0 * math.pi / n_beams))


def _count_obstacles(ranges: np.ndarray, hit: np.ndarray, cfg: RiskConfig) -> int:
    prev_idx, two_one_minus_cos = _scan_consts(ranges.shape[0])
    prev = ranges[prev_idx]  # l_{k-1}, wrap-around at beam 0 (np.roll is ~10x slower)
    # squared gap between hit points k-1, k (law of cosines): (l_k - l_{k-1})^2 + 2(1-cos) l_k l_{k-1}
    d = ranges - prev
    gap2 = d * d + two_one_minus_cos * (ranges * prev)
    thr = cfg.range_jump_abs + cfg.breakpoint_rel * np.minimum(ranges, prev)
    joined = (gap2 <= thr * thr) & hit & hit[prev_idx]
    n = int(np.count_nonzero(hit & ~joined))
    if n == 0 and bool(hit.any()):
        n = 1  # every hit beam joined to its neighbour all the way round: one enclosing obstacle
    return n


def k_num_rule(n_obst: int, cfg: RiskConfig) -> float:
    """Dynamic weight of eq. (6): k_num_base * (1 + k_num_gain * (n - 1)), n clipped to
    [1, n_obst_max]; non-decreasing in n_obst."""
    n = min(max(n_obst, 1), cfg.n_obst_max)
    return cfg.k_num_base * (1.0 + cfg.k_num_gain * (n - 1))


def k_l_rule(min_l: float, cfg: RiskConfig) -> float:
    """Dynamic weight of eq. (7) for min(l) < l_crit: k_l_base * (1 + k_l_gain * (l_crit - m) /
    (l_crit - l_leng_floor)), m = max(min(l), l_leng_floor); non-increasing in min(l).
    Returns 0 when min(l) >= l_crit (eq. 7's second case)."""
    l_crit = cfg.l_crit
    if min_l >= l_crit:
        return 0.0
    m = max(min_l, cfg.l_leng_floor)
    return cfg.k_l_base * (1.0 + cfg.k_l_gain * (l_crit - m) / (l_crit - cfg.l_leng_floor))


def reach_term(min_l: float, cfg: RiskConfig) -> float:
    """The "reach" ramp of ``RiskConfig.l_leng_mode``: l_leng_max * (l_reach - m) / (l_reach -
    l_leng_floor) for m = max(min(l), l_leng_floor) < l_reach, else 0; non-increasing in min(l),
    l_leng_max at contact."""
    if min_l >= cfg.l_reach:
        return 0.0
    m = max(min_l, cfg.l_leng_floor)
    return cfg.l_leng_max * (cfg.l_reach - m) / (cfg.l_reach - cfg.l_leng_floor)


def _parts_numpy(scan: np.ndarray, cfg: RiskConfig) -> tuple[float, int, float]:
    """(mu_area, n_obst, min_l) with NumPy: the reference for ``jit.real_risk_parts``."""
    ranges = np.minimum(np.asarray(scan), cfg.l_max)
    l_max = cfg.l_max
    # eq. (5) mu_area: mean over the equal ray wedges of the occluded fraction 1 - (l/l_max)^2
    mu_area = 1.0 - float(np.dot(ranges, ranges)) / (ranges.size * l_max * l_max)
    # eq. (6)'s n_obst
    n_obst = _count_obstacles(ranges, ranges < (l_max - cfg.hit_eps), cfg)
    return mu_area, n_obst, float(ranges.min())


def _parts(scan: np.ndarray, cfg: RiskConfig) -> tuple[float, int, float]:
    """(mu_area, n_obst, min_l): compiled loops (``crar_common.jit``) unless they are off."""
    if not jit.ENABLED:
        return _parts_numpy(scan, cfg)
    ranges = np.asarray(scan)
    _, two_one_minus_cos = _scan_consts(ranges.shape[0])
    mu_area, n_obst, min_l = jit.real_risk_parts(ranges, float(cfg.l_max), float(cfg.hit_eps), two_one_minus_cos,
                                                 float(cfg.range_jump_abs), float(cfg.breakpoint_rel))
    return mu_area, int(n_obst), min_l


def scan_constant(n_beams: int) -> float:
    """2 (1 - cos dphi) of the obstacle count's law of cosines (eq. 6), for a compiled kernel."""
    return _scan_consts(n_beams)[1]


def _terms(scan: np.ndarray, cfg: RiskConfig) -> tuple[float, int, float, float, float, float, float]:
    return _terms_from_parts(*_parts(scan, cfg), cfg)


def _terms_from_parts(mu_area: float, n_obst: int, min_l: float,
                      cfg: RiskConfig) -> tuple[float, int, float, float, float, float, float]:
    # (mu_area, n_obst, min_l): eq. (5)'s mu_area, eq. (6)'s n_obst, min(l)
    # eq. (6): n_o = k_num * (n_obst - 1), n_obst clipped to [1, n_obst_max]
    n_c = min(max(n_obst, 1), cfg.n_obst_max)
    k_num = k_num_rule(n_c, cfg)
    n_o = k_num * (n_c - 1)
    # eq. (7): l_leng = k_l / min(l) under l_crit, min(l) floored at the body radius
    k_l = k_l_rule(min_l, cfg)
    l_leng = k_l / max(min_l, cfg.l_leng_floor) if k_l > 0.0 else 0.0
    if cfg.l_leng_mode == "reach":  # RiskConfig.l_leng_mode: the ramp out to l_reach, never under eq. (7)
        l_leng = max(l_leng, reach_term(min_l, cfg))
        k_l = l_leng * max(min_l, cfg.l_leng_floor)  # the weight that gives this l_leng in eq. (7)'s form
    return mu_area, n_obst, k_num, n_o, min_l, k_l, l_leng


def real_risk_terms(scan: np.ndarray, cfg: RiskConfig) -> RealRiskTerms:
    """All terms of eq. (5)-(7) for one scan (float[N_l] metres)."""
    mu_area, n_obst, k_num, n_o, min_l, k_l, l_leng = _terms(scan, cfg)
    risk = min(max(mu_area + l_leng + n_o, 0.0), cfg.risk_max)
    return RealRiskTerms(mu_area=mu_area, n_obst=n_obst, k_num=k_num, n_o=n_o, min_l=min_l,
                         k_l=k_l, l_leng=l_leng, risk=risk, risk_norm=risk / cfg.risk_max)


def compute_real_risk(scan: np.ndarray, cfg: RiskConfig) -> float:
    """risk^real of eq. (5), clipped to [0, risk_max] (dimensionless).

    scan: float[N_l] metres (beam k at +2k deg CCW), clipped to [l_min, l_max].
    """
    mu_area, _, _, n_o, _, _, l_leng = _terms(scan, cfg)
    return min(max(mu_area + l_leng + n_o, 0.0), cfg.risk_max)  # eq. (5)


def compute_real_risk_norm(scan: np.ndarray, cfg: RiskConfig) -> float:
    """risk^real / risk_max in [0, 1]: the normalisation of eq. (25)."""
    return compute_real_risk(scan, cfg) / cfg.risk_max


def real_risk_norm_from_parts(mu_area: float, n_obst: int, min_l: float, cfg: RiskConfig) -> float:
    """compute_real_risk_norm from eq. (5)-(7)'s scan parts (those of ``jit.observe``)."""
    _, _, _, n_o, _, _, l_leng = _terms_from_parts(mu_area, n_obst, min_l, cfg)
    return min(max(mu_area + l_leng + n_o, 0.0), cfg.risk_max) / cfg.risk_max  # eq. (5), (25)


def real_risk_norms_from_parts(parts: np.ndarray, cfg: RiskConfig) -> np.ndarray:
    """float64[n]: ``real_risk_norm_from_parts`` of each row (mu_area, n_obst, min_l) of
    float[n, 3], as elementwise float64 operations in the same order, so the same values
    (tests/test_real_risk_batch.py); one pass for a batch instead of a Python call per robot."""
    parts = np.asarray(parts, np.float64)
    mu_area, min_l = parts[:, 0], parts[:, 2]
    n_c = np.clip(parts[:, 1].astype(np.int64), 1, cfg.n_obst_max)  # eq. (6): n_obst clipped to [1, n_obst_max]
    n_o = cfg.k_num_base * (1.0 + cfg.k_num_gain * (n_c - 1)) * (n_c - 1)  # k_num_rule(n_c) * (n_c - 1)
    floor, l_crit = cfg.l_leng_floor, cfg.l_crit
    m = np.maximum(min_l, floor)
    k_l = np.where(min_l >= l_crit, 0.0, cfg.k_l_base * (1.0 + cfg.k_l_gain * (l_crit - m) / (l_crit - floor)))
    l_leng = np.where(k_l > 0.0, k_l / m, 0.0)  # eq. (7)
    if cfg.l_leng_mode == "reach":
        reach = np.where(min_l >= cfg.l_reach, 0.0, cfg.l_leng_max * (cfg.l_reach - m) / (cfg.l_reach - floor))
        l_leng = np.maximum(l_leng, reach)
    risk_max = cfg.risk_max
    return np.minimum(np.maximum(mu_area + l_leng + n_o, 0.0), risk_max) / risk_max  # eq. (5), (25)
