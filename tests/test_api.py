"""The HTTP API through a real uvicorn server on a free loopback port and an httpx client.

Checkpoints are real: a tiny CRAR config trained for two episodes (tests/test_training.py).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
import uvicorn

from crar_common.acting import ActingParams, SensorInput, build_observation
from crar_common.agent import CRARAgent
from crar_common.agents.kernels import BatchRiskPredictor, NumpyPolicy
from crar_common.agents.policy import InferencePolicy
from crar_common.env.nav_env import NavEnv
from crar_common.run_config import CRARConfig, make_config
from crar_common.training import checkpoint as ckpt
from crar_common.training.local import LocalTrainer
from crar_common.transport.keys import Keys
from crar_common.transport.weights import RedisWeightStore
from services.api.app import create_app
from services.api.settings import APISettings, build_settings
from tests.redis_server import free_port
from tests.test_training import tiny_config

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TOL = 1e-5  # NumPy kernels vs the agent's torch policy: float32 rounding


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A real run: two tiny episodes, one checkpoint after each (ckpt-000001, ckpt-000002)."""
    d = tmp_path_factory.mktemp("run")
    t = LocalTrainer(tiny_config("crar", episodes=2, checkpoint_every=1), d, progress=False, tensorboard=False)
    t.run(2)
    t.close()
    assert [p.name for p in ckpt.list_checkpoints(d / "checkpoints")] == ["ckpt-000001", "ckpt-000002"]
    return d


@pytest.fixture(scope="module")
def trusted_ckpt(run_dir, tmp_path_factory) -> Path:
    """ckpt-000002 with horizons t+1, t+2 marked trusted, so risk' in the state is the
    prediction (eq. 25) and the predictor's output reaches the action; and a low [k_risk] so
    Algorithm 1 fires in an ordinary episode (meta.json is not among the checksummed files)."""
    dst = tmp_path_factory.mktemp("trusted") / "checkpoints" / "ckpt-000002"
    shutil.copytree(run_dir / "checkpoints" / "ckpt-000002", dst)
    meta = json.loads((dst / "meta.json").read_text())
    meta["trusted"] = [True, True, False]
    meta["config"]["risk"]["k_risk"] = 0.08
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


class LiveServer:
    """create_app(settings) under uvicorn in a background thread, on a free port."""

    def __init__(self, **settings) -> None:
        self.settings = APISettings(**settings)
        self.app = create_app(self.settings)
        self.port = free_port()
        self.server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=self.port,
                                                    log_level="warning", access_log=False))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.url = f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> LiveServer:
        self.thread.start()
        deadline = time.time() + 30
        while not self.server.started:
            if not self.thread.is_alive() or time.time() > deadline:
                raise RuntimeError("server did not start")
            time.sleep(0.02)
        self.client = httpx.Client(base_url=self.url, timeout=10)
        return self

    def __exit__(self, *exc) -> None:
        self.client.close()
        self.server.should_exit = True
        self.thread.join(15)


@pytest.fixture(scope="module")
def server(run_dir):
    with LiveServer(checkpoint=run_dir, api_token=TOKEN, max_body_bytes=65536, poll_s=0.2) as srv:
        yield srv


class _TorchPolicy:
    """The torch PolicyNet behind the kernel interface: an independent reference for the NumPy
    kernels the API and evaluation run."""

    def __init__(self, net):
        self.net = net

    def __call__(self, obs):
        with torch.inference_mode():
            return self.net(torch.from_numpy(np.asarray(obs, np.float32))).numpy()


class _TorchPredictor:
    def __init__(self, net):
        self.net = net

    def batch(self, scans, feats):
        with torch.inference_mode():
            return self.net(torch.from_numpy(scans), torch.from_numpy(feats)).clamp(0, 1).numpy()


def reference_agent(path: Path) -> CRARAgent:
    """The acting core on the checkpoint's torch networks (not the API's NumPy kernels)."""
    meta = ckpt.read_meta(path)
    cfg = CRARConfig.from_dict(meta["config"])
    pol = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
    pol.load_state_dict(ckpt.load_weights(path))
    params = ActingParams(cfg, _TorchPolicy(pol.net), _TorchPredictor(pol.predictor) if pol.predictor else None,
                          tuple(meta["trusted"]), cfg.env.rho_max)
    return CRARAgent(params)


