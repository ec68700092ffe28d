"""/act and /act/batch against the acting core on the checkpoint's torch networks; the kernels and
the observation builder against hand-written references."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from crar_common.acting import SensorInput, build_observation
from crar_common.agents.kernels import BatchRiskPredictor, NumpyPolicy
from crar_common.agents.policy import InferencePolicy
from crar_common.env.nav_env import NavEnv
from crar_common.run_config import make_config
from crar_common.training.local import LocalTrainer
from tests.api_support import (
    AUTH,
    TOKEN,
    TOL,
    LiveServer,
    body,
    obs_for,
    reference_agent,
    scan_at,
    sensor,
)
from tests.test_training import tiny_config


def test_observation_builder_matches_the_layout_written_out():
    cfg = make_config("crar")
    rng = np.random.default_rng(3)
    for _ in range(5):
        scan = rng.uniform(0.0, 5.0, 180).astype(np.float32)
        rho, phi, v, om = rng.uniform(0, 80), rng.uniform(-3, 3), rng.uniform(0, 2), rng.uniform(-2, 2)
        got = build_observation(SensorInput(scan, rho, phi, v, om), cfg.env.robot, cfg.env.rho_max)
        np.testing.assert_array_equal(got, obs_for(scan, cfg.env.rho_max, rho, phi, v, om, cfg))


# ---------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("circular", [True, False])
def test_numpy_kernels_match_torch(circular):
    cfg = tiny_config("crar")
    cfg = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, conv_circular_pad=circular))
    torch.manual_seed(1)
    pol = InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot)
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.0, 5.0, (7, 3, 180)).astype(np.float32)
    feats = rng.uniform(-1, 1, (7, 6)).astype(np.float32)
    with torch.inference_mode():
        want = pol.predictor(torch.from_numpy(scans), torch.from_numpy(feats)).clamp(0, 1).numpy()
    bp = BatchRiskPredictor(pol.predictor)
    np.testing.assert_allclose(bp.batch(scans, feats), want, atol=TOL)
    np.testing.assert_allclose(bp.batch(scans[:1], feats[:1]), want[:1], atol=TOL)
    obs = rng.uniform(-1, 1, (5, 35)).astype(np.float32)
    np.testing.assert_allclose(NumpyPolicy(pol.net)(obs), pol.act_norm(obs), atol=TOL)



# ---------------------------------------------------------------------------- acting
def test_robot_loop_equals_the_acting_function(trusted_ckpt):
    """50 control steps of a robot in the simulator driven by /act: every answer equals what
    CRARAgent gives for the same inputs. Robot a: correction off (the default); robot b gets
    the same inputs with the deploy-time correction on. Goals alternate between distance +
    angle and world x, y + pose."""
    ref_a, ref_b = reference_agent(trusted_ckpt), reference_agent(trusted_ckpt)
    env = NavEnv("train", ref_a.cfg.env)
    obs, info = env.reset(seed=11)
    seen_pred, corrected = [], 0
    with LiveServer(checkpoint=trusted_ckpt) as srv:
        reset = True
        for t in range(50):
            x, y, yaw = info["pose"]
            req = {"robot_id": "loop-a", "scan": info["scan"].tolist(), "reset": reset,
                   "velocity": {"v": env.v, "omega": env.omega}}
            if t % 2:
                req["goal"] = {"distance": info["goal_distance"], "angle": info["goal_bearing"]}
            else:
                req["goal"], req["pose"] = {"x": env.goal[0], "y": env.goal[1]}, {"x": x, "y": y, "yaw": yaw}
            got = srv.client.post("/act", json=req).json()
            got_b = srv.client.post("/act", json={**req, "robot_id": "loop-b", "correct": True}).json()
            if reset:
                ref_a.reset()
                ref_b.reset()
            for ref, g, corr in ((ref_a, got, False), (ref_b, got_b, True)):
                o = ref.observe(SensorInput.from_info(info))
                res = ref.act(o, correct=corr)
                assert g["corrected"] == res.corrected and g["correction_requested"] == corr
                np.testing.assert_allclose([g["v"], g["omega"]], res.action, atol=TOL)
                np.testing.assert_allclose(g["predicted_risk"], o.predicted, atol=TOL)
                assert g["risk_now"] == pytest.approx(o.risk_now, abs=1e-9)
            seen_pred.append(got["predicted_risk"])
            corrected += got_b["corrected"]
            obs, _, term, trunc, info = env.step([got["v"], got["omega"]])
            reset = term or trunc
            if reset:
                obs, info = env.reset(seed=12 + t)
    env.close()
    assert corrected > 0  # Algorithm 1 fired for robot b and matched the agent each time
    assert np.ptp(np.asarray(seen_pred), axis=0).max() > 0  # the predictor was exercised


def test_explicit_scan_stack_and_batch_equal_the_agent(trusted_ckpt):
    agent = reference_agent(trusted_ckpt)
    three = [scan_at(0, 0.4), scan_at(2, 0.5), scan_at(4, 0.9)]
    with LiveServer(checkpoint=trusted_ckpt, api_token=TOKEN) as srv:
        assert srv.client.get("/model").json()["rho_max"] == pytest.approx(agent.params.rho_max)
        got = srv.client.post("/act", headers=AUTH, json={**body("stack"), "scan": None, "scans": three}).json()
        for s in three:  # a fresh agent fed t-2, t-1, t holds the same stack
            o = agent.observe(sensor(s))
        res = agent.act(o, correct=False)
        np.testing.assert_allclose([got["v"], got["omega"]], res.action, atol=TOL)
        np.testing.assert_allclose(got["predicted_risk"], o.predicted, atol=TOL)
        # /act/batch: three robots in one call, two steps; each equals its own agent
        refs = {f"b{i}": reference_agent(trusted_ckpt) for i in range(3)}
        for k in range(2):
            reqs = [body(rid, k + i, correct=bool(i % 2)) for i, rid in enumerate(refs)]
            out = srv.client.post("/act/batch", headers=AUTH, json={"robots": reqs}).json()["results"]
            assert [r["robot_id"] for r in out] == list(refs)
            for req, r in zip(reqs, out, strict=True):
                ref = refs[req["robot_id"]]
                o = ref.observe(sensor(req["scan"]))
                res = ref.act(o, correct=req["correct"])
                np.testing.assert_allclose([r["v"], r["omega"]], res.action, atol=TOL)
                np.testing.assert_allclose(r["predicted_risk"], o.predicted, atol=TOL)
                assert r["corrected"] == res.corrected
        dup = srv.client.post("/act/batch", headers=AUTH, json={"robots": [body("x"), body("x")]})
        assert dup.status_code == 422 and "appears twice" in dup.text


def test_same_robot_twice_in_one_batch_is_stepped_in_order(trusted_ckpt):
    """Two calls of one robot that arrive together (plus another robot) are two steps in arrival
    order, each equal to the agent's, and one sub-batch runs the other robot with the first."""
    import asyncio
    from types import SimpleNamespace

    from services.api.acting import Batcher, RobotRegistry, StepInput
    from services.api.model import load_checkpoint_model

    model = load_checkpoint_model(trusted_ckpt)
    batcher = Batcher(SimpleNamespace(current=model), RobotRegistry(30, 100))

    def item(rid, k):
        return StepInput(rid, np.asarray(scan_at(k), np.float32), None, 6.0, 0.4, 0.5, 0.1, True, False)

    async def go():
        return await asyncio.gather(batcher.submit([item("x", 0)]), batcher.submit([item("x", 3), item("y", 1)]))

    (a,), (b, c) = asyncio.run(go())
    ref_x, ref_y = reference_agent(trusted_ckpt), reference_agent(trusted_ckpt)
    for ref, got, k in ((ref_x, a, 0), (ref_x, b, 3), (ref_y, c, 1)):
        s = scan_at(k)
        o = ref.observe(sensor(s))
        res = ref.act(o, correct=True)
        np.testing.assert_allclose([got.v, got.omega], res.action, atol=TOL)
        np.testing.assert_allclose(got.predicted, o.predicted, atol=TOL)
        assert got.corrected == res.corrected


