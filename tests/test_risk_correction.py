"""Risk correction (eq. 11-19), the gate of Algorithm 1 with k_eta (eq. 13-14) and the state risk (eq. 25)."""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest

from crar_common.risk import (
    RiskCorrector,
    corrected_action,
    layer_turns,
    min_score_path,
    state_risk,
    wrapped_column_offset,
)
from tests.test_risk import CFG, TB, empty_scan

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


PER_SECOND = dataclasses.replace(CFG, omega_per="second")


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
    # these expectations read eq. (15)'s theta_bar * dj in rad/s (omega_per = "second")
    v, w = corrected_action([j1, 0, 0, 0, 0], v_prev, omega_prev, PER_SECOND)
    assert v == pytest.approx(v_exp, abs=1e-6)
    assert w == pytest.approx(omega_exp, abs=1e-6)


@pytest.mark.parametrize(
    "columns, v_prev, omega_prev, v_exp, omega_exp",
    [
        # the default reading: dj columns within one 0.1 s step. One column right: -pi/10 / 0.1
        # = -3.14 -> clipped to -2 (eq. 19); guard w_bar = 2/2 = 1 -> v* = 1 (1 - 1) + k_s = 0.05
        ([1, 0, 0, 0, 0], 1.0, 0.0, 0.05, -2.0),
        # straight on: omega* = 0, v* = v_prev + k_s (eq. 16 first branch, w_bar = 0)
        ([0, 0, 0, 0, 0], 1.0, 0.0, 1.05, 0.0),
        # after a full left turn, straight on: branch 2, w_bar = |0 - 2| / 2 = 1 -> 0.5 * 2 + 0.2
        ([0, 0, 0, 0, 0], 0.5, 2.0, 1.2, 0.0),
    ],
)
def test_corrected_action_per_step(columns, v_prev, omega_prev, v_exp, omega_exp):
    v, w = corrected_action(columns, v_prev, omega_prev, CFG)
    assert (v, w) == (pytest.approx(v_exp, abs=1e-6), pytest.approx(omega_exp, abs=1e-6))
    # "path": the turn of the whole path, j_last - j_r; the path (0, 0, 1, 1, 1) turns right
    path = dataclasses.replace(CFG, omega_from="path")
    assert corrected_action([0, 0, 1, 1, 1], 1.0, 0.0, path)[1] == pytest.approx(-2.0)
    assert corrected_action([0, 0, 1, 1, 1], 1.0, 0.0, CFG)[1] == 0.0


def test_corrected_action_clip_and_no_negative_v():
    # 9 columns left (j1 = 11 -> dj = -9): omega* = 2.827 -> 2.0; huge relative change in
    # branch 1 is clipped so v* >= k_s > 0
    v, w = corrected_action([11], 2.0, 0.01, PER_SECOND)
    assert w == 2.0 and v == pytest.approx(0.05)
    v, w = corrected_action([9], 2.0, -0.01, PER_SECOND)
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
    # policy action far from a*: an activation disagrees and (Algorithm 1) leaves k_eta as it was
    r = gate.decide(risk_now, predicted, trusted, empty_scan(), 0.0, v=0.0, omega=-2.0,
                    v_prev=1.0, omega_prev=0.0)
    assert r.activated is activated
    assert r.sigma == sigma
    if activated:
        # empty scan, goal ahead: path straight, omega* = 0, v* = 1 + k_s
        assert r.columns == (0, 0, 0, 0, 0)
        assert (r.v, r.omega) == pytest.approx((1.05, 0.0))
        assert r.agreed is False and r.k_eta == k_eta
    else:
        assert (r.v, r.omega) == (0.0, -2.0) and r.v_star is None and r.k_eta == k_eta


def test_gate_is_monotone_in_risk_and_trust():
    """More risk or more trust never turns a firing gate off; a spent counter never fires."""
    cfg = dataclasses.replace(CFG, k_eta_max=3)
    rng = np.random.default_rng(0)
    fired = 0
    for _ in range(300):
        risk_now, pred = float(rng.uniform(0, 0.6)), rng.uniform(0, 0.6, 3)
        trust = tuple(bool(x) for x in rng.integers(0, 2, 3))
        if RiskCorrector(cfg).would_activate(risk_now, pred, trust) is None:
            continue
        fired += 1
        assert RiskCorrector(cfg).would_activate(risk_now + 0.1, pred + 0.1, (True, True, True)) is not None
    spent = RiskCorrector(cfg)
    spent.load_state_dict({"k_eta": 4, "switched_off": False})
    assert fired > 50 and spent.would_activate(1.0, (1.0, 1.0, 1.0), (True, True, True)) is None