def scan_at(k: int, near: float = 0.6) -> list[float]:
    """A scan with an obstacle ahead-left whose distance changes with k."""
    ang = np.arange(180) * 2.0
    r = np.full(180, 3.5)
    r[(ang > 10) & (ang < 60)] = near + 0.05 * (k % 7)
    return r.tolist()


def body(robot: str, k: int = 0, **extra) -> dict:
    return {"robot_id": robot, "scan": scan_at(k), "goal": {"distance": 6.0, "angle": 0.4},
            "velocity": {"v": 0.5, "omega": 0.1}, **extra}


def sensor(scan) -> SensorInput:
    """What body() sends: goal 6 m at 0.4 rad, moving at (0.5 m/s, 0.1 rad/s)."""
    return SensorInput(np.asarray(scan, np.float32), 6.0, 0.4, 0.5, 0.1)


def test_observation_builder_matches_the_layout_written_out():
    cfg = make_config("crar")
    rng = np.random.default_rng(3)
    for _ in range(5):
        scan = rng.uniform(0.0, 5.0, 180).astype(np.float32)
        rho, phi, v, om = rng.uniform(0, 80), rng.uniform(-3, 3), rng.uniform(0, 2), rng.uniform(-2, 2)
        got = build_observation(SensorInput(scan, rho, phi, v, om), cfg.env.robot, cfg.env.rho_max)
        np.testing.assert_array_equal(got, obs_for(scan, cfg.env.rho_max, rho, phi, v, om, cfg))


def obs_for(scan, rho_max: float, rho: float, phi: float, v: float, omega: float, cfg: CRARConfig) -> np.ndarray:
    """Observation by the env's layout (crar_common.env.nav_env), written out independently."""
    r = cfg.env.robot
    s = np.clip(np.asarray(scan, np.float32), r.l_min, r.l_max)
    o = np.zeros(35, np.float32)
    o[:30] = np.minimum(r.l_max, s.reshape(-1, r.n_alpha).mean(axis=1)) / r.l_max
    o[30], o[31], o[32], o[33] = min(1.0, rho / rho_max), phi / np.pi, v / r.v_max, omega / r.omega_max
    return o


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


# ---------------------------------------------------------------------------- endpoints
def test_health_ready_model_docs_and_metrics(server):
    c = server.client
    assert c.get("/healthz").json() == {"status": "ok"}
    ready = c.get("/readyz").json()
    assert ready["ready"] and ready["model_id"] == "ckpt-000002"  # follows the newest
    m = c.get("/model").json()
    cfg = tiny_config("crar", episodes=2, checkpoint_every=1)
    assert m["config_hash"] == cfg.hash
    assert m["rho_max"] == pytest.approx(cfg.env.rho_max) == pytest.approx(np.hypot(40.0, 60.0))  # the hall
    assert "swagger" in c.get("/docs").text.lower()
    schema = c.get("/openapi.json").json()
    assert {"/act", "/act/batch", "/status", "/checkpoints/{ckpt_id}/activate"} <= set(schema["paths"])
    assert "ActRequest" in schema["components"]["schemas"]
    assert c.post("/act", json=body("metrics-robot"), headers=AUTH).status_code == 200
    text = c.get("/metrics").text
    assert 'crar_api_requests_total{method="POST",route="/act",status="200"}' in text
    version = ckpt.read_meta(server.settings.checkpoint / "checkpoints" / "ckpt-000002")["weights_version"]
    assert "crar_api_request_seconds_bucket" in text and f"crar_api_model_version {float(version)}" in text
    assert "crar_api_redis_up -1.0" in text and "crar_api_ready 1.0" in text


def test_status_without_redis(server):
    st = server.client.get("/status").json()
    assert st["redis"] == {"configured": False, "reachable": None, "error": None, "run_id": "default"}
    assert st["learner"] is None and st["actors"] == [] and st["model"]["model_id"].startswith("ckpt-")
    assert st["model"]["episode"] in (1, 2) and st["robots"]["ttl_s"] == 30.0