def test_activating_another_config_starts_robots_afresh(run_dir, tmp_path):
    """A td3 checkpoint (no predictor) beside a crar one: switching the config gives the robot a
    new agent; predicted risk is zeros; answers equal that variant's acting function."""
    t = LocalTrainer(tiny_config("td3", episodes=1, warmup_steps=10, learning_starts=10), tmp_path / "td3",
                     progress=False, tensorboard=False)
    t.run(1)
    t.close()
    mixed = tmp_path / "mixed"
    shutil.copytree(tmp_path / "td3" / "checkpoints" / "ckpt-000001", mixed / "ckpt-000001")
    shutil.copytree(run_dir / "checkpoints" / "ckpt-000002", mixed / "ckpt-000002")
    with LiveServer(checkpoint=mixed, api_token=TOKEN) as srv:
        c = srv.client
        lst = {x["id"]: x for x in c.get("/checkpoints").json()["checkpoints"]}
        assert lst["ckpt-000002"]["active"] and not lst["ckpt-000001"]["compatible"]
        assert c.post("/act", json=body("r", 0), headers=AUTH).json()["model_id"] == "ckpt-000002"
        m = c.post("/checkpoints/ckpt-000001/activate", headers=AUTH).json()
        assert m["variant"] == "td3" and not m["has_predictor"]
        got = c.post("/act", json=body("r", 1), headers=AUTH).json()
    ref = reference_agent(mixed / "ckpt-000001")
    s = scan_at(1)
    o = ref.observe(sensor(s))
    res = ref.act(o, correct=False)
    assert got["predicted_risk"] == [0.0, 0.0, 0.0] and got["model_id"] == "ckpt-000001"
    np.testing.assert_allclose([got["v"], got["omega"]], res.action, atol=TOL)




