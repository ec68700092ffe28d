"""The compose stack for real: build the image and run the cluster in containers.

    python tests/e2e/compose.py [--keep] [--timeout 600]

Run by .ci/run on every submission, as root on a Debian machine (it installs what is missing):
  1. the engine: Debian's docker.io and docker-compose, and dockerd started with
     ``--iptables=false --ip6tables=false --bridge=none`` when none answers (stopped at the end);
  2. the base: ``debootstrap --variant=minbase`` of bookworm with python3, python3-venv and
     redis-server, ``docker import``-ed as crar-base:bookworm (skipped when it exists);
  3. ``docker-compose build`` then ``up -d --scale actor=2`` (the README's line, split: with the
     crar image as Redis and no registry, a fresh engine's ``up --build`` pulls it first), the crar image as
     Redis (no registry) and free host ports; pip in the build trusts the host's CA bundle and
     takes the local CPU torch wheel (docker/extra/, git-ignored);
  4. every container healthy, the evaluator's too (their healthchecks run: redis-cli ping,
     ``crar alive``, /readyz);
  5. the learner's env steps and weights version grow (read through the API's /status);
  6. /act answers from the API container with a model version the learner published;
  7. ``docker kill`` one actor: training goes on with the other; Docker's restart policy treats
     a kill as a manual stop, so ``compose up -d`` starts it again, and it rejoins (healthy, two
     actors alive, env steps growing);
  8. ``down -v``.
Each stage prints its duration; on a failure the containers' last log lines are printed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROJECT = "crare2e"
BASE = "crar-base:bookworm"
TOKEN = "e2e-token"


def sh(*cmd: str, check: bool = True, capture: bool = False, env: dict | None = None, timeout: float | None = None):
    r = subprocess.run(cmd, cwd=ROOT, text=True, capture_output=capture, env=env, timeout=timeout)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {(r.stderr or '')[-2000:] if capture else ''}")
    return r


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stages:
    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.rows: list[tuple[str, float]] = []

    @contextlib.contextmanager
    def stage(self, name: str):
        t = time.monotonic()
        print(f"== {name}", flush=True)
        yield
        self.rows.append((name, time.monotonic() - t))
        print(f"   {name}: {time.monotonic() - t:.1f} s", flush=True)

    def summary(self) -> None:
        print("stage durations:")
        for name, dt in self.rows:
            print(f"  {dt:7.1f} s  {name}")
        print(f"  {time.monotonic() - self.t0:7.1f} s  in all", flush=True)


def ensure_engine() -> subprocess.Popen | None:
    missing = [p for p, exe in (("docker.io", "dockerd"), ("docker-compose", "docker-compose"),
                                ("debootstrap", "debootstrap")) if not shutil.which(exe)]
    if missing:
        sh("apt-get", "install", "-y", "-q", *missing, env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
    if sh("docker", "info", check=False, capture=True).returncode == 0:
        return None
    log = open(tempfile.gettempdir() + "/crar-e2e-dockerd.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(["dockerd", "--iptables=false", "--ip6tables=false", "--bridge=none",
                             "--storage-driver=overlay2"], stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while sh("docker", "info", check=False, capture=True).returncode != 0:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("dockerd did not start: " + Path(log.name).read_text()[-2000:])
        time.sleep(0.5)
    return proc


def ensure_base() -> None:
    if sh("docker", "image", "inspect", BASE, check=False, capture=True).returncode == 0:
        print(f"   {BASE} exists")
        return
    with tempfile.TemporaryDirectory() as d:
        root = Path(d) / "rootfs"
        sh("debootstrap", "--variant=minbase", "--include=python3,python3-venv,ca-certificates,redis-server",
           "bookworm", str(root), "http://deb.debian.org/debian", capture=True)
        for junk in ("var/cache/apt/archives", "var/lib/apt/lists", "usr/share/doc", "usr/share/man"):
            for f in (root / junk).glob("*"):  # the contents; apt wants the directories themselves
                if f.is_file():
                    f.unlink()
                elif f.is_dir() and f.name != "partial":
                    shutil.rmtree(f, ignore_errors=True)
        tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
        sh_in = subprocess.run(["docker", "import", "-", BASE], stdin=tar.stdout, capture_output=True, text=True)
        tar.wait()
        if sh_in.returncode != 0:
            raise RuntimeError(f"docker import failed: {sh_in.stderr}")


def prepare_build_extras() -> None:
    """The host's CA bundle and the local CPU torch wheel into docker/extra/ (git-ignored)."""
    extra = ROOT / "docker" / "extra"
    ca = Path(os.environ.get("SSL_CERT_FILE") or os.environ.get("PIP_CERT") or "/etc/ssl/certs/ca-certificates.crt")
    if ca.is_file():
        shutil.copyfile(ca, extra / "ca.pem")
    wheels = extra / "wheels"
    if not list(wheels.glob("torch-*.whl")):
        r = sh(sys.executable, "-m", "pip", "download", "torch==2.13.0", "--no-deps", "-d", str(wheels), "-q",
               check=False, capture=True)
        got = list(wheels.glob("torch-*.whl"))
        if r.returncode != 0 or not got or "+cpu" not in got[0].name:
            for w in got:  # a CUDA build from PyPI would be several GB: let the build use TORCH_INDEX
                w.unlink()
            print("   no local CPU torch wheel: the build asks TORCH_INDEX")


