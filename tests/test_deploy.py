"""Deployment files, checked without a Docker engine or a cluster:
- docker-compose.yml validates against the Compose specification schema, and its services'
  declared commands with their declared environment train a cluster as local processes;
- every kustomize overlay renders and each object validates offline against the Kubernetes schemas;
- the Ray entrypoint runs through `ray job submit` against a local head on a port other than 6379.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import redis
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
SCHEMA = ROOT / "tests" / "data" / "compose-spec" / "compose_spec.json"


def compose_schema() -> dict:
    """The Compose specification JSON schema as docker-compose 1.29.2 ships it, vendored with
    its Apache-2.0 licence (tests/data/compose-spec/README.md); no network at test time."""
    return json.loads(SCHEMA.read_text())


_VAR = re.compile(r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}")


def interpolate(value: str, env: dict) -> str:
    """Compose variable interpolation: ${V}, ${V:-default}, ${V-default}, ${V:?error}, $$."""
    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, arg = m.group(1), m.group(2), m.group(3)
        val = env.get(name)
        if op in (":-", "-"):
            return arg if (val is None or (op == ":-" and val == "")) else val
        if op in (":?", "?"):
            if val is None or (op == ":?" and val == ""):
                raise ValueError(f"{name}: {arg}")
            return val
        return val or ""
    return _VAR.sub(sub, value)


def load_compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_file_validates_against_the_compose_spec():
    import jsonschema

    doc = load_compose()
    jsonschema.validate(doc, compose_schema())
    s = doc["services"]
    assert set(s) == {"redis", "learner", "actor", "evaluator", "api"}
    assert "ports" not in s["redis"]  # Redis is not published to the host
    assert "--requirepass" in s["redis"]["command"] and "--appendonly" in s["redis"]["command"]
    assert s["redis"]["healthcheck"] and s["api"]["healthcheck"]
    assert s["actor"]["deploy"]["replicas"] >= 2 and all(x.get("restart") for x in s.values())
    assert "/readyz" in " ".join(s["api"]["healthcheck"]["test"])
    assert "CRAR_API_TOKEN" in s["api"]["environment"]


def test_compose_interpolation_rules():
    assert interpolate("${A:-x}", {}) == "x" and interpolate("${A:-x}", {"A": "y"}) == "y"
    assert interpolate("a$$b", {}) == "a$b"
    with pytest.raises(ValueError, match="set it"):
        interpolate("${T:?set it}", {})


def service_processes(doc: dict, env: dict, data_dir: Path, redis_url: str) -> list[tuple[str, list[str], dict]]:
    """(name, argv, environment) for each crar service and replica, exactly as compose declares them,
    with the Redis address pointed at the test's server and /data volumes mapped to a temp dir."""
    out = []
    for name, svc in doc["services"].items():
        if name == "redis":
            continue
        e = {k: interpolate(str(v), env) for k, v in svc.get("environment", {}).items()}
        e = {k: v.replace("/data", str(data_dir)) for k, v in e.items()}
        e["CRAR_REDIS_URL"] = redis_url
        argv = [interpolate(a, env) for a in svc["command"]]
        assert argv[0] == "crar"
        argv = [str(Path(sys.executable).with_name("crar")), *argv[1:]]
        for i in range(svc.get("deploy", {}).get("replicas", 1)):
            out.append((f"{name}{i}", argv, e))
    return out


