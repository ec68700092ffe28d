"""Compiled acting kernels (target: the risk modules of one control step in at most 0.15 ms).

One control step of CRAR builds the observation (eq. 3, 20-24) and the predictor's robot features,
runs the real risk (eq. 5-7), the risk predictor's forward (Fig. 2), the score grid (eq. 8-10)
on the body-free scan (the disc's free length per beam) and the minimum-score path (eq. 11-12)
on one robot's data: arrays of 3-900 numbers, for which NumPy's per-call cost (about 2-5 us a
call, some 150 calls) is most of the time. These are the same computations as plain loops, compiled by numba (LLVM) once per
machine and cached beside this file (``cache=True``; a process that finds the cache loads it in
milliseconds). Hand-written rather than a library: no library computes these equations.

The NumPy implementations stay the reference: every kernel here is tested against them
(``tests/test_jit.py``), and ``CRAR_JIT=0`` in the environment makes every acting path use them
instead (for example to replay bit for bit an evaluation recorded before the kernels came in on 2026-12-18; the
compiled kernels sum in another order, so values differ in the last bits of a float32 and a
few of 100 chaotic episodes may end differently). Kernels never allocate per sample beyond
small work arrays and release the GIL (``nogil``).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import time

import numpy as np

log = logging.getLogger(__name__)

# numba is a dependency (pyproject); without it (or with CRAR_JIT=0) the NumPy reference paths run.
# It is imported on the first kernel call, not here: `crar alive` and the risk modules' importers
# do not pay for it.
ENABLED = (importlib.util.find_spec("numba") is not None
           and os.environ.get("CRAR_JIT", "1").strip().lower() not in ("0", "false", "no", "off"))


class _Kernel:
    """A loop function compiled by numba on its first call (``cache=True``: from the on-disk
    cache when one fits this machine), then called directly."""

    __slots__ = ("fn", "options", "helpers", "compiled", "namespace")

    def __init__(self, fn, helpers: tuple[str, ...] = (), namespace: dict | None = None, **options) -> None:
        self.fn, self.options, self.helpers, self.compiled = fn, options, helpers, None
        self.namespace = globals() if namespace is None else namespace  # where the helpers are named

    def __call__(self, *args):
        c = self.compiled
        if c is None:
            import numba  # lazy: 0.45 s, paid only by a process that runs a compiled kernel (measured)

            ns = self.namespace
            for name in self.helpers:  # loop functions it calls: compiled first, under the same name
                helper = ns[name]
                if not isinstance(helper, numba.core.registry.CPUDispatcher):
                    ns[name] = _compile(numba, helper, self.options)
            c = self.compiled = _compile(numba, self.fn, self.options)
        return c(*args)


def _compile(numba, fn, options):
    # error_model "numpy": a float division by zero gives inf / nan as the NumPy references do,
    # instead of a check per division that raises; the predictor's forward was 57 -> 49 us a call
    # for it (a 2-core AMD EPYC with AVX2, 2026-12-18, beside two training runs), its values bit
    # for bit the same
    options = {"error_model": "numpy", **options}
    try:
        return numba.njit(cache=True, nogil=True, **options)(fn)
    except RuntimeError as e:  # no writable cache (a read-only install and home): compile per process
        log.warning("acting kernel %s compiles without its disk cache: %s", fn.__name__, e)
        return numba.njit(cache=False, nogil=True, **options)(fn)


def _njit(fn, helpers: tuple[str, ...] = (), **options) -> _Kernel:
    return _Kernel(fn, helpers, **options)


def kernel(fn, helpers: tuple[str, ...] = (), module: dict | None = None, **options) -> _Kernel:
    """A loop function of another module compiled as these kernels are (numba, ``cache=True``,
    ``nogil``, on its first call); ``helpers``: the loop functions it calls, named in ``module``
    (that module's ``globals()``)."""
    return _Kernel(fn, helpers, module, **options)


# ------------------------------------------------------------------ real risk, eq. (5)-(7)
def _real_risk_parts(ranges, l_max, hit_eps, two_one_minus_cos, range_jump_abs, breakpoint_rel):
    """(mu_area, n_obst, min_l) of one scan: the loops of real_risk._terms / _count_obstacles."""
    n = ranges.shape[0]
    ss = 0.0
    min_l = np.inf
    for k in range(n):
        r = min(float(ranges[k]), l_max)
        ss += r * r
        if r < min_l:
            min_l = r
    mu_area = 1.0 - ss / (n * l_max * l_max)  # eq. (5)'s occluded fraction
    thr_hit = l_max - hit_eps
    starts = 0
    any_hit = False
    for k in range(n):
        r = min(float(ranges[k]), l_max)
        p = min(float(ranges[k - 1]), l_max)  # k - 1 = -1 wraps to the last beam
        hit = r < thr_hit
        if not hit:
            continue
        any_hit = True
        d = r - p
        gap2 = d * d + two_one_minus_cos * (r * p)
        thr = range_jump_abs + breakpoint_rel * min(r, p)
        joined = gap2 <= thr * thr and p < thr_hit
        if not joined:
            starts += 1
    if starts == 0 and any_hit:
        starts = 1  # a closed ring of joined hits: one enclosing obstacle (eq. 6)
    return mu_area, starts, min_l


real_risk_parts = _njit(_real_risk_parts)


# ------------------------------------------------------------------ observation, eq. (3), (20)-(24)
def _observe(raw, l_min, l_max, n_alpha, pool_min, scalars, rho_max, v_max, omega_max, slots, bearings,
             risk_l_max, hit_eps, two_one_minus_cos, range_jump_abs, breakpoint_rel, scans, obs, feats, parts):
    """acting.core.observe_batch's per-robot NumPy steps as one pass per robot, in the same
    float32 / float64 operations (bit for bit): observation.clip_scan, build_observations (the
    risk slot left 0), robot_features and real_risk._parts. raw float32[B, N_l]; scalars
    float64[B, 4] (rho, phi, v, omega); slots int64[4] (RHO, PHI, V, OMEGA as indices); out:
    scans float32[B, N_l], obs float32[B, obs_dim] (zeroed here), feats float32[B, 6],
    parts float64[B, 3] (mu_area, n_obst, min_l)."""
    n, n_l = raw.shape
    lo, hi = np.float32(l_min), np.float32(l_max)
    div = np.float32(n_alpha)
    pi = math.pi
    for b in range(n):
        k_min = 0
        for k in range(n_l):  # np.maximum then np.minimum: NaN stays NaN
            x = raw[b, k]
            x = lo if x < lo else x
            x = hi if x > hi else x
            scans[b, k] = x
            m = scans[b, k_min]
            if m == m and (x != x or x < m):  # np.argmin: the first minimum, the first NaN if any
                k_min = k
        for j in range(obs.shape[1]):
            obs[b, j] = np.float32(0.0)
        for j in range(n_l // n_alpha):
            if pool_min:  # RobotConfig.sector_pool "min": np.minimum.reduce (NaN wins)
                m = scans[b, j * n_alpha]
                for a in range(1, n_alpha):
                    x = scans[b, j * n_alpha + a]
                    if x != x or x < m:
                        m = x
            else:  # eq. (3): np.add.reduce sums n_alpha < 8 values in order from -0.0
                acc = np.float32(-0.0)
                for a in range(n_alpha):
                    acc += scans[b, j * n_alpha + a]
                m = acc / div
            m = hi if m > hi else m
            obs[b, j] = m / hi  # eq. (22)
        rho, phi, v, omega = scalars[b, 0], scalars[b, 1], scalars[b, 2], scalars[b, 3]
        obs[b, slots[0]] = min(1.0, rho / rho_max)  # eq. (22)
        if not (-pi <= phi < pi):  # observation.wrap_angle
            phi = (phi + pi) % (2.0 * pi) - pi
        obs[b, slots[1]] = phi / pi  # eq. (23)
        obs[b, slots[2]] = min(max(v / v_max, 0.0), 1.0)  # eq. (24)
        obs[b, slots[3]] = min(max(omega / omega_max, -1.0), 1.0)
        feats[b, 0] = obs[b, slots[2]]  # observation.robot_features
        feats[b, 1] = obs[b, slots[3]]
        feats[b, 2] = obs[b, slots[0]]
        feats[b, 3] = obs[b, slots[1]]
        feats[b, 4] = scans[b, k_min] / hi
        feats[b, 5] = bearings[k_min] / pi
        mu_area, n_obst, min_l = _real_risk_parts(scans[b], risk_l_max, hit_eps, two_one_minus_cos, range_jump_abs,
                                                  breakpoint_rel)
        parts[b, 0] = mu_area
        parts[b, 1] = n_obst
        parts[b, 2] = min_l


observe = _njit(_observe, helpers=("_real_risk_parts",))


# ------------------------------------------------------------------ score grid, eq. (8)-(10)
def _score_grid(scan, goal_bearing, idx, r_lo, r_hi, k0, k1, k2, k3, u0, w_angle, out):
    """measurement.compute_score_grid's fused form as loops: out float32[layer, part]."""
    layer, part = out.shape
    n_l = idx.shape[1]
    g = goal_bearing * (1.0 / math.pi)
    for j in range(part):
        ang = abs((u0[j] - g) % 2.0 - 1.0)  # eq. (10)
        for i in range(layer):
            lo, hi = r_lo[i], r_hi[i]
            min_c = np.inf
            acc = 0.0
            for h in range(n_l):
                c = min(max(float(scan[idx[j, h]]), lo), hi)
                if c < min_c:
                    min_c = c
                acc += c * (k3[i] * c + k2)
            out[i, j] = k0[i] + k1 * min_c + acc + w_angle * ang


score_grid = _njit(_score_grid)


# ------------------------------------------------------------------ min-score path, eq. (11)-(12)
def _min_score_path(s, nb, first, pref, pref_len, tie_tol, cols):
    """correction.min_score_path's DP and walk as loops; returns the path's total."""
    layer, part = s.shape
    g = np.empty((layer, part))
    for j in range(part):
        g[layer - 1, j] = s[layer - 1, j]
    for i in range(layer - 2, -1, -1):  # g[i, j] = s[i, j] + min_{|d| <= m} g[i+1, j+d]
        for j in range(part):
            m = np.inf
            for w in range(nb.shape[1]):
                v = g[i + 1, nb[j, w]]
                if v < m:
                    m = v
            g[i, j] = s[i, j] + m
    best = np.inf
    for j in range(part):
        if g[0, j] < best:
            best = g[0, j]
    best += tie_tol
    j = first[0]
    for c in first:
        if g[0, c] <= best:
            j = c
            break
    cols[0] = j
    total = s[0, j]
    for i in range(1, layer):
        best = np.inf
        for w in range(pref_len[j]):
            v = g[i, pref[j, w]]
            if v < best:
                best = v
        best += tie_tol
        nxt = pref[j, 0]
        for w in range(pref_len[j]):
            c = pref[j, w]
            if g[i, c] <= best:
                nxt = c
                break
        j = nxt
        cols[i] = j
        total += s[i, j]
    return total


min_score_path = _njit(_min_score_path)


# ------------------------------------------------------------------ the body's free scan (the shield's grid)
def _body_free(scan, cos, sin, r2, radius, thr_hit, out):
    """measurement.body_free_scan as loops: out[k] = max(min(scan[k], min over the returns h
    (scan[h] < thr_hit) with |d| < radius and s > 0 of s - sqrt(max(r2 - d^2, 0))), 0), where
    s = scan[h] cos[k, h], d = scan[h] sin[k, h]; the same float64 operations, so the same values.
    A return h farther than the radius can only block the directions within asin(radius / l_h)
    of its own (|d| < radius with s > 0): those are the only k visited for it, with two beams of
    margin (a minimum does not depend on the order it is taken in)."""
    n = scan.shape[0]
    step = 2.0 * math.pi / n
    for k in range(n):
        out[k] = np.inf
    for h in range(n):
        lh = scan[h]
        if not lh < thr_hit:
            continue
        w = n  # every direction
        if lh > radius:
            w = int(math.asin(radius / lh) / step) + 2
        if 2 * w + 1 >= n:
            lo, hi = 0, n
        else:
            lo, hi = h - w, h + w + 1
        for kk in range(lo, hi):
            k = kk % n
            d = lh * sin[k, h]
            if not abs(d) < radius:
                continue
            sd = lh * cos[k, h]
            if not sd > 0.0:
                continue
            val = sd - math.sqrt(max(r2 - d * d, 0.0))
            if val < out[k]:
                out[k] = val
    for k in range(n):
        out[k] = max(min(scan[k], out[k]), 0.0)


body_free = _njit(_body_free)


# ------------------------------------------------------------------ risk predictor, Fig. 2
def conv_relu(h, idx, w, b, out):
    """One Conv1d + ReLU over positions: out[o, co] = relu(b[co] + sum_{t, ci} h[idx[o, t], ci]
    w[t * C_in + ci, co]); h float32[L_in (+1 zero row), C_in], out float32[>= L_out, C_out]."""
    l_out, k = idx.shape
    c_in, c_out = h.shape[1], w.shape[1]
    for o in range(l_out):
        for co in range(c_out):
            out[o, co] = b[co]
        for t in range(k):
            src = idx[o, t]
            for ci in range(c_in):
                x = h[src, ci]
                row = t * c_in + ci
                for co in range(c_out):
                    out[o, co] += x * w[row, co]
        for co in range(c_out):
            out[o, co] = max(out[o, co], np.float32(0.0))


def _predict(scans, feats, inv_l_max, idx1, w1, b1, idx2, w2, b2, gate_w, gate_b, pool,
             scan_w, scan_b, r1w, r1b, r2w, r2b, fuse_w, fuse_b, head_w, head_b, out):
    """BatchRiskPredictor.batch as loops, sample by sample (two convolutions, two robot layers):
    scans float32[B, F, L] metres, feats float32[B, 6] -> out float32[B, 3] in [0, 1].
    Convolution i reads input positions idx_i[o, t] (padding folded in: circular indices wrap,
    zero padding points at an extra zero row); weights are [tap * C_in + c, C_out]."""
    n_b, n_f, n_len = scans.shape
    l1 = idx1.shape[0]
    l2 = idx2.shape[0]
    c1, c2 = w1.shape[1], w2.shape[1]
    lp = l2 // pool
    h0 = np.zeros((n_len + 1, n_f), np.float32)  # [position, channel]; last row: zero padding
    h1 = np.zeros((l1 + 1, c1), np.float32)
    h2 = np.empty((l2, c2), np.float32)
    flat = np.empty(lp * c2, np.float32)
    s = np.empty(scan_b.shape[0], np.float32)
    r1 = np.empty(r1b.shape[0], np.float32)
    r2 = np.empty(r2b.shape[0], np.float32)
    z = np.empty(fuse_b.shape[0], np.float32)
    gate = np.empty(c2, np.float32)
    n_s = s.shape[0]
    for b in range(n_b):
        for f in range(n_f):
            for p in range(n_len):
                h0[p, f] = min(max(scans[b, f, p] * inv_l_max, np.float32(0.0)), np.float32(1.0))
        conv_relu(h0, idx1, w1, b1, h1)  # conv 1 + ReLU
        conv_relu(h1, idx2, w2, b2, h2)  # conv 2 + ReLU
        for o in range(lp * pool):  # attention: h * sigmoid(gate(h)), then the max pool
            for co in range(c2):
                gate[co] = gate_b[co]
            for ci in range(c2):
                x = h2[o, ci]
                for co in range(c2):
                    gate[co] += x * gate_w[ci, co]
            for co in range(c2):
                v = h2[o, co] / (np.float32(1.0) + np.exp(-gate[co]))
                q = (o // pool) * c2 + co
                if o % pool == 0 or v > flat[q]:
                    flat[q] = v
        for j in range(n_s):
            s[j] = scan_b[j]
        for i in range(lp * c2):
            x = flat[i]
            for j in range(n_s):
                s[j] += x * scan_w[i, j]
        for j in range(r1.shape[0]):
            acc = r1b[j]
            for i in range(feats.shape[1]):
                acc += feats[b, i] * r1w[i, j]
            r1[j] = max(acc, np.float32(0.0))
        for j in range(r2.shape[0]):
            r2[j] = r2b[j]
        for i in range(r1.shape[0]):
            x = r1[i]
            for j in range(r2.shape[0]):
                r2[j] += x * r2w[i, j]
        for j in range(z.shape[0]):
            z[j] = fuse_b[j]
        for i in range(n_s):
            x = max(s[i], np.float32(0.0))
            for j in range(z.shape[0]):
                z[j] += x * fuse_w[i, j]
        for i in range(r2.shape[0]):
            x = max(r2[i], np.float32(0.0))
            for j in range(z.shape[0]):
                z[j] += x * fuse_w[n_s + i, j]
        for j in range(out.shape[1]):
            acc = head_b[j]
            for i in range(z.shape[0]):
                acc += max(z[i], np.float32(0.0)) * head_w[i, j]
            out[b, j] = min(max(acc, np.float32(0.0)), np.float32(1.0))


# strict IEEE order (no fastmath): allowing reassociation, so that LLVM may vectorise the dot
# products, gained nothing measurable on a 2-core AMD EPYC with AVX2
# (67 GFLOP/s for a 1024^3 matmul), 2026-12-18 (52.5 -> 53.8 us a call)
predict = _njit(_predict, helpers=("conv_relu",))


_warm = False


def warm_up() -> float:
    """Compile (or load from the cache) every kernel on tiny inputs, once per process; returns
    the seconds taken (0 after the first call). ``ActingParams`` calls it, so a robot's first
    step is not the slow one (about 6 s to compile on the 2-core dev VM, 0.6 s from the cache)."""
    global _warm
    if not ENABLED or _warm:
        return 0.0
    _warm = True

    t0 = time.perf_counter()
    scan = np.full(8, 2.0, np.float32)
    real_risk_parts(scan, 3.5, 1e-3, 0.1, 0.1, 0.1)
    idx = np.zeros((2, 3), np.int64)
    vec = np.zeros(2)
    score_grid(scan, 0.1, idx, vec, vec + 1.0, vec, 0.1, 0.1, vec, vec, 1.0, np.empty((2, 2), np.float32))
    s = np.zeros((2, 2))
    nb = np.zeros((2, 1), np.int64)
    min_score_path(s, nb, np.arange(2), nb, np.ones(2, np.int64), 1e-6, np.empty(2, np.int64))
    body_free(np.full(4, 1.0), np.ones((4, 4)), np.zeros((4, 4)), 0.04, 0.2, 3.0, np.empty(4))
    f = np.float32
    raw = np.full((1, 6), 2.0, f)
    observe(raw, 0.1, 3.5, 3, False, np.zeros((1, 4)), 1.0, 1.0, 1.0, np.arange(4), np.zeros(6), 3.5, 1e-3, 0.1,
            0.1, 0.1, np.empty((1, 6), f), np.empty((1, 7), f), np.empty((1, 6), f), np.empty((1, 3)))
    w = np.zeros((2, 2), f)
    bias = np.zeros(2, f)
    predict(np.zeros((1, 1, 2), f), np.zeros((1, 2), f), f(1.0), nb, w[:1], bias, nb, w, bias, w, bias, 1,
            w, bias, w, bias, w, bias, np.zeros((4, 2), f), bias, w, bias, np.empty((1, 2), f))
    took = time.perf_counter() - t0
    log.debug("compiled acting kernels ready in %.2f s", took)
    return took
