"""The compiled acting kernels (crar_common.jit) against their NumPy references.

Each kernel computes what the NumPy code computes; the tests feed both the same inputs, from
hand-built scans with known answers to random ones and recorded test env 2 frames, and compare:
the minimum-score path bit for bit (the same float64 sums in the same order), the score grid
and the real risk to float rounding, the predictor to float32 rounding (1e-6).
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from crar_common import jit
from crar_common.agents.config import PredictorConfig
from crar_common.agents.kernels import BatchRiskPredictor
from crar_common.agents.networks import RiskPredictorNet
from crar_common.risk import (
    compute_score_grid,
    correction,
    measurement,
    min_score_path,
    real_risk,
    real_risk_terms,
)
from crar_common.risk.config import RiskConfig

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="compiled kernels off (CRAR_JIT=0 or no numba)")

CFG = RiskConfig()


def scans(n: int, seed: int = 0) -> list[np.ndarray]:
    """Random scans with runs of hits and of free beams, clipped as the LiDAR clips them."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        s = np.full(CFG.n_beams, CFG.l_max, np.float32)
        for _ in range(rng.integers(0, 6)):  # obstacles: arcs of hit beams
            a, w = rng.integers(0, CFG.n_beams), rng.integers(1, 40)
            s[(a + np.arange(w)) % CFG.n_beams] = rng.uniform(0.2, 3.4) + rng.normal(0, 0.05, w)
        out.append(np.clip(s, 0.12, CFG.l_max).astype(np.float32))
    return out


def test_real_risk_parts_equal_numpy_and_hand_counts() -> None:
    # hand-made: a free scan (no obstacle), one arc, two arcs apart, a closed ring
    free = np.full(180, CFG.l_max, np.float32)
    one = free.copy()
    one[10:20] = 1.0
    two = one.copy()
    two[100:105] = 2.0
    ring = np.full(180, 1.5, np.float32)
    for scan, n_obst in ((free, 0), (one, 1), (two, 2), (ring, 1)):
        mu, n, min_l = real_risk._parts(scan, CFG)
        assert n == n_obst
        assert min_l == pytest.approx(float(scan.min()))
        assert mu == pytest.approx(1.0 - float(np.mean(np.minimum(scan, CFG.l_max) ** 2)) / CFG.l_max**2, abs=1e-6)
    for scan in scans(300):
        mu, n, min_l = real_risk._parts(scan, CFG)
        mu_np, n_np, min_np = real_risk._parts_numpy(scan, CFG)
        assert n == n_np and min_l == min_np
        assert mu == pytest.approx(mu_np, abs=1e-6)  # NumPy sums the float32 squares in float32


def test_score_grid_equals_numpy() -> None:
    rng = np.random.default_rng(1)
    for scan in scans(200, seed=1):
        phi = float(rng.uniform(-math.pi, math.pi))
        got = compute_score_grid(scan, phi, CFG)
        want = measurement._score_grid_numpy(scan, phi, CFG)
        assert got.dtype == np.float32 and got.shape == (CFG.layer, CFG.part)
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
    # a free scan with the goal straight ahead: only Psi_angle (eq. 10) and the area term of
    # the outer rings are left; column 0 (ahead) scores lowest in every ring
    free = np.full(180, CFG.l_max, np.float32)
    grid = compute_score_grid(free, 0.0, CFG)
    assert (grid.argmin(axis=1) == 0).all()


def test_min_score_path_equals_numpy_bit_for_bit() -> None:
    rng = np.random.default_rng(2)
    saved = jit.ENABLED
    for k in range(300):
        if k % 3 == 0:  # ties everywhere: a constant grid, then few distinct values
            score = np.full((CFG.layer, CFG.part), 1.0, np.float32)
        elif k % 3 == 1:
            score = rng.integers(0, 3, (CFG.layer, CFG.part)).astype(np.float32)
        else:
            score = rng.random((CFG.layer, CFG.part), np.float32) * 3
        for max_jump, j_r in ((2, 0), (0, 3), (1, 19), (9, 7)):
            cols, total = min_score_path(score, max_jump, j_r, CFG.tie_tol)
            try:
                jit.ENABLED = False
                cols_np, total_np = correction.min_score_path(score, max_jump, j_r, CFG.tie_tol)
            finally:
                jit.ENABLED = saved
            assert cols.tolist() == cols_np.tolist() and total == total_np
    # hand-checked: a free corridor in column 5, walls elsewhere, max_jump 2 from j_r = 0
    score = np.full((5, 20), 3.0, np.float32)
    score[:, 5] = 0.0
    score[0, 2] = 0.0
    score[1, 4] = 0.0
    cols, total = min_score_path(score, 2, 0, CFG.tie_tol)
    assert cols.tolist() == [2, 4, 5, 5, 5] and total == 0.0