def test_checkpoints_list_detail_download(server, run_dir):
    c = server.client
    lst = c.get("/checkpoints").json()
    ids = [x["id"] for x in lst["checkpoints"]]
    assert ids == ["ckpt-000001", "ckpt-000002"] and all(x["compatible"] for x in lst["checkpoints"])
    d = c.get("/checkpoints/ckpt-000001").json()
    assert d["verified"] and d["episode"] == 1 and d["config"]["variant"]["name"] == "crar"
    assert d["heldout_mse"] == [None, None, None]  # inf before any evaluation: JSON null
    assert "rng" not in d
    assert c.get("/checkpoints/ckpt-000001/weights").status_code == 401
    w = c.get("/checkpoints/ckpt-000001/weights", headers=AUTH)
    assert w.status_code == 200 and w.headers["content-type"] == "application/octet-stream"
    want = (run_dir / "checkpoints/ckpt-000001/weights.safetensors").read_bytes()
    assert w.content == want and w.headers["x-weights-sha256"] == hashlib.sha256(want).hexdigest()
    for bad in ("ckpt-999999", "..", "ckpt-000001.tmp", "%2e%2e%2fetc"):
        assert c.get(f"/checkpoints/{bad}").status_code in (404, 422), bad


def test_activate_pins_and_follow_unpins(server):
    c = server.client
    assert c.post("/checkpoints/ckpt-000001/activate").status_code == 401
    r = c.post("/checkpoints/ckpt-000001/activate", headers=AUTH)
    assert r.status_code == 200 and r.json()["model_id"] == "ckpt-000001"
    time.sleep(0.5)  # several polls: a pinned model stays
    assert c.post("/act", json=body("pin-robot"), headers=AUTH).json()["model_id"] == "ckpt-000001"
    st = c.get("/status").json()
    assert st["pinned"] == "ckpt-000001" and not st["follow"]
    assert c.post("/checkpoints/ckpt-404/activate", headers=AUTH).status_code == 404
    assert c.post("/model/follow").status_code == 401
    assert c.post("/model/follow", headers=AUTH).json()["model_id"] == "ckpt-000002"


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


def _stream(url: str, robot: str, stop: threading.Event, out: list) -> None:
    with httpx.Client(base_url=url, timeout=10) as c:
        k = 0
        while not stop.is_set():
            try:
                r = c.post("/act", json=body(robot, k), headers=AUTH)
                out.append((r.status_code, r.json().get("model_id") if r.status_code == 200 else r.text))
            except httpx.HTTPError as e:  # a dropped request counts as a failure
                out.append((0, repr(e)))
            k += 1


def test_hot_swap_by_activation_drops_no_request(run_dir):
    with LiveServer(checkpoint=run_dir, api_token=TOKEN) as srv:
        stop, outs = threading.Event(), [[] for _ in range(3)]
        threads = [threading.Thread(target=_stream, args=(srv.url, f"s{i}", stop, outs[i])) for i in range(3)]
        for th in threads:
            th.start()
        for name in ("ckpt-000001", "ckpt-000002", "ckpt-000001"):
            time.sleep(0.4)
            assert srv.client.post(f"/checkpoints/{name}/activate", headers=AUTH).status_code == 200
        time.sleep(0.4)
        stop.set()
        for th in threads:
            th.join(10)
        results = [x for o in outs for x in o]
        assert len(results) > 30 and all(code == 200 for code, _ in results), results[:5]
        assert {"ckpt-000001", "ckpt-000002"} <= {mid for _, mid in results}
        assert results[-1][1] == "ckpt-000001"
        assert srv.client.get("/status").json()["model_swaps"] == 3