def compose_cmd() -> list[str]:
    if sh("docker", "compose", "version", check=False, capture=True).returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"]


def up(compose: list[str], env: dict, tries: int = 3) -> None:
    """``up -d --scale actor=2``, its output shown; a failed try (seen once on a busy engine, with
    one service never created) is shown with the containers' state and tried again."""
    for i in range(1, tries + 1):
        r = sh(*compose, "up", "-d", "--scale", "actor=2", env=env, check=False, capture=True)
        print(r.stdout + r.stderr, end="", flush=True)
        if r.returncode == 0:
            return
        print(f"   up -d exited {r.returncode} (try {i} of {tries}); the containers:", flush=True)
        sh(*compose, "ps", env=env, check=False)
        sh(*compose, "logs", "--tail", "20", env=env, check=False)
        time.sleep(5)
    raise RuntimeError(f"{' '.join(compose)} up -d --scale actor=2 failed {tries} times: {r.stderr[-2000:]}")


def get(url: str, token: str | None = None, body: dict | None = None, timeout: float = 5.0) -> dict:
    req = urllib.request.Request(url, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json",
                                          **({"Authorization": f"Bearer {token}"} if token else {})})
    with urllib.request.urlopen(req, timeout=timeout) as r:
        return json.loads(r.read())


