"""bench/bench_risk_signal.py: its probes and statistics against values worked out by hand or
measured before, with the paper's constants (RiskConfig defaults, models/paper/crar).

Hand values (RiskConfig: l_max 3.5, l_crit 0.6, floor 0.2, k_l = 0.3 (1 + (0.6 - m) / 0.4),
risk_max 5): a pedestrian (r = 0.3 m) whose centre is 0.6 m ahead leaves min(l) = 0.3 m, so
l_leng = 0.3 * 1.75 / 0.3 = 1.75 and risk' >= 1.75 / 5 = 0.35; at 3 m ahead it covers about 6 of
180 beams at 2.7 m, mu_area ~ 6 * (1 - (2.7 / 3.5)^2) / 180 ~ 0.014, risk' ~ 0.003 < 0.01.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "bench_risk_signal.py"
_spec = importlib.util.spec_from_file_location("bench_risk_signal", _PATH)
bench = sys.modules.get("bench_risk_signal") or importlib.util.module_from_spec(_spec)
sys.modules["bench_risk_signal"] = bench  # dataclasses look their module up there
_spec.loader.exec_module(bench)


@pytest.fixture(scope="module")
def params():
    return bench.paper_model()


@pytest.fixture(scope="module")
def ped(params):
    p = bench.Probe(params, "pedestrian")
    yield p
    p.close()


def test_model_has_the_paper_risk_constants(params):
    cfg = params.cfg.risk
    assert cfg.l_crit == pytest.approx(0.6) and cfg.risk_max == pytest.approx(5.0) and cfg.k_risk == 0.3
    assert all(params.trusted) and params.use_predictor


def test_real_risk_rises_as_the_pedestrian_nears(ped):
    rows = [bench.probe_risk(ped, d) for d in bench.DISTANCES]  # 3.5 m down to 0.5 m
    real = [r["real"] for r in rows]
    assert all(b >= a for a, b in zip(real, real[1:], strict=False))
    by_gap = {r["gap"]: r for r in rows}
    assert by_gap[3.0]["real"] < 0.01  # measured 0.002
    assert by_gap[0.6]["real"] > 0.35  # hand value above; measured 0.383
    assert by_gap[0.6]["min_range"] == pytest.approx(0.3, abs=0.01)
    # l_leng acts only below l_crit: 1.0 m (min range 0.7) and 0.8 m (0.5) straddle it
    assert by_gap[1.0]["real"] < 0.05 < by_gap[0.8]["real"]


def test_the_real_risk_depends_on_the_scan_only(ped):
    still = bench.probe_risk(ped, 1.0, 0.0, 0.0)
    fast = bench.probe_risk(ped, 1.0, 0.0, 2.8)
    moving = bench.probe_risk(ped, 1.0, 0.0, 2.8, robot_moves=True)
    assert still["real"] == fast["real"] == moving["real"]
    assert fast["then"] == moving["then"]  # the same frames: only v' in the features differs
    assert len(fast["pred"]) == 3 and all(0.0 <= x <= 1.0 for x in fast["pred"])


def test_then_is_the_real_risk_of_the_nearer_pedestrian(ped):
    r = bench.probe_risk(ped, 1.0, 0.0, 2.0)  # 0.2 m a step: 0.8, 0.6, then contact (< 0.5)
    assert r["then"][0] == pytest.approx(bench.probe_risk(ped, 0.8)["real"], abs=1e-6)
    assert r["then"][1] == pytest.approx(bench.probe_risk(ped, 0.6)["real"], abs=1e-6)
    assert r["then"][2] is None


def test_real_risk_does_not_depend_on_the_bearing(ped):
    real = [bench.probe_risk(ped, 1.5, b)["real"] for b in bench.BEARINGS]
    assert max(real) - min(real) < 2e-3  # beam discretisation only


def test_a_crowd_beyond_l_crit_stays_under_k_risk(params):
    # eq. (6): 3 obstacles give n_o = 0.05 * (1 + 0.1 * 2) * 2 = 0.12, i.e. +0.024 in risk'
    real = [bench.crowd_risk(params, n, 2.5)["real"] for n in (1, 3, 8)]
    assert real[1] - real[0] >= 0.024 - 1e-3 and real[2] > real[1]
    assert max(real) < params.cfg.risk.k_risk


def _trace(risk, pred):
    return bench.Trace("unit", "none", list(risk), [list(p) for p in pred], [0.5] * len(risk), None)


def test_horizon_errors_by_hand():
    risk = [0.0, 0.1, 0.2, 0.3]
    exact = [[0.1, 0.2, 0.3], [0.2, 0.3, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, 0.0]]  # right where it counts
    rows = {r["sigma"]: r for r in bench.horizon_errors([_trace(risk, exact)])}
    assert rows[0]["mse_persist"] == 0.0 and rows[0]["mse_pred"] == 0.0 and rows[0]["skill"] is None
    assert rows[1]["n"] == 3 and rows[3]["n"] == 1
    assert rows[1]["mse_persist"] == pytest.approx(0.01)  # every step 0.1 behind
    assert rows[2]["mse_persist"] == pytest.approx(0.04)
    assert rows[1]["mse_pred"] == pytest.approx(0.0) and rows[1]["skill"] == pytest.approx(1.0)
    # a linear ramp: the trend is exact from t = 1 on; at t = 0 it is persistence
    assert rows[1]["mse_trend"] == pytest.approx(0.01 / 3)
    flat = bench.horizon_errors([_trace(risk, [[0.0] * 3] * 4)])[1]  # predicts 0 always
    assert flat["skill"] == pytest.approx(1.0 - ((0.01 + 0.04 + 0.09) / 3) / 0.01)
    assert flat["bias_pred"] == pytest.approx(-0.2)
    near = bench.horizon_errors([_trace(risk, exact)], near=0.4)  # every min range is 0.5
    assert all(r["n"] == 0 for r in near)


def test_persistence_is_exact_at_horizon_zero_on_an_episode(params):
    fam, scene, spec = bench.constructed_episodes()[12]  # head-on, 1 m/s
    assert fam == "head-on"
    tr = bench.run_episode(params, scene, spec, "goal", fam)
    assert tr.event == "collision"  # the goal seeker is blind
    rows = {r["sigma"]: r for r in bench.horizon_errors([tr])}
    assert rows[0]["mse_persist"] == 0.0 and rows[0]["n"] == len(tr.risk)
    assert rows[1]["mse_persist"] > 0.0 and rows[3]["n"] == len(tr.risk) - 3


def test_constructed_scenes_start_clear(params):
    eps = bench.constructed_episodes()
    assert {f for f, _, _ in eps} == {"box ahead", "crossing", "head-on", "overtaking", "corridor"}
    for _, scene, spec in eps[::5]:
        env = bench.NavEnv(scene, config=params.cfg.env)
        try:
            _, info = env.reset(options={"episode": spec})
            assert info["clearance"] > 0.2  # the 1.2 m corridor, 0.15 m off centre: 0.25 m
        finally:
            env.close()


def test_gate_fires_under_l_crit_head_on(params):
    cases = [c for c in bench.gate_cases() if c[0].startswith("head-on pedestrian 2 m/s")]
    runs = [bench.first_firing(params, scene, spec, v) for _, v, scene, spec in cases]
    fired = [r["first"] for r in runs if r["first"] is not None]
    assert fired
    l_crit = params.cfg.risk.l_crit
    assert all(f["min_range"] < l_crit for f in fired)  # measured: median 0.31 m
    omega_max = params.cfg.env.robot.omega_max
    for f in fired:  # eq. (15) over dt: a column's turn is 3.14 rad/s, clipped to omega_max
        assert any(math.isclose(f["omega_star"], w, abs_tol=1e-6) for w in (-omega_max, 0.0, omega_max))
        assert 0.0 <= f["v_star"] <= params.cfg.env.robot.v_max


def test_gate_fires_ahead_of_a_box(params):
    cases = [c for c in bench.gate_cases() if c[0] == "box, robot 2 m/s"][:4]
    runs = [bench.first_firing(params, scene, spec, v) for _, v, scene, spec in cases]
    assert all(r["first"] is not None and r["event"] != "collision" for r in runs)
    assert all(r["first"]["min_range"] < 1.0 for r in runs)
    summary = bench.gate_summary([{"case": "box", **r} for r in runs])[0]
    assert summary["runs"] == summary["fired"] == 4 and summary["collided"] == 0
    assert summary["min_range_lo"] <= summary["min_range"] <= summary["min_range_hi"]


def test_markdown_table_shape():
    text = bench.md(["a", "b"], [[1, 0.5], [None, "x"]])
    lines = text.splitlines()
    assert len(lines) == 4 and lines[1] == "|---|---|" and np.char.count(lines[2], "|") == 3


def test_reach_fires_the_gate_metres_ahead(params):
    """--set l_leng_mode=reach l_reach=2.8: risk' >= 0.3 from min range (2.8 + 0.2) / 2 = 1.5 m in
    (mu_area aside), so the gate fires a step or two after the pedestrian's min range crosses 1.5 m
    (measured: median 1.30 m, 1.14-1.47, at 4 m/s of closing), not under l_crit."""
    reach = bench.with_risk(params, ["l_leng_mode=reach", "l_reach=2.8"])
    assert reach.cfg.risk.l_leng_mode == "reach" and params.cfg.risk.l_leng_mode == "l_crit"
    cases = [c for c in bench.gate_cases() if c[0].startswith("head-on pedestrian 2 m/s")][:4]
    runs = [bench.first_firing(reach, scene, spec, v) for _, v, scene, spec in cases]
    fired = [r["first"] for r in runs]
    assert all(f is not None and f["sigma"] == 0 for f in fired)  # the real risk' fires, not the predictor
    assert all(1.0 < f["min_range"] <= 1.5 + 1e-6 for f in fired)
    assert all(f["real"] >= 0.3 for f in fired)
