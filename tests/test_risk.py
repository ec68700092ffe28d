"""Tests of crar_common.risk (eq. 5-19, Algorithm 1, eq. 25). Expected values are worked out
by hand in the comments, with the defaults of RiskConfig:
  l_max 3.5, l_crit 0.6, floor 0.2, k_l = 0.3 (1 + (0.6 - m) / 0.4), k_num = 0.05 (1 + 0.1 (n-1)),
  n_obst_max 11 -> risk_max = 1 + 0.3*2/0.2 + 0.05*2*10 = 1 + 3 + 1 = 5;
  rings of 0.7 m; column j centred at -18 j deg; theta_bar = pi/10; k_s 0.05, k_p 0.2.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest

from crar_common.config import from_dict, to_dict
from crar_common.risk import (
    RiskConfig,
    RiskCorrector,
    column_beams,
    compute_real_risk,
    compute_real_risk_norm,
    compute_score_grid,
    corrected_action,
    count_obstacles,
    k_l_rule,
    k_num_rule,
    layer_turns,
    min_score_path,
    real_risk_terms,
    score_terms,
    state_risk,
    wrapped_column_offset,
)

CFG = RiskConfig()
L_MAX = 3.5
TB = math.pi / 10  # theta_bar


def empty_scan() -> np.ndarray:
    return np.full(180, L_MAX, dtype=np.float32)


# ------------------------------------------------------------------------------------ config


def test_config_derived_values():
    assert CFG.l_crit == pytest.approx(0.6)
    assert CFG.n_l == 9
    assert CFG.theta_bar == pytest.approx(TB)
    assert CFG.ring_width == pytest.approx(0.7)
    assert CFG.l_leng_max == pytest.approx(3.0)  # 0.3 * 2 / 0.2
    assert CFG.n_o_max == pytest.approx(1.0)  # 0.05 * (1 + 0.1*10) * 10
    assert CFG.risk_max == pytest.approx(5.0)


def test_config_frozen_and_round_trip():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CFG.k_risk = 0.9  # type: ignore[misc]
    cfg = dataclasses.replace(CFG, max_jump=3)
    assert from_dict(RiskConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg
    with pytest.raises(ValueError):
        RiskConfig(part=18)  # 180 / 18 = 10 beams per sector: not centred on a beam


# ------------------------------------------------------------------------------- real risk


def test_real_risk_empty_scan_is_zero():
    t = real_risk_terms(empty_scan(), CFG)
    assert (t.mu_area, t.n_obst, t.n_o, t.l_leng, t.risk) == (0.0, 0, 0.0, 0.0, 0.0)
    assert compute_real_risk(empty_scan(), CFG) == 0.0
    assert compute_real_risk_norm(empty_scan(), CFG) == 0.0


def test_real_risk_far_wall_segment():
    # 10 beams at 1.0 m: n_obst = 1 -> n_o = 0; min(l) = 1.0 >= 0.6 -> l_leng = 0;
    # mu = 10 * (1 - (1/3.5)^2) / 180 = 10 * 0.9183673 / 180 = 0.0510204
    s = empty_scan()
    s[0:10] = 1.0
    t = real_risk_terms(s, CFG)
    assert t.n_obst == 1
    assert t.n_o == 0.0
    assert t.l_leng == 0.0
    assert t.mu_area == pytest.approx(0.0510204, abs=1e-6)
    assert compute_real_risk(s, CFG) == pytest.approx(0.0510204, abs=1e-6)


def test_real_risk_near_wall_segment():
    # 10 beams at 0.5 m: mu = 10 * (1 - 1/49) / 180 = 0.0544218
    # k_l = 0.3 * (1 + (0.6 - 0.5) / 0.4) = 0.375, l_leng = 0.375 / 0.5 = 0.75
    # risk = 0.8044218, risk' = 0.8044218 / 5 = 0.1608844
    s = empty_scan()
    s[0:10] = 0.5
    t = real_risk_terms(s, CFG)
    assert t.k_l == pytest.approx(0.375)
    assert t.l_leng == pytest.approx(0.75)
    assert t.mu_area == pytest.approx(0.0544218, abs=1e-6)
    assert compute_real_risk(s, CFG) == pytest.approx(0.8044218, abs=1e-6)
    assert compute_real_risk_norm(s, CFG) == pytest.approx(0.1608844, abs=1e-6)


def test_real_risk_two_obstacles_and_contact():
    # two segments of 5 beams at 0.3 m, far apart: n_obst 2 -> n_o = 0.05 * 1.1 * 1 = 0.055
    # k_l = 0.3 * (1 + 0.3/0.4) = 0.525, l_leng = 0.525 / 0.3 = 1.75
    # mu = 10 * (1 - (0.3/3.5)^2) / 180 = 10 * (1 - 0.0073469) / 180 = 0.0551474
    s = empty_scan()
    s[0:5] = 0.3
    s[90:95] = 0.3
    t = real_risk_terms(s, CFG)
    assert t.n_obst == 2
    assert t.n_o == pytest.approx(0.055)
    assert t.l_leng == pytest.approx(1.75)
    assert t.risk == pytest.approx(0.055 + 1.75 + 0.0551474, abs=1e-6)
    # under the floor (0.15 < 0.2): k_l = 0.6, l_leng = 0.6 / 0.2 = 3.0 = l_leng_max
    s[0] = 0.15
    assert real_risk_terms(s, CFG).l_leng == pytest.approx(3.0)


def test_real_risk_bounded_by_risk_max():
    # everything at l_min: mu = 1 - (0.12/3.5)^2 = 0.9988245, one closed ring -> n_o = 0,
    # l_leng = 3.0 -> risk = 3.9988245 <= 5
    s = np.full(180, 0.12, dtype=np.float32)
    assert compute_real_risk(s, CFG) == pytest.approx(3.9988245, abs=1e-5)
    rng = np.random.default_rng(0)
    for _ in range(50):
        scan = rng.uniform(0.12, 3.5, 180).astype(np.float32)
        r = compute_real_risk_norm(scan, CFG)
        assert 0.0 <= r <= 1.0


def test_n_obst_clipped():
    # 30 isolated single-beam hits at 1 m (every 6th beam): n_obst 30, clipped to 11
    # n_o = 0.05 * (1 + 0.1*10) * 10 = 1.0; l_leng = 0; mu = 30 * (1 - 1/12.25) / 180
    s = empty_scan()
    s[::6] = 1.0
    t = real_risk_terms(s, CFG)
    assert t.n_obst == 30
    assert t.n_o == pytest.approx(1.0)
    assert t.risk == pytest.approx(1.0 + 30 * (1 - 1 / 12.25) / 180, abs=1e-6)


@pytest.mark.parametrize(
    "segments, expected",
    [
        ([], 0),
        ([(0, 10, 1.0)], 1),
        ([(175, 180, 1.0), (0, 5, 1.0)], 1),  # wraps round beam 179 -> 0: one obstacle
        ([(170, 178, 1.0), (2, 8, 1.0)], 2),  # a no-hit gap at beams 178..1 separates them
        # breakpoint threshold at min range 1.0: 0.2 + 1.0 * sin(2deg)/sin(8deg) = 0.4506 m
        # gap between hits at 1.0 and 2.0, 2 deg apart: sqrt(1 + 4 - 4 cos 2deg) = 1.0012: split
        ([(0, 5, 1.0), (5, 10, 2.0)], 2),
        # 1.0 and 1.35: sqrt(1 + 1.8225 - 2.7 cos 2deg) = 0.3523 <= 0.4506: same obstacle
        ([(0, 5, 1.0), (5, 10, 1.35)], 1),
        ([(0, 180, 1.0)], 1),  # closed ring, no start anywhere
        ([(0, 90, 1.0), (90, 180, 2.0)], 2),  # closed ring with two jumps (89|90, 179|0)
        ([(0, 3, 1.0), (60, 63, 1.0), (120, 123, 1.0)], 3),
    ],
)
def test_count_obstacles(segments, expected):
    s = empty_scan()
    for a, b, r in segments:
        s[a:b] = r
    assert count_obstacles(s, CFG) == expected


def test_count_obstacles_rotation_invariant():
    s = empty_scan()
    s[0:5], s[5:10], s[40:60] = 1.0, 2.0, 0.8
    n = count_obstacles(s, CFG)
    assert n == 3
    for shift in (1, 7, 93, 178):
        assert count_obstacles(np.roll(s, shift), CFG) == n


def test_dynamic_weights_monotone():
    ks = [k_num_rule(n, CFG) for n in range(0, 15)]
    assert all(b >= a for a, b in itertools.pairwise(ks))
    assert k_num_rule(11, CFG) == pytest.approx(0.1)
    ms = np.linspace(0.12, 0.599, 40)
    kl = [k_l_rule(m, CFG) for m in ms]
    assert all(b <= a for a, b in itertools.pairwise(kl))  # k_l grows as min(l) falls
    assert k_l_rule(0.6, CFG) == 0.0
    # l_leng itself strictly decreasing in min(l) above the floor
    ll = [k_l_rule(m, CFG) / m for m in np.linspace(0.2, 0.599, 20)]
    assert all(b < a for a, b in itertools.pairwise(ll))


# ----------------------------------------------------------------------------- measurement


def test_column_beams_geometry():
    cb = column_beams(CFG)
    assert cb.shape == (20, 9)
    assert sorted(cb.ravel().tolist()) == list(range(180))  # a partition of the beams
    assert cb[0].tolist() == [176, 177, 178, 179, 0, 1, 2, 3, 4]  # -8..+8 deg
    assert 135 in cb[5]  # column 5 = -90 deg = right = beam 135
    assert 45 in cb[15]  # column 15 = -270 = +90 deg = left = beam 45
    assert 90 in cb[10]  # behind


def test_score_grid_empty_scan_angle_only():
    # empty scan: Psi_lidar = Psi_area = 0, score = |theta|/pi = min(j, 20-j) * 18/180
    g = compute_score_grid(empty_scan(), 0.0, CFG)
    assert g.shape == (5, 20) and g.dtype == np.float32
    expected = np.array([min(j, 20 - j) / 10 for j in range(20)], dtype=np.float32)
    np.testing.assert_allclose(g, np.tile(expected, (5, 1)), atol=1e-6)
    assert int(np.argmin(g[0])) == 0
    # goal at +90 deg (left): column 15 (bearing -270 = +90) scores 0, column 5 scores 1
    g = compute_score_grid(empty_scan(), math.pi / 2, CFG)
    assert np.all(np.argmin(g, axis=1) == 15)
    assert g[0, 15] == pytest.approx(0.0, abs=1e-6)
    assert g[0, 5] == pytest.approx(1.0, abs=1e-6)


def test_score_grid_blocked_sector():
    # column 0 (beams 176..4) blocked at 1.0 m, goal ahead.
    # ring 0 (0-0.7): free -> 0 + 0 + angle 0 = 0
    # ring 1 (0.7-1.4): blocked fraction (1.4-1.0)/0.7 = 0.5714 on every ray -> Psi_lidar 0.5714;
    #   area (1.96 - 1.0) / (1.96 - 0.49) = 0.6531 -> score 1.2245
    # rings 2-4: fully blocked and shadowed -> 1 + 1 = 2
    # column 1: free, angle 0.1
    s = empty_scan()
    s[column_beams(CFG)[0]] = 1.0
    g = compute_score_grid(s, 0.0, CFG)
    np.testing.assert_allclose(g[:, 0], [0.0, 1.2244898, 2.0, 2.0, 2.0], atol=1e-5)
    np.testing.assert_allclose(g[:, 1], 0.1, atol=1e-6)
    assert np.all(g[1:, 0] > g[1:, 1])


def test_score_grid_single_ray():
    # only beam 0 (in column 0) hits, at 0.35 m.
    # ring 0: ray 0 blocked (0.7 - 0.35)/0.7 = 0.5, others 0 -> Psi_lidar = 0.5*0.5 + 0.5*0 = 0.25
    #   area: ray 0 (0.49 - 0.1225)/0.49 = 0.75, mean over 9 = 0.083333 -> score 0.333333
    # rings 1-4: ray 0 fully blocked -> Psi_lidar 0.5, area 1/9 -> 0.611111
    s = empty_scan()
    s[0] = 0.35
    lid, area, ang = score_terms(s, 0.0, CFG)
    assert lid[0, 0] == pytest.approx(0.25)
    assert area[0, 0] == pytest.approx(0.75 / 9)
    np.testing.assert_allclose(lid[1:, 0], 0.5)
    np.testing.assert_allclose(area[1:, 0], 1 / 9)
    g = compute_score_grid(s, 0.0, CFG)
    np.testing.assert_allclose(g[:, 0], [1 / 3, 0.6111111, 0.6111111, 0.6111111, 0.6111111],
                               atol=1e-6)
    assert ang[0] == 0.0
    assert np.all(g[:, 1:] == compute_score_grid(empty_scan(), 0.0, CFG)[:, 1:])


def test_score_grid_fused_matches_reference_terms():
    rng = np.random.default_rng(2)
    cfg = dataclasses.replace(CFG, k_min=0.7, w_lidar=0.5, w_area=2.0, w_angle=1.5)
    for c in (CFG, cfg):
        for _ in range(20):
            s = np.minimum(rng.uniform(0.12, 5.0, 180), 3.5).astype(np.float32)
            goal = float(rng.uniform(-4.0, 4.0))
            lid, area, ang = score_terms(s, goal, c)
            ref = c.w_lidar * lid + c.w_area * area + c.w_angle * ang
            np.testing.assert_allclose(compute_score_grid(s, goal, c), ref, atol=1e-5)


def test_score_grid_terms_in_unit_range():
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = rng.uniform(0.12, 3.5, 180).astype(np.float32)
        lid, area, ang = score_terms(s, float(rng.uniform(-math.pi, math.pi)), CFG)
        for t in (lid, area, ang):
            assert t.min() >= -1e-12 and t.max() <= 1 + 1e-12


# -------------------------------------------------------------------------------- DP path


def brute_force_totals(score: np.ndarray, max_jump: int) -> np.ndarray:
    """Totals of all 20^5 paths, float[20]*5 indexed by (j_1..j_5), +inf where infeasible;
    vectorised as a sum of broadcast rows."""
    layer, part = score.shape
    j = np.arange(part)
    d = np.abs(j[:, None] - j[None, :])
    step = np.where(np.minimum(d, part - d) <= max_jump, 0.0, np.inf)  # (part, part)
    total = score[0].astype(np.float64)
    for i in range(1, layer):  # total over (j_0..j_i), shape part^(i+1)
        total = total[..., None] + step[(None,) * (i - 1)] + score[i]
    return total


def brute_force(score: np.ndarray, max_jump: int) -> float:
    """Minimum over all 20^5 paths."""
    return float(brute_force_totals(score, max_jump).min())


def test_dp_straight_column():
    g = np.ones((5, 20))
    g[:, 3] = 0.0
    cols, total = min_score_path(g, 2)
    assert cols.tolist() == [3, 3, 3, 3, 3] and total == 0.0


def test_dp_wraps_between_19_and_0():
    # zero cells at (0,19), (1,0), (2,1), (3,0), (4,19); every step is 1 column across the seam
    g = np.ones((5, 20))
    for i, j in enumerate([19, 0, 1, 0, 19]):
        g[i, j] = 0.0
    cols, total = min_score_path(g, 1)
    assert cols.tolist() == [19, 0, 1, 0, 19] and total == 0.0


def test_dp_angular_constraint_forbids_unconstrained_optimum():
    # unconstrained optimum [0, 10, 10, 10, 10] costs 0, but 0 -> 10 is a 10-column jump.
    # Starting at 0 the path can reach at most column 8 by ring 5 (4 jumps of 2), so each
    # feasible path from column 0 costs >= 4; starting anywhere in 8..12 costs 1 (ring 1) and
    # reaches column 10 in ring 2 -> optimum 1; tie among 8..12 -> closest to j_r = 0: 8.
    g = np.ones((5, 20))
    g[0, 0] = 0.0
    g[1:, 10] = 0.0
    cols, total = min_score_path(g, 2)
    assert cols.tolist() == [8, 10, 10, 10, 10] and total == 1.0
    # with max_jump 10 (no constraint) the unconstrained optimum is feasible
    cols, total = min_score_path(g, 10)
    assert cols.tolist() == [0, 10, 10, 10, 10] and total == 0.0


def test_dp_tie_breaking():
    # all equal: ring 1 closest to j_r = 0, then smallest jumps -> all zeros
    cols, _ = min_score_path(np.zeros((5, 20)), 2)
    assert cols.tolist() == [0, 0, 0, 0, 0]
    # columns 1 and 19 tie at distance 1 from j_r: lower index 1 wins; then stay (jump 0)
    g = np.ones((5, 20))
    g[:, 1] = 0.0
    g[:, 19] = 0.0
    cols, _ = min_score_path(g, 2)
    assert cols.tolist() == [1, 1, 1, 1, 1]
    # ring 2 ties at 4 and 6 from j_1 = 5 (both a jump of 1): lower index 4
    g = np.ones((5, 20))
    g[0, 5] = 0.0
    g[1, [4, 6]] = 0.0
    g[2:, :] = 0.0
    cols, _ = min_score_path(g, 1)
    assert cols.tolist() == [5, 4, 4, 4, 4]
    # j_r other than 0 moves the ring-1 preference
    cols, _ = min_score_path(np.zeros((5, 20)), 2, j_r=7)
    assert cols[0] == 7


@pytest.mark.parametrize("seed, max_jump", [(0, 1), (1, 2), (2, 3), (3, 0)])
def test_dp_matches_brute_force(seed, max_jump):
    rng = np.random.default_rng(seed)
    g = rng.uniform(0.0, 3.0, (5, 20)).astype(np.float32)
    cols, total = min_score_path(g, max_jump)
    assert total == pytest.approx(brute_force(g, max_jump), abs=5 * CFG.tie_tol)
    # the returned path is feasible and its sum is the total
    assert total == pytest.approx(float(g.astype(np.float64)[np.arange(5), cols].sum()))
    for a, b in itertools.pairwise(cols.tolist()):
        assert abs(wrapped_column_offset(b, a, 20)) <= max_jump


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dp_tie_breaking_matches_brute_force(seed):
    # integer scores give many optimal paths; the DP must return the preferred one:
    # smallest (dist(j_1, j_r), j_1, |j_2 - j_1|, j_2, ..., |j_5 - j_4|, j_5)
    rng = np.random.default_rng(seed)
    g = rng.integers(0, 3, (5, 20)).astype(np.float64)
    totals = brute_force_totals(g, 2)
    best = float(totals.min())
    opt = np.argwhere(totals == best)  # every optimal path, (n, 5)
    assert len(opt) >= 1

    def key(p):
        k = [min(p[0], 20 - p[0]), p[0]]
        for a, b in itertools.pairwise(p):
            k += [abs(wrapped_column_offset(b, a, 20)), b]
        return k

    expected = min(opt.tolist(), key=key)
    cols, total = min_score_path(g, 2)
    assert total == best
    assert cols.tolist() == expected


# ------------------------------------------------------------------------ corrected action


def test_wrapped_offset():
    assert wrapped_column_offset(1, 0, 20) == 1
    assert wrapped_column_offset(19, 0, 20) == -1
    assert wrapped_column_offset(10, 0, 20) == -10
    assert wrapped_column_offset(0, 19, 20) == 1


@pytest.mark.parametrize(
    "j1, v_prev, omega_prev, v_exp, omega_exp",
    [
        # straight on, no previous turn: w_bar = 0/2 = 0, branch 1 -> v = 1 + k_s = 1.05
        (0, 1.0, 0.0, 1.05, 0.0),
        # one column right (clockwise): omega* = -pi/10 = -0.3141593; guard
        # w_bar = 0.3141593/2 = 0.1570796 -> v = 1 * (1 - 0.1570796) + 0.05 = 0.8929204
        (1, 1.0, 0.0, 0.8929204, -TB),
        # one column left: omega* = +0.3141593, same v
        (19, 1.0, 0.0, 0.8929204, TB),
        # half a turn: dj = -10 -> omega* = +pi, clipped to +2; guard w_bar = 2/2 = 1 -> v = k_s
        (10, 1.0, 0.0, 0.05, 2.0),
        # 3 columns right, omega_prev 0.5: omega* = -0.9424778, |omega*| >= 0.5 -> branch 1,
        # w_bar = |(-0.9424778 - 0.5)/0.5| = 2.885 -> clipped to 1 -> v = 1*(1-1) + 0.05 = 0.05
        (3, 1.0, 0.5, 0.05, -3 * TB),
        # 2 columns left, omega_prev 1.0: omega* = 0.6283185 < 1 -> branch 2,
        # w_bar = |(0.6283185 - 1)/1| = 0.3716815 -> v = 1*1.3716815 + 0.2 = 1.5716815
        (18, 1.0, 1.0, 1.5716815, 2 * TB),
        # same with v_prev 1.8: 1.8*1.3716815 + 0.2 = 2.669 -> clipped to v_max = 2
        (18, 1.8, 1.0, 2.0, 2 * TB),
        # straight after turning at -1.0: omega* = 0, branch 2, w_bar = 1 -> v = 0.5*2 + 0.2 = 1.2
        (0, 0.5, -1.0, 1.2, 0.0),
        # stopped, turning 1 column from a previous turn of the same rate: w_bar = 0 -> v = k_s
        (1, 0.0, -TB, 0.05, -TB),
    ],
)
def test_corrected_action(j1, v_prev, omega_prev, v_exp, omega_exp):
    v, w = corrected_action([j1, 0, 0, 0, 0], v_prev, omega_prev, CFG)
    assert v == pytest.approx(v_exp, abs=1e-6)
    assert w == pytest.approx(omega_exp, abs=1e-6)
    assert 0.0 <= v <= CFG.v_max and -CFG.omega_max <= w <= CFG.omega_max


def test_corrected_action_clip_and_no_negative_v():
    # 9 columns left (j1 = 11 -> dj = -9): omega* = 2.827 -> 2.0; huge relative change in
    # branch 1 is clipped so v* >= k_s > 0
    v, w = corrected_action([11], 2.0, 0.01, CFG)
    assert w == 2.0 and v == pytest.approx(0.05)
    v, w = corrected_action([9], 2.0, -0.01, CFG)
    assert w == -2.0 and v == pytest.approx(0.05)


def test_layer_turns():
    # ring 1: -tb*(2-0); ring 2: -tb*(3-2); ring 3: -tb*(19-3 -> -4); ring 4: -tb*(0-19 -> 1)
    t = layer_turns([2, 3, 19, 0, 0], CFG)
    np.testing.assert_allclose(t, [-2 * TB, -TB, 4 * TB, -TB, 0.0])


# ------------------------------------------------------------------------------------ gate

HI, LO = 0.5, 0.1  # over / under k_risk = 0.3


@pytest.mark.parametrize(
    "risk_now, predicted, trusted, k_eta, activated, sigma",
    [
        (LO, (LO, LO, LO), (False, False, False), 0, False, None),
        (HI, (LO, LO, LO), (False, False, False), 0, True, 0),  # current risk alone
        (LO, (HI, HI, HI), (False, False, False), 0, False, None),  # untrusted predictions
        (LO, (HI, LO, LO), (True, False, False), 0, True, 1),
        (LO, (LO, HI, LO), (True, True, False), 0, True, 2),
        (LO, (LO, LO, HI), (True, True, True), 0, True, 3),
        (LO, (HI, HI, LO), (True, True, True), 0, True, 2),  # most distant firing horizon
        (LO, (HI, HI, HI), (True, False, False), 0, True, 1),  # only sigma 1 trusted
        (HI, (LO, LO, HI), (True, True, True), 0, True, 3),  # prediction named over current
        (LO, (LO, LO, LO), (True, True, True), 0, False, None),
        (LO, (LO, LO, 0.3), (True, True, True), 0, True, 3),  # at the threshold: >=
        (0.3, (LO, LO, LO), (False, False, False), 0, True, 0),
        (HI, (HI, HI, HI), (True, True, True), 3, True, 3),  # k_eta = [k_eta]: still on
        (HI, (HI, HI, HI), (True, True, True), 4, False, None),  # k_eta > [k_eta]: off
    ],
)
def test_gate_truth_table(risk_now, predicted, trusted, k_eta, activated, sigma):
    cfg = dataclasses.replace(CFG, k_eta_max=3)
    gate = RiskCorrector(cfg)
    gate.load_state_dict({"k_eta": k_eta, "switched_off": False})
    # policy action far from a* so an activation resets k_eta
    r = gate.decide(risk_now, predicted, trusted, empty_scan(), 0.0, v=0.0, omega=-2.0,
                    v_prev=1.0, omega_prev=0.0)
    assert r.activated is activated
    assert r.sigma == sigma
    if activated:
        # empty scan, goal ahead: path straight, omega* = 0, v* = 1 + k_s
        assert r.columns == (0, 0, 0, 0, 0)
        assert (r.v, r.omega) == pytest.approx((1.05, 0.0))
        assert r.agreed is False and r.k_eta == 0
    else:
        assert (r.v, r.omega) == (0.0, -2.0) and r.v_star is None and r.k_eta == k_eta


def test_gate_truth_table_exhaustive():
    # every combination against the plain reading of Algorithm 1
    cfg = dataclasses.replace(CFG, k_eta_max=3)
    for risk_now, pred, trust, k_eta in itertools.product(
            (LO, HI), itertools.product((LO, HI), repeat=3),
            itertools.product((False, True), repeat=3), (0, 3, 4)):
        gate = RiskCorrector(cfg)
        gate.load_state_dict({"k_eta": k_eta, "switched_off": False})
        fire = k_eta <= 3 and (risk_now >= 0.3 or any(t and p >= 0.3 for t, p in zip(trust, pred, strict=True)))
        assert (gate.would_activate(risk_now, pred, trust) is not None) == fire


def test_k_eta_increments_resets_and_switches_off():
    cfg = dataclasses.replace(CFG, k_eta_max=3)
    gate = RiskCorrector(cfg)
    args = dict(predicted=(0.0, 0.0, 0.0), trusted=(False, False, False), scan=empty_scan(),
                goal_bearing=0.0, v_prev=1.0, omega_prev=0.0)
    # a* = (1.05, 0.0); the policy's (1.0, 0.1) is within k_nu = k_omega = 0.2 -> agree
    for expected in (1, 2):
        r = gate.decide(0.9, v=1.0, omega=0.1, **args)
        assert r.agreed and r.k_eta == expected and not r.switched_off
    # no activation (low risk): k_eta unchanged
    r = gate.decide(0.0, v=0.0, omega=2.0, **args)
    assert not r.activated and r.k_eta == 2
    # disagreement in omega (|0.0 - 0.25| > 0.2): reset
    r = gate.decide(0.9, v=1.05, omega=0.25, **args)
    assert r.activated and not r.agreed and r.k_eta == 0
    # disagreement in v (|1.05 - 0.8| > 0.2): stays 0
    r = gate.decide(0.9, v=0.8, omega=0.0, **args)
    assert r.k_eta == 0
    # 4 agreements: k_eta 1, 2, 3 (= [k_eta], still on), 4 (> [k_eta]) -> switched off
    for expected in (1, 2, 3, 4):
        r = gate.decide(0.9, v=1.05, omega=0.0, **args)
        assert r.activated and r.k_eta == expected
    assert r.switched_off and gate.switched_off
    # permanently off: high risk no longer activates, k_eta no longer changes
    for _ in range(3):
        r = gate.decide(1.0, v=0.0, omega=2.0, **args)
        assert not r.activated and r.k_eta == 4 and r.switched_off
        assert (r.v, r.omega) == (0.0, 2.0)


def test_gate_state_dict_round_trip_and_disabled():
    gate = RiskCorrector(dataclasses.replace(CFG, k_eta_max=3))
    gate.decide(0.9, (0, 0, 0), (False,) * 3, empty_scan(), 0.0, v=1.05, omega=0.0,
                v_prev=1.0, omega_prev=0.0)
    st = gate.state_dict()
    assert st == {"k_eta": 1, "switched_off": False, "n_activations": 1, "enabled": True}
    assert json.loads(json.dumps(st)) == st
    other = RiskCorrector(dataclasses.replace(CFG, k_eta_max=3))
    other.load_state_dict(st)
    assert other.state_dict() == st
    with pytest.raises(ValueError):
        other.load_state_dict({"k_eta": 0, "switched_off": False, "bogus": 1})
    off = RiskCorrector(CFG, enabled=False)
    r = off.decide(1.0, (1, 1, 1), (True,) * 3, empty_scan(), 0.0, v=0.3, omega=0.4,
                   v_prev=0.0, omega_prev=0.0)
    assert not r.activated and (r.v, r.omega) == (0.3, 0.4)


def test_gate_avoids_obstacle_ahead():
    # wall ahead at 0.5 m across columns 19, 0, 1 (beams 167..13), goal ahead. Columns 19/0/1
    # cost >= 2 in rings 2-5; columns 2 and 18 are free with angle 0.2 -> total 1.0 either way,
    # tie -> lower index 2, then stay (jump 0). omega* = -2 * theta_bar (turn right).
    # v* (omega_prev 0, guard): w_bar = 0.6283/2 = 0.31416 -> v* = 1 - 0.31416 + 0.05 = 0.73584
    s = empty_scan()
    s[list(range(167, 180)) + list(range(0, 14))] = 0.5
    r = RiskCorrector(CFG).decide(HI, (0, 0, 0), (False,) * 3, s, 0.0, v=1.0, omega=0.0,
                                  v_prev=1.0, omega_prev=0.0)
    assert r.activated and r.sigma == 0
    assert r.columns == (2, 2, 2, 2, 2)
    assert r.omega == pytest.approx(-2 * TB)
    assert r.v == pytest.approx(0.7358407, abs=1e-6)
    assert r.score is not None and r.score.shape == (5, 20)


# ------------------------------------------------------------------------------ state risk


def test_state_risk_modes():
    pred = (0.2, 0.4, 0.6)
    assert state_risk(0.1, pred, (False, False, False), "predicted") == 0.1  # before trust
    assert state_risk(0.1, pred, (True, False, False), "predicted") == 0.2
    assert state_risk(0.1, pred, (True, True, False), "predicted") == 0.4
    assert state_risk(0.1, pred, (True, True, True), "predicted") == 0.6
    assert state_risk(0.1, pred, (True, True, True), "instantaneous") == 0.1
    assert state_risk(0.1, pred, (True, True, True), "none") == 0.0
    assert state_risk(0.1, (1.4, 0, 0), (True, False, False)) == 1.0  # clipped to [0, 1]
    with pytest.raises(ValueError):
        state_risk(0.1, pred, (True,) * 3, "bogus")  # type: ignore[arg-type]