@pytest.mark.parametrize("circular", [True, False])
def test_predictor_kernel_equals_numpy_and_torch(circular: bool) -> None:
    import torch

    torch.manual_seed(0)
    net = RiskPredictorNet(PredictorConfig(conv_circular_pad=circular))
    with torch.no_grad():  # larger weights than the init, so that every layer matters
        for p in net.parameters():
            p.mul_(3.0)
    pred = BatchRiskPredictor(net)
    assert pred._jit_args is not None
    rng = np.random.default_rng(3)
    s = rng.uniform(0.12, 4.0, (7, 3, 180)).astype(np.float32)
    f = rng.uniform(-1, 1, (7, 6)).astype(np.float32)
    got = pred.batch(s, f)
    np.testing.assert_allclose(got, pred.batch_numpy(s, f), rtol=0, atol=1e-6)
    with torch.no_grad():
        want = net(torch.from_numpy(s), torch.from_numpy(f)).clamp(0, 1).numpy()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    assert ((got > 0) & (got < 1)).any()  # not all clipped: the comparison sees real values
    # one sample alone gives what it gives in a batch, bit for bit (a loop per sample)
    np.testing.assert_array_equal(pred.batch(s[3:4], f[3:4]), got[3:4])


def test_predictor_of_another_shape_runs_numpy() -> None:
    net = RiskPredictorNet(PredictorConfig(conv_channels=(4, 8, 8)))
    pred = BatchRiskPredictor(net)
    assert pred._jit_args is None
    s = np.full((1, 3, 180), 2.0, np.float32)
    np.testing.assert_array_equal(pred.batch(s, np.zeros((1, 6), np.float32)),
                                  pred.batch_numpy(s, np.zeros((1, 6), np.float32)))


def test_real_risk_terms_unchanged_by_the_kernel() -> None:
    scan = np.full(180, CFG.l_max, np.float32)
    scan[0:5] = 0.5  # one obstacle at 0.5 m, under l_crit
    t = real_risk_terms(scan, CFG)
    assert t.n_obst == 1 and t.min_l == pytest.approx(0.5) and t.l_leng > 0