def test_hot_swap_from_redis_weights_and_cluster_status(run_dir, redis_server, redis_client):
    keys = Keys("apitest")
    now = time.time()
    redis_client.set(keys.learner_status, json.dumps({
        "updates": 120, "env_steps": 4000, "episodes": 30, "received": 4000, "replay_size": 3900,
        "sigma_stage": 2, "heldout_mse": [0.004, 0.02, float("inf")], "trusted": [True, False, False],
        "losses": {"critic": 1.5}, "updates_per_s": 40.0, "transitions_per_s": 300.0, "policy_lag": 2,
        "weights_version": 0, "time": now, "checkpoint": "ckpt-000002"}))
    for aid, sr, alive in (("0", 0.5, True), ("1", 0.25, True), ("2", 1.0, False)):
        redis_client.hset(keys.actors, aid, json.dumps({"actor_id": aid, "time": now, "env_steps": 100, "episodes": 3,
                                                        "success_rate": sr, "k_eta": 1, "correction_on": True,
                                                        "weights_version": 0, "pending_rows": 0, "sent": 90}))
        if alive:
            redis_client.set(keys.actor_alive(aid), "1", ex=60)
    with LiveServer(checkpoint=run_dir, redis_url=redis_server.url, run_id="apitest", poll_s=0.1,
                    api_token=TOKEN) as srv:
        st = srv.client.get("/status").json()
        assert st["redis"]["reachable"] is True
        assert st["learner"]["updates"] == 120 and st["learner"]["heldout_mse"] == [0.004, 0.02, None]
        assert st["actors_alive"] == 2 and st["success_rate"] == pytest.approx(0.375)
        assert [a["alive"] for a in st["actors"]] == [True, True, False] and st["actors"][0]["k_eta"] == 1
        cfg_hash = srv.client.get("/model").json()["config_hash"]
        store = RedisWeightStore(redis_client, keys, cfg_hash)
        stop, out = threading.Event(), []
        th = threading.Thread(target=_stream, args=(srv.url, "r-swap", stop, out))
        th.start()
        try:
            time.sleep(0.3)
            weights = ckpt.load_weights(run_dir / "checkpoints" / "ckpt-000001")
            for v in (1, 2):
                assert store.publish(weights, trusted=[True, False, False], sigma_stage=2) == v
                deadline = time.time() + 10
                while not (out and out[-1][1] == f"redis:v{v}") and time.time() < deadline:
                    time.sleep(0.05)
            RedisWeightStore(redis_client, keys, "another-config0").publish(weights)  # refused
            time.sleep(0.4)
        finally:
            stop.set()
            th.join(10)
        assert out and all(code == 200 for code, _ in out)
        assert out[-1][1] == "redis:v2"  # the foreign-config v3 was not loaded
        m = srv.client.get("/model").json()
        assert m["source"] == "redis" and m["trusted"] == [True, False, False] and m["sigma_stage"] == 2
        assert "refused" in srv.client.get("/status").json()["last_model_error"]


def test_redis_weights_before_any_checkpoint(run_dir, tmp_path, redis_server, redis_client):
    """A learner that has published weights but written no checkpoint yet: the config comes
    from the settings (CRAR_CONFIG_FILE here, as the learner reads it) and /act serves them."""
    cfg = tiny_config("crar", episodes=2, checkpoint_every=1)
    (tmp_path / "config.json").write_text(json.dumps(cfg.to_dict()))
    keys = Keys("early")
    weights = ckpt.load_weights(run_dir / "checkpoints" / "ckpt-000002")
    with LiveServer(checkpoint=tmp_path / "checkpoints", redis_url=redis_server.url, run_id="early",
                    config_file=tmp_path / "config.json", poll_s=0.1) as srv:
        assert srv.client.get("/readyz").status_code == 503
        RedisWeightStore(redis_client, keys, cfg.hash).publish(weights, trusted=[True, False, False], sigma_stage=1)
        deadline = time.time() + 10
        while srv.client.get("/readyz").status_code != 200 and time.time() < deadline:
            time.sleep(0.05)
        r = srv.client.post("/act", json=body("early"))
        assert r.status_code == 200 and r.json()["model_id"] == "redis:v1"
        assert srv.client.get("/model").json()["trusted"] == [True, False, False]