def test_compose_services_train_as_local_processes(tmp_path, redis_server):
    doc = load_compose()
    token = "test-token"
    env = {"CRAR_API_TOKEN": token, "CRAR_RUN_ID": "compose"}
    procs = []
    port = None
    try:
        for name, argv, e in service_processes(doc, env, tmp_path, redis_server.url):
            if name.startswith("api"):
                from tests.redis_server import free_port

                port = free_port()
                argv = [a if a != "8000" else str(port) for a in argv]
                argv = [a if a != "0.0.0.0" else "127.0.0.1" for a in argv]  # loopback only in tests
            log = (tmp_path / f"{name}.log").open("w")
            procs.append((name, subprocess.Popen(argv, env={**os.environ, **e, "PYTHONUNBUFFERED": "1"},
                                                 stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)))
        client = redis.Redis.from_url(redis_server.url)

        def status():
            raw = client.get("crar:compose:learner:status")
            return json.loads(raw) if raw else {}

        deadline = time.time() + 240
        first = None
        while time.time() < deadline:
            st = status()
            if st.get("updates", 0) > 0:
                first = first or st
                if st["weights_version"] > first["weights_version"] and st["env_steps"] > first["env_steps"]:
                    break
            assert all(p.poll() is None for _, p in procs), {n: (tmp_path / f"{n}.log").read_text()[-1500:]
                                                            for n, _ in procs}
            time.sleep(1.0)
        else:
            raise AssertionError({n: (tmp_path / f"{n}.log").read_text()[-1500:] for n, _ in procs})
        actors = client.hgetall("crar:compose:actors")
        assert len(actors) == doc["services"]["actor"]["deploy"]["replicas"]  # replicas got distinct ids
        if port is not None:
            check_api_serves_new_weights(port, token, client)
    finally:
        for _, p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for _, p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def check_api_serves_new_weights(port: int, token: str, client) -> None:
    import httpx

    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    body = {"robot_id": "r1", "scan": [3.5] * 180, "goal": {"distance": 5.0, "angle": 0.3},
            "velocity": {"v": 0.0, "omega": 0.0}}
    seen = set()
    deadline = time.time() + 120
    while time.time() < deadline:
        r = httpx.post(f"{base}/act", json=body, headers={"Authorization": f"Bearer {token}"}, timeout=5)
        assert r.status_code == 200, r.text
        seen.add(str(r.json()["model_version"]))
        if len(seen) >= 2:
            return
        time.sleep(1.0)
    raise AssertionError(f"/act kept serving one model version: {seen}")


# ---------------------------------------------------------------- kubernetes
def kustomize(path: Path) -> list[dict]:
    if shutil.which("kubectl"):
        out = subprocess.run(["kubectl", "kustomize", str(path)], capture_output=True, text=True, check=True).stdout
    else:
        out = subprocess.run(["kustomize", "build", str(path)], capture_output=True, text=True, check=True).stdout
    return [d for d in yaml.safe_load_all(out) if d]


@pytest.mark.parametrize("overlay", ["base", "overlays/large"])
def test_kustomize_renders_and_validates(overlay):
    import kubernetes_validate

    docs = kustomize(ROOT / "k8s" / overlay)
    kinds = sorted(f"{d['kind']}/{d['metadata']['name']}" for d in docs)
    assert {"StatefulSet/redis", "Deployment/learner", "Deployment/actor", "Deployment/evaluator", "Deployment/api",
            "Service/api",
            "Service/redis", "ConfigMap/crar-config", "Secret/crar-secrets",
            "PersistentVolumeClaim/checkpoints"} <= set(kinds)
    for d in docs:
        kubernetes_validate.validate(d, "1.30", strict=True)
    by = {f"{d['kind']}/{d['metadata']['name']}": d for d in docs}
    assert by["Deployment/learner"]["spec"]["replicas"] == 1
    api = by["Deployment/api"]["spec"]["template"]["spec"]["containers"][0]
    assert api["livenessProbe"]["httpGet"]["path"] == "/healthz" and api["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert by["Deployment/evaluator"]["spec"]["replicas"] == 1  # more would repeat each validation
    for name in ("Deployment/learner", "Deployment/actor", "Deployment/evaluator", "Deployment/api",
                 "StatefulSet/redis"):
        c = by[name]["spec"]["template"]["spec"]["containers"][0]
        assert c["resources"]["requests"] and c["resources"]["limits"]
    if overlay == "overlays/large":
        assert by["Deployment/actor"]["spec"]["replicas"] == 32


def test_rayjob_manifest():
    doc = yaml.safe_load((ROOT / "k8s" / "ray" / "rayjob.yaml").read_text())
    assert doc["apiVersion"] == "ray.io/v1" and doc["kind"] == "RayJob"
    assert doc["spec"]["entrypoint"].startswith("python -m services.ray_job")
    head = doc["spec"]["rayClusterSpec"]["headGroupSpec"]["rayStartParams"]
    assert head["port"] != "6379" and head["dashboard-host"] == "127.0.0.1"
    # the pod templates are core PodSpecs: validate them as Pods
    import kubernetes_validate

    spec = doc["spec"]["rayClusterSpec"]
    for tmpl in [spec["headGroupSpec"]["template"], *[g["template"] for g in spec["workerGroupSpecs"]]]:
        pod = {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": "p"}, "spec": tmpl["spec"]}
        kubernetes_validate.validate(pod, "1.30", strict=True)


# ---------------------------------------------------------------- ray
@pytest.fixture
def ray_head():
    import tempfile

    from tests.redis_server import free_port

    short_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay under 107 chars

    if shutil.which("ray", path=str(Path(sys.executable).parent)) is None:
        pytest.fail("ray is not installed: pip install -e '.[ray]' (as .ci/run does)")
    ray_bin = str(Path(sys.executable).with_name("ray"))
    port, dash = free_port(), free_port()
    assert port != 6379
    import secrets

    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16),
           "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run([ray_bin, "start", "--head", "--port", str(port), "--dashboard-host", "127.0.0.1",
                    "--dashboard-port", str(dash), "--num-cpus", "4", "--include-dashboard", "true",
                    "--temp-dir", short_tmp], env=env, check=True, capture_output=True, timeout=180)
    yield ray_bin, f"http://127.0.0.1:{dash}", env
    subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True, timeout=120)
    shutil.rmtree(short_tmp, ignore_errors=True)