def wait(what: str, fn, timeout: float, every: float = 2.0):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            out = fn()
            if out:
                return out
        except Exception as e:  # noqa: BLE001 - shown if the wait fails
            last = e
        time.sleep(every)
    raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}" + (f" (last error: {last})" if last else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", action="store_true", help="leave the stack up (no down -v)")
    ap.add_argument("--timeout", type=float, default=240, help="seconds per waiting stage")
    a = ap.parse_args()
    st = Stages()
    compose = None
    dockerd = None
    redis_port = free_port()
    api_port = free_port()
    while api_port == redis_port:  # two separate binds may hand out the same free port
        api_port = free_port()
    env = {**os.environ, "REDIS_PASSWORD": "e2e-pass", "CRAR_API_TOKEN": TOKEN, "CRAR_RUN_ID": "e2e",
           "CRAR_REDIS_PORT": str(redis_port), "CRAR_API_PORT": str(api_port),
           "CRAR_BASE_IMAGE": BASE, "CRAR_REDIS_IMAGE": "crar:latest", "CRAR_CHECKPOINT_EVERY": "200",
           "CRAR_LEARNER_THREADS": "1",
           "COMPOSE_PROJECT_NAME": PROJECT}
    api = f"http://127.0.0.1:{env['CRAR_API_PORT']}"
    ok = False
    try:
        with st.stage("1 engine (install, dockerd)"):
            dockerd = ensure_engine()
            compose = compose_cmd()
            print("   " + sh(*compose, "version", capture=True).stdout.splitlines()[0])
        with st.stage("2 base image (debootstrap + docker import)"):
            ensure_base()
        with st.stage("3 build and up: " + " ".join(compose) + " build, then up -d --scale actor=2"):
            prepare_build_extras()
            # build first: the redis service runs the built image (crar:latest, which has
            # redis-server), and `up --build` on an engine without it tries to pull it from a
            # registry before building (seen on a fresh engine)
            sh(*compose, "build", env=env)
            # a run stopped midway leaves its containers up (restart: unless-stopped): start clean
            sh(*compose, "down", "-v", "--remove-orphans", env=env, check=False, capture=True)
            up(compose, env)

        def containers() -> dict[str, str]:
            ids = sh(*compose, "ps", "-q", env=env, capture=True).stdout.split()
            out = {}
            for cid in ids:
                info = json.loads(sh("docker", "inspect", cid, capture=True).stdout)[0]
                out[cid] = info["Config"]["Labels"].get("com.docker.compose.service", "?") + ":" + (
                    (info["State"].get("Health") or {}).get("Status", info["State"]["Status"]))
            return out

        with st.stage("4 healthchecks"):
            def all_healthy():
                c = containers()
                print("   " + ", ".join(sorted(c.values())), flush=True)
                # redis, learner, 2 actors, evaluator, api
                return len(c) == 6 and all(v.endswith(":healthy") for v in c.values())

            wait("every container healthy", all_healthy, a.timeout, every=5)

        def learner() -> dict:
            return get(f"{api}/status")["learner"] or {}

        with st.stage("5 env steps and weights version grow"):
            first = wait("the learner's first updates", lambda: (lambda s: s if s.get("updates", 0) > 0 else None)(learner()),
                         a.timeout)
            later = wait("more env steps and a newer weights version", lambda: (
                lambda s: s if s["env_steps"] > first["env_steps"] and s["weights_version"] > first["weights_version"]
                else None)(learner()), a.timeout)
            print(f"   env steps {first['env_steps']} -> {later['env_steps']}, weights version "
                  f"{first['weights_version']} -> {later['weights_version']}, updates {later['updates']}")
        with st.stage("6 /act from the API container"):
            body = {"robot_id": "e2e", "scan": [3.5] * 180, "goal": {"distance": 5.0, "angle": 0.3},
                    "velocity": {"v": 0.0, "omega": 0.0}}
            r = wait("/act with a published model", lambda: (lambda x: x if x.get("model_version") not in (None, 0, "0")
                                                             else None)(get(f"{api}/act", TOKEN, body)), a.timeout)
            # the served version is one the learner published: its status record (written after the
            # weights, on its own period) reports it or a later one soon after
            served = int(r["model_version"])
            published = wait(f"the learner's status to report version {served}", lambda: (
                lambda v: v if v >= served else None)(int(learner()["weights_version"])), a.timeout)
            print(f"   /act -> v={r['v']:.3f} omega={r['omega']:.3f} model_version {served} "
                  f"(learner has published up to {published})")
            assert served > 0, r
        with st.stage("7 docker kill one actor: training goes on, the actor restarts and rejoins"):
            actors = [cid for cid, v in containers().items() if v.startswith("actor:")]
            victim = actors[0]
            before = learner()
            sh("docker", "kill", victim)
            one = wait("training going on with one actor", lambda: (
                lambda s: s if s["env_steps"] > before["env_steps"] and s["updates"] > before["updates"] else None)(
                learner()), a.timeout)
            print(f"   with one actor: env steps {before['env_steps']} -> {one['env_steps']}, updates "
                  f"{before['updates']} -> {one['updates']}")
            # Docker's restart policy treats `docker kill` as a manual stop (it does not restart the
            # container); compose starts it again, as an operator would
            sh(*compose, "up", "-d", "--no-recreate", "--scale", "actor=2", env=env)
            wait("the restarted actor healthy", lambda: containers().get(victim, "").endswith(":healthy"), a.timeout, 5)
            rejoined = wait("two actors alive and env steps growing", lambda: (
                lambda s, n: s if n >= 2 and s["env_steps"] > one["env_steps"] else None)(
                learner(), get(f"{api}/status")["actors_alive"]), a.timeout)
            print(f"   rejoined: env steps {one['env_steps']} -> {rejoined['env_steps']}, updates "
                  f"{one['updates']} -> {rejoined['updates']}, actors alive "
                  f"{get(f'{api}/status')['actors_alive']}")
        ok = True
    finally:
        if compose is not None and not ok:
            sh(*compose, "logs", "--tail", "40", env=env, check=False)
        if compose is not None and not a.keep:
            with st.stage("8 down -v"):
                sh(*compose, "down", "-v", "--remove-orphans", env=env, check=False)
        if dockerd is not None and not a.keep:
            dockerd.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                dockerd.wait(timeout=30)
        st.summary()
    print("compose e2e: OK" if ok else "compose e2e: FAILED", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