def test_k_eta_counts_agreements_as_algorithm_1_and_switches_off():
    """Algorithm 1 ("cumulative"): every agreeing activation adds one, a disagreeing one changes
    nothing; eq. (14)'s reading ("consecutive") resets instead."""
    args = dict(predicted=(0.0, 0.0, 0.0), trusted=(False, False, False), scan=empty_scan(),
                goal_bearing=0.0, v_prev=1.0, omega_prev=0.0)
    gate = RiskCorrector(dataclasses.replace(CFG, k_eta_max=3, k_eta_mode="cumulative"))
    # a* = (1.05, 0.0); the policy's (1.0, 0.1) is within k_nu = k_omega = 0.2 -> agree
    for expected in (1, 2):
        r = gate.decide(0.9, v=1.0, omega=0.1, **args)
        assert r.agreed and r.k_eta == expected and not r.switched_off
    r = gate.decide(0.0, v=0.0, omega=2.0, **args)  # no activation (low risk): unchanged
    assert not r.activated and r.k_eta == 2
    r = gate.decide(0.9, v=1.05, omega=0.25, **args)  # |0.0 - 0.25| > 0.2: disagree, kept
    assert r.activated and not r.agreed and r.k_eta == 2
    r = gate.decide(0.9, v=0.8, omega=0.0, **args)  # |1.05 - 0.8| > 0.2: disagree, kept
    assert r.k_eta == 2
    for expected in (3, 4):  # 3 = [k_eta], still on; 4 > [k_eta]: switched off
        r = gate.decide(0.9, v=1.05, omega=0.0, **args)
        assert r.activated and r.k_eta == expected
    assert r.switched_off and gate.switched_off
    for _ in range(3):  # permanently off: high risk no longer activates, k_eta no longer changes
        r = gate.decide(1.0, v=0.0, omega=2.0, **args)
        assert not r.activated and r.k_eta == 4 and r.switched_off and (r.v, r.omega) == (0.0, 2.0)
    cons = RiskCorrector(dataclasses.replace(CFG, k_eta_max=3, k_eta_mode="consecutive"))
    assert [cons.decide(0.9, v=v, omega=0.0, **args).k_eta for v in (1.05, 1.05, 0.5, 1.05)] == [1, 2, 0, 1]


def test_k_eta_episodes_mode_counts_one_agreement_per_episode():
    """The default: Algorithm 1's count, at most once per episode (a burst of agreements at one
    obstacle is one piece of evidence); the switch-off rule of eq. (13) is unchanged."""
    assert CFG.k_eta_mode == "episodes"
    args = dict(predicted=(0.0, 0.0, 0.0), trusted=(False, False, False), scan=empty_scan(),
                goal_bearing=0.0, v_prev=1.0, omega_prev=0.0)
    gate = RiskCorrector(dataclasses.replace(CFG, k_eta_max=1))
    # a* = (1.05, 0.0) and the policy proposes it: every call agrees
    assert [gate.decide(0.9, v=1.05, omega=0.0, **args).k_eta for _ in range(5)] == [1, 1, 1, 1, 1]
    gate.new_episode()
    r = gate.decide(0.9, v=0.5, omega=1.0, **args)  # a disagreement first: nothing counted
    assert r.activated and not r.agreed and r.k_eta == 1 and not r.switched_off
    r = gate.decide(0.9, v=1.05, omega=0.0, **args)  # the episode's first agreement: 2 > [k_eta]
    assert r.agreed and r.k_eta == 2 and r.switched_off


def test_eq14_compares_a_star_with_the_noise_free_action():
    args = dict(predicted=(0.0, 0.0, 0.0), trusted=(False, False, False), scan=empty_scan(),
                goal_bearing=0.0, v_prev=1.0, omega_prev=0.0)
    gate = RiskCorrector(CFG)
    # the executed proposal (noisy) is far from a* = (1.05, 0); the policy's own action is a*
    r = gate.decide(0.9, v=0.2, omega=-1.5, v_policy=1.05, omega_policy=0.0, **args)
    assert r.agreed and r.k_eta == 1 and (r.v_policy, r.omega_policy) == (1.05, 0.0)
    r = gate.decide(0.9, v=1.05, omega=0.0, v_policy=0.2, omega_policy=-1.5, **args)
    assert not r.agreed and r.k_eta == 1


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
    # (the literal point-robot grid and omega* in rad/s: the mechanics of eq. 11-16 by hand)
    s = empty_scan()
    s[list(range(167, 180)) + list(range(0, 14))] = 0.5
    literal = dataclasses.replace(CFG, grid_body=False, omega_per="second")
    r = RiskCorrector(literal).decide(HI, (0, 0, 0), (False,) * 3, s, 0.0, v=1.0, omega=0.0,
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