def test_ray_job_submit_runs_actors_and_learner(ray_head, redis_server, tmp_path):
    """The learner, 2 actors and the evaluator as Ray actors (the head has 4 logical CPUs: one each)."""
    from tests.test_distributed import Cluster

    ray_bin, address, env = ray_head
    cfg_file = Cluster(tmp_path, redis_server.url, run_id="ray").cfg_file  # the distributed tests' tiny config
    runtime = {"env_vars": {"CRAR_REDIS_URL": redis_server.url, "CRAR_RUN_ID": "ray",
                            "CRAR_CHECKPOINT_DIR": str(tmp_path / "ckpt"), "CRAR_RUN_DIR": str(tmp_path / "run"),
                            "CRAR_CONFIG_FILE": str(cfg_file), "CRAR_EVAL_EVERY": "2", "CRAR_TORCH_THREADS": "1"}}
    out = subprocess.run([ray_bin, "job", "submit", "--address", address, "--working-dir", str(ROOT),
                          "--runtime-env-json", json.dumps(runtime), "--", "python", "-m", "services.ray_job",
                          "--actors", "2", "--duration", "40"],
                         env=env, capture_output=True, text=True, timeout=400, cwd=ROOT)
    assert out.returncode == 0 and "succeeded" in out.stdout + out.stderr, out.stdout[-3000:] + out.stderr[-3000:]
    from crar_common import jit

    # the job compiled the acting kernels once, before its workers started (they load them from the cache)
    assert not jit.ENABLED or "acting kernels ready in" in out.stdout + out.stderr
    client = redis.Redis.from_url(redis_server.url)
    assert client.xlen("crar:ray:replay") > 0
    assert int(client.hget("crar:ray:weights", "version")) >= 1
    summary = json.loads(next(x for x in out.stdout.splitlines() if x.startswith('{"actors"')))
    assert len(summary["actors"]) == 2 and summary["learner"]["received"] > 0
    # the evaluator validated at least once, and the learner wrote it into the run's metrics.jsonl
    assert summary["evaluator"]["evaluations"] >= 1, summary["evaluator"]
    evals = [r["eval"] for r in map(json.loads, (tmp_path / "run" / "metrics.jsonl").read_text().splitlines())
             if "eval" in r]
    assert evals and evals[0]["episode"] >= 2 and abs(evals[0]["SR"] + evals[0]["CR"] + evals[0]["TR"] - 1) < 1e-9
    # a job asking for more CPUs than the head has (learner 1 + 4 actors = 5 of 4) says so, and the
    # actor that never gets a CPU is killed --grace s after the end instead of holding the job forever
    out = subprocess.run([ray_bin, "job", "submit", "--address", address, "--working-dir", str(ROOT),
                          "--runtime-env-json", json.dumps(runtime), "--", "python", "-m", "services.ray_job",
                          "--actors", "4", "--no-evaluator", "--duration", "10", "--grace", "20"],
                         env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    text = out.stdout + out.stderr
    assert out.returncode == 0 and "succeeded" in text, text[-3000:]
    assert "asks for 5 CPUs" in text and "1 actor(s) not done 20 s after the end" in text, text[-3000:]
    summary = json.loads(next(x for x in out.stdout.splitlines() if x.startswith('{"actors"')))
    assert len(summary["actors"]) == 3 and summary["unscheduled_actors"] == 1 and summary["evaluator"] is None
    assert summary["learner"]["received"] > 0