def test_laser_scan_gives_what_the_equivalent_native_scan_gives(server):
    """A 360-beam, 360-degree LaserScan whose beam pairs hold the native scan's values (as
    each 2-degree sector's minimum) answers like the 180-beam scan; a 270-degree sensor reports
    its coverage."""
    import math

    native = scan_at(3)
    # sensor beam i looks at b = i - 1 degrees; sector k covers [2k - 1, 2k + 1): its two beams
    # read native[k] (b = 2k) and native[k] + 0.3 (b = 2k - 1), so their minimum is native[k]
    ranges = [native[(b // 2) % 180] if b % 2 == 0 else native[((b + 1) // 2) % 180] + 0.3
              for b in range(-1, 359)]
    laser = {"angle_min": math.radians(-1), "angle_increment": math.radians(1), "range_min": 0.05,
             "range_max": 12.0, "ranges": ranges}
    a = server.client.post("/act", headers=AUTH, json={**body("ls-a", 3), "reset": True}).json()
    b = server.client.post("/act", headers=AUTH, json={**body("ls-b"), "scan": None, "reset": True,
                                                       "laser_scan": laser}).json()
    assert (a["v"], a["omega"], a["predicted_risk"]) == (b["v"], b["omega"], b["predicted_risk"])
    assert a["scan_coverage"] == b["scan_coverage"] == 1.0
    wide = {"angle_min": -2.35619449, "angle_increment": 0.00436332313, "range_min": 0.02, "range_max": 30.0,
            "ranges": [2.0] * 1081}
    c = server.client.post("/act", headers=AUTH, json={**body("ls-c"), "scan": None, "laser_scan": wide}).json()
    assert 135 / 180 <= c["scan_coverage"] <= 137 / 180
    # ROS's inf / NaN travel as strings or null
    d = server.client.post("/act", headers=AUTH, json={**body("ls-d"), "scan": None, "laser_scan": {
        **laser, "ranges": ["inf"] * 100 + [None] * 10 + ["nan", "-inf"] + [3.0] * 248}})
    assert d.status_code == 200, d.text