def test_redis_down_keeps_serving(run_dir, redis_server):
    with LiveServer(checkpoint=run_dir, redis_url=redis_server.url, poll_s=0.1, redis_timeout_s=0.3) as srv:
        c = srv.client
        assert c.get("/status").json()["redis"]["reachable"] is True
        redis_server.stop()
        for k in range(5):
            assert c.post("/act", json=body("no-redis", k)).status_code == 200
        st = c.get("/status").json()
        assert st["redis"]["reachable"] is False and st["redis"]["error"]
        assert st["model"] is not None and st["learner"] is None
        time.sleep(0.3)
        assert "crar_api_redis_up 0.0" in c.get("/metrics").text
        assert c.get("/checkpoints").status_code == 200  # the directory still lists
        assert c.get("/readyz").status_code == 200


def test_not_ready_until_a_checkpoint_appears_and_robots_expire(run_dir, tmp_path):
    empty = tmp_path / "checkpoints"
    empty.mkdir()
    with LiveServer(checkpoint=empty, poll_s=0.1, robot_ttl_s=0.5) as srv:
        c = srv.client
        assert c.get("/readyz").status_code == 503
        assert c.post("/act", json=body("early")).status_code == 503
        shutil.copytree(run_dir / "checkpoints" / "ckpt-000001", empty / "ckpt-000001")
        deadline = time.time() + 10
        while c.get("/readyz").status_code != 200 and time.time() < deadline:
            time.sleep(0.05)
        assert c.post("/act", json=body("early")).status_code == 200
        assert c.get("/status").json()["robots"]["tracked"] == 1
        time.sleep(1.0)
        robots = c.get("/status").json()["robots"]
        assert robots["tracked"] == 0 and robots["expired"] == 1


# ---------------------------------------------------------------------------- bad input, auth
DROP = object()  # a BAD entry that removes the field


def _scan(n=180, value=2.0):
    return [value] * n


BAD = [
    ("short scan", {"scan": _scan(179)}, "at least 180"),
    ("long scan", {"scan": _scan(181)}, "at most 180"),
    ("negative range", {"scan": [*_scan(179), -0.5]}, "greater than or equal to 0"),
    ("unknown field", {"speed": 1}, "Extra inputs are not permitted"),
    ("scan and scans", {"scans": [_scan()] * 3}, "exactly one of scan"),
    ("two scans", {"scan": DROP, "scans": [_scan()] * 2}, "at least 3"),
    ("half a goal", {"goal": {"distance": 3.0}}, "needs both distance"),
    ("world goal, no pose", {"goal": {"x": 1.0, "y": 2.0}}, "needs the robot's pose"),
    ("negative distance", {"goal": {"distance": -1.0, "angle": 0.0}}, "greater than or equal to 0"),
    ("bad robot id", {"robot_id": "a b/../c"}, "should match pattern"),
    ("velocity as text", {"velocity": {"v": "fast", "omega": 0}}, "valid number"),
    ("missing velocity", {"velocity": DROP}, "velocity"),
    ("scan of text", {"scan": ["far"] * 180}, "valid number"),
]


@pytest.mark.parametrize("name,change,msg", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_422_and_the_server_keeps_serving(server, name, change, msg):
    req = {k: v for k, v in {**body("bad"), **change}.items() if v is not DROP}
    r = server.client.post("/act", json=req, headers=AUTH)
    assert r.status_code == 422, r.text
    assert msg in r.text, r.text
    assert server.client.post("/act", json=body("good"), headers=AUTH).status_code == 200


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_are_422(server, token):
    raw = json.dumps(body("nan")).replace('"angle": 0.4', f'"angle": {token}')
    r = server.client.post("/act", content=raw, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "goal", "angle"], r.text
    raw = json.dumps(body("nan")).replace("3.5,", f"{token},", 1)
    assert server.client.post("/act", content=raw, headers=AUTH).status_code == 422


def test_malformed_and_oversized_bodies_are_422(server):
    c = server.client
    for raw in (b"", b"{", b"[]", b'"text"', b"\xff\xfe"):
        r = c.post("/act", content=raw, headers=AUTH)
        assert r.status_code == 422, (raw, r.text)
    big = json.dumps({"robots": [body(f"r{i}") for i in range(100)]}).encode()  # ~ 100 kB > 64 KiB
    assert len(big) > 65536
    r = c.post("/act/batch", content=big, headers=AUTH)
    assert r.status_code == 422 and "exceeds the limit of 65536 bytes" in r.text

    def chunks():
        for i in range(0, len(big), 8192):
            yield big[i:i + 8192]

    r = c.post("/act/batch", content=chunks(), headers=AUTH)  # chunked: no Content-Length
    assert r.status_code == 422 and "exceeds the limit" in r.text
    small = json.dumps({"robots": [body("chunked")]}).encode()
    r = c.post("/act/batch", content=iter([small[:100], small[100:]]), headers=AUTH)
    assert r.status_code == 200, r.text
    assert c.post("/act", json=body("after"), headers=AUTH).status_code == 200


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong-token-0123456789"},
                                     {"Authorization": TOKEN}, {"Authorization": f"Basic {TOKEN}"}])