def test_crar_jit_0_turns_the_kernels_off() -> None:
    env = dict(os.environ, CRAR_JIT="0")
    code = ("from crar_common import jit; from crar_common.agents.kernels import BatchRiskPredictor;"
            "from crar_common.agents.networks import RiskPredictorNet;"
            "from crar_common.agents.config import PredictorConfig;"
            "print(jit.ENABLED, BatchRiskPredictor(RiskPredictorNet(PredictorConfig()))._jit_args is None)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


def test_configs_are_dataclasses_for_the_geometry_cache() -> None:
    # the kernels' geometry comes from measurement._geometry's lru_cache keyed by the config
    other = dataclasses.replace(CFG, layer=4)
    assert compute_score_grid(np.full(180, 1.0, np.float32), 0.0, other).shape == (4, CFG.part)


def test_a_kernel_without_a_writable_cache_still_compiles(monkeypatch, caplog) -> None:
    import numba

    real = numba.njit

    def njit(*args, cache=False, **kw):
        if cache:  # what numba raises when neither the package nor the user cache is writable
            raise RuntimeError("cannot cache function 'f': no locator available for file 'f.py'")
        return real(*args, cache=cache, **kw)

    monkeypatch.setattr(numba, "njit", njit)

    def add_one(x):
        return x + 1.0

    k = jit._Kernel(add_one)
    with caplog.at_level("WARNING", logger="crar_common.jit"):
        assert k(1.5) == 2.5
    assert "without its disk cache" in caplog.text


@pytest.mark.parametrize("pool", ["mean", "min"])
def test_observe_kernel_equals_the_numpy_steps_bit_for_bit(pool: str) -> None:
    """jit.observe (through acting.core._observe_compiled) against clip_scan, build_observations,
    robot_features and compute_real_risk_norm, robot by robot: raw scans below l_min, above l_max,
    inf; bearings beyond +-pi; speeds beyond the limits; a batch of 7 and a batch of 1; sectors
    pooled by their mean (eq. 3) and by their minimum."""
    from crar_common.acting.core import _observe_compiled
    from crar_common.acting.observation import (
        SensorInput,
        build_observations,
        clip_scan,
        robot_features,
    )
    from crar_common.risk.real_risk import compute_real_risk_norm
    from crar_common.run_config import build_config

    cfg = build_config("crar", {"env": {"robot": {"sector_pool": pool}}})
    robot = cfg.env.robot
    assert robot.sector_pool == pool
    rng = np.random.default_rng(5)
    raw = np.stack([s + rng.normal(0, 0.2, s.shape).astype(np.float32) for s in scans(7, seed=3)])
    raw[0, :5] = [0.0, -1.0, 0.05, np.inf, 9.0]
    raw[1, 7] = raw[1].min() - 0.01  # a unique nearest beam
    raw[2, :] = raw[2, 40]  # ties: argmin takes the first
    inputs = [SensorInput(raw[i], float(rng.uniform(0, 20)), float(rng.uniform(-12, 12)), float(rng.uniform(-1, 2)),
                          float(rng.uniform(-3, 3))) for i in range(7)]
    inputs[3] = SensorInput(raw[3], 0.0, math.pi, 0.0, 0.0)  # phi = pi wraps to -pi
    inputs[4] = SensorInput(raw[4], 100.0, -math.pi, robot.v_max, -robot.omega_max)

    class P:  # the two fields _observe_compiled reads
        pass

    params = P()
    params.cfg, params.rho_max = cfg, 7.5
    for batch in ([1], list(range(7))):
        got_scans, got_obs, got_feats, got_risk = _observe_compiled(params, raw[batch], [inputs[i] for i in batch])
        want_scans = clip_scan(raw[batch], robot)
        want_obs = build_observations(want_scans, [inputs[i].rho for i in batch], [inputs[i].phi for i in batch],
                                      [inputs[i].v for i in batch], [inputs[i].omega for i in batch], robot, 7.5)
        np.testing.assert_array_equal(got_scans, want_scans)
        assert got_obs.tobytes() == want_obs.tobytes()  # bit for bit, the zero risk slot too
        for k in range(len(batch)):
            assert got_feats[k].tobytes() == robot_features(want_obs[k], want_scans[k], robot.l_max).tobytes()
            assert got_risk[k] == compute_real_risk_norm(want_scans[k], cfg.risk)
    # by hand: robot 3 (rho 0, phi = pi, standing) -> rho' 0, phi' -1, v' 0, omega' 0, risk' 0;
    # robot 4 (rho 100, phi -pi, full speed ahead, full turn right) -> 1, -1, 1, -1
    assert got_obs[3, -5:].tolist() == [0.0, -1.0, 0.0, 0.0, 0.0]
    assert got_obs[4, -5:].tolist() == [1.0, -1.0, 1.0, -1.0, 0.0]
    assert got_scans[0, :5].tolist() == [np.float32(robot.l_min)] * 3 + [robot.l_max] * 2
    assert got_feats[2, 4] == np.float32(got_scans[2, 0] / robot.l_max) and got_feats[2, 5] == 0.0  # beam 0: ahead
    assert 0.0 < got_risk[0] <= 1.0


@pytest.mark.parametrize("radius", [0.2, 0.05, 1.0])
def test_body_free_kernel_equals_numpy_bit_for_bit(radius: float) -> None:
    """The shield's body-free scan: random scans, returns inside the radius, a wall at 0.3 m all
    round, and 90 and 7 beams (where the per-return window covers the whole circle)."""
    rng = np.random.default_rng(3)
    cases = scans(40, seed=3) + [np.full(180, 0.3), np.full(180, 0.1), rng.uniform(0.01, 3.5, 90),
                                 rng.uniform(0.01, 3.5, 7), np.full(180, 3.5)]
    for s in cases:
        s64 = np.asarray(s, np.float64)
        cos, sin = measurement._relative_bearings(len(s64))
        want = measurement._body_free_numpy(s64, cos, sin, radius, 3.5, 1e-3)
        got = measurement.body_free_scan(s, radius, 3.5)
        assert np.array_equal(got, want)
    # a return 1 m straight ahead blocks straight ahead at 1 - R (by hand), and nothing 90 deg off
    s = np.full(180, 3.5)
    s[0] = 1.0
    got = measurement.body_free_scan(s, radius, 3.5)
    assert got[0] == pytest.approx(1.0 - radius, abs=1e-12)
    assert got[45] == 3.5
