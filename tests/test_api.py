"""The HTTP API through a real uvicorn server on a free loopback port and an httpx client: endpoints,
hot swaps, Redis. Checkpoints are real (tests/api_support.py)."""

from __future__ import annotations

import hashlib
import json
import shutil
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from crar_common import checkpoint as ckpt
from crar_common.transport.keys import Keys
from crar_common.transport.weights import RedisWeightStore
from tests.api_support import (
    AUTH,
    TOKEN,
    LiveServer,
    body,
)
from tests.test_training import tiny_config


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
    import re

    for page in ("/docs", "/redoc"):  # offline: every asset comes from this server, none from a CDN
        html = c.get(page).text
        assets = re.findall(r'(?:src|href)=["\']([^"\']+)["\']', html)
        assert assets and not [a for a in assets if a.startswith(("http:", "https:", "//"))], (page, assets)
        for a in assets:
            r = c.get(a)
            assert r.status_code == 200 and len(r.content) > 1000, (page, a, r.status_code)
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




def test_only_listed_checkpoints_can_be_activated_or_downloaded():
    """With --checkpoint models/paper/crar-s0, /checkpoints lists that one; its sibling models (td3-s0,
    ddpg-s0) are neither activatable nor downloadable."""
    root = Path(__file__).resolve().parents[1] / "models" / "paper"
    with LiveServer(checkpoint=root / "crar-s0", api_token=TOKEN) as srv:
        c = srv.client
        listed = [x["id"] for x in c.get("/checkpoints").json()["checkpoints"]]
        assert listed == ["crar-s0"]
        for sibling in ("td3-s0", "ddpg-s0"):
            assert c.get(f"/checkpoints/{sibling}").status_code == 404
            assert c.get(f"/checkpoints/{sibling}/weights", headers=AUTH).status_code == 404
            assert c.post(f"/checkpoints/{sibling}/activate", headers=AUTH).status_code == 404
        assert c.post("/checkpoints/crar-s0/activate", headers=AUTH).status_code == 200
        assert c.get("/checkpoints/crar-s0/weights", headers=AUTH).status_code == 200


def test_the_server_writes_each_response_in_one_piece():
    """CoalescingHttpTools' transport: a header block waits for the body and both go out in one
    write; a header block alone goes out at the end of the loop turn; close() sends what is held."""
    import asyncio

    from services.api.server import _CoalescingTransport

    class Recorder:
        def __init__(self):
            self.writes, self.closed = [], False

        def write(self, data):
            self.writes.append(data)

        def close(self):
            self.closed = True

        def is_closing(self):
            return self.closed

    async def go():
        loop = asyncio.get_running_loop()
        rec = Recorder()
        t = _CoalescingTransport(rec, loop)
        t.write(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n")
        t.write(b"{}")
        assert rec.writes == [b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}"]
        t.write(b"HTTP/1.1 204 No Content\r\n\r\n")
        assert len(rec.writes) == 1
        await asyncio.sleep(0)
        assert rec.writes[-1] == b"HTTP/1.1 204 No Content\r\n\r\n"
        t.write(b"HTTP/1.1 408 Request Timeout\r\n\r\n")
        t.close()
        assert rec.writes[-1].startswith(b"HTTP/1.1 408") and rec.closed and t.is_closing()
        t.write(b"chunk")  # a body write without a held header goes straight through
        assert rec.writes[-1] == b"chunk"

    asyncio.run(go())