def test_token_required_on_act_and_mutations(server, headers):
    c = server.client
    for method, path, kw in (("POST", "/act", {"json": body("auth")}),
                             ("POST", "/act/batch", {"json": {"robots": [body("auth")]}}),
                             ("POST", "/checkpoints/ckpt-000002/activate", {}),
                             ("POST", "/model/follow", {}),
                             ("GET", "/checkpoints/ckpt-000002/weights", {})):
        r = c.request(method, path, headers=headers, **kw)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", (path, r.text)
    bad_body = c.post("/act", json={"nonsense": 1}, headers=headers)
    assert bad_body.status_code == 401  # auth before validation: nothing about the schema leaks
    for path in ("/healthz", "/readyz", "/status", "/checkpoints", "/metrics", "/model"):
        assert c.get(path, headers=headers).status_code == 200, path


def test_python_m_services_api_serves(run_dir):
    """The real entry point: settings from the environment and flags, uvicorn, one /act."""
    import os
    import subprocess
    import sys

    port = free_port()
    env = {**os.environ, "CRAR_API_TOKEN": TOKEN, "CRAR_LOG_LEVEL": "WARNING"}
    proc = subprocess.Popen([sys.executable, "-m", "services.api", "--host", "127.0.0.1", "--port", str(port),
                             "--checkpoint", str(run_dir)], cwd=Path(__file__).resolve().parents[1], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        r = httpx.post(f"http://127.0.0.1:{port}/act", json=body("cli"), headers=AUTH, timeout=5)
        assert r.status_code == 200 and r.json()["model_id"] == "ckpt-000002"
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode in (0, -15), out  # uvicorn shuts down, then re-raises SIGTERM


def test_settings_fail_fast():
    with pytest.raises(SystemExit):
        build_settings(checkpoint="x", redis_url="http://not-redis")
    assert build_settings(checkpoint="x", api_token="").token is None  # empty: no auth
    with pytest.raises(SystemExit):
        build_settings(checkpoint="x", run_id="bad id")


def test_fuzz_from_the_openapi_schema_no_5xx(server):
    """schemathesis over every operation, valid and invalid inputs: never a 5xx."""
    import schemathesis  # a dev dependency: the fuzz run must not be skipped
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis.errors import Unsatisfiable

    schema = schemathesis.openapi.from_dict(server.client.get("/openapi.json").json())
    failures, calls, statuses = [], 0, {}
    for result in schema.get_all_operations():
        op = result.ok()
        for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE):
            @settings(max_examples=6, deadline=None, database=None, phases=[Phase.generate], derandomize=True,
                      suppress_health_check=list(HealthCheck))
            @given(case=op.as_strategy(generation_mode=mode))
            def run(case):
                nonlocal calls
                resp = case.call(base_url=server.url, headers=AUTH, timeout=10)
                calls += 1
                statuses[resp.status_code] = statuses.get(resp.status_code, 0) + 1
                if resp.status_code >= 500:
                    failures.append((case.method, case.formatted_path, resp.status_code, resp.text[:200]))

            try:
                run()
            except Unsatisfiable:  # nothing to make invalid (no parameters, no body)
                assert mode == schemathesis.GenerationMode.NEGATIVE, op.label
    assert calls > 50 and not failures, failures
    assert statuses.get(200) and statuses.get(422), statuses  # valid and invalid inputs both reached
    assert server.client.get("/healthz").status_code == 200
