"""One engine, two wirings: the same ActorWorker and LearnerService over the in-memory stores and
over a real redis-server reach the same weights; the acting core gives /act and `crar eval` the
same numbers bit for bit."""

from __future__ import annotations

import hashlib

import pytest
import redis

from crar_common.replay.memory import ReplayBuffer, schema_kwargs
from crar_common.training.actor_loop import ActorWorker
from crar_common.training.learner_loop import LearnerService
from crar_common.training.local import heldout_every, make_replay
from crar_common.transport.codec import ChunkLayout
from crar_common.transport.keys import Keys
from crar_common.transport.replay import RedisReplaySource, RedisReplayWriter
from crar_common.transport.weights import InMemoryWeightStore, RedisWeightStore
from tests.test_training import tiny_config

N_UPDATES = 60


def weights_hash(svc: LearnerService) -> str:
    h = hashlib.sha256()
    for k, v in sorted(svc.learner.weights().items()):
        h.update(k.encode())
        h.update(v.detach().numpy().tobytes())
    return h.hexdigest()


def lockstep(actor: ActorWorker, learner: LearnerService, updates: int) -> list[dict]:
    """The actor steps; after each step the learner takes in what was sent and does its updates."""
    learner.publish()
    actor.pull_weights()
    episodes = []
    while learner.updates < updates:
        rec = actor.step()
        learner.step(max_updates=None)
        if rec is not None:
            episodes.append(rec)
    return episodes


def memory_wiring(cfg, tmp):
    replay = make_replay(cfg)
    store = InMemoryWeightStore(cfg.hash)
    learner = LearnerService(cfg, replay, store, tmp / "mem", publish_every=5, checkpoint_every=0)
    return ActorWorker(cfg, 0, replay, store, chunk_size=4, pull_every=1), learner


def redis_wiring(cfg, tmp, client):
    keys, layout = Keys("wiring"), ChunkLayout.for_config(cfg)
    writer = RedisReplayWriter(client, keys, cfg.hash, 0, cfg.train.replay_capacity, 4, layout=layout,
                               incarnation=0)  # the in-memory wiring's identity: the same seeds
    heldout = ReplayBuffer(cfg.predictor.heldout_size, **schema_kwargs(cfg))
    source = RedisReplaySource(client, keys, cfg.train.replay_capacity, cfg.hash, heldout=heldout,
                               heldout_every=heldout_every(cfg), layout=layout, schema=schema_kwargs(cfg))
    learner = LearnerService(cfg, source, RedisWeightStore(client, keys, cfg.hash), tmp / "redis", publish_every=5,
                             checkpoint_every=0)
    return ActorWorker(cfg, 0, writer, RedisWeightStore(client, keys, cfg.hash), chunk_size=4, pull_every=1), learner


def test_in_memory_and_redis_wirings_reach_the_same_weights(tmp_path, redis_server):
    cfg = tiny_config("crar", warmup_steps=30, learning_starts=30, utd=0.5)
    client = redis.Redis.from_url(redis_server.url)
    runs = {}
    for name in ("memory", "redis"):
        actor, learner = memory_wiring(cfg, tmp_path) if name == "memory" else redis_wiring(cfg, tmp_path, client)
        episodes = lockstep(actor, learner, N_UPDATES)
        runs[name] = (weights_hash(learner), learner.received, len(learner.source),
                      len(learner.source.heldout), [e["return"] for e in episodes], learner.learner.sigma_stage)
        actor.env.close()
    client.close()
    mem, red = runs["memory"], runs["redis"]
    assert mem[1] > cfg.train.learning_starts and mem[3] > 0  # it trained, and held rows out
    assert mem == red


def test_replay_schema_follows_the_config():
    import dataclasses

    from crar_common.config import EnvConfig, RobotConfig

    cfg = tiny_config("crar")
    robot = RobotConfig(n_beams=300, n_alpha=6, l_max=8.0)  # 300 / 20 score-grid columns = 15 beams each
    cfg = dataclasses.replace(cfg, env=EnvConfig(robot=robot))
    kw = schema_kwargs(cfg)
    assert kw["obs_dim"] == 300 // 6 + 5 == 55 and kw["n_beams"] == 300
    layout = ChunkLayout.for_config(cfg)
    # obs 55 + action 2 + reward 1 + next_obs 55 + feats 6 + labels 3 floats; 2 + 3 bools; scans 3x300 fp16; i64
    assert layout.row_bytes == 4 * (55 + 2 + 1 + 55 + 6 + 3) + 2 + 3 + 2 * 3 * 300 + 8
    # the sensor limits the risk modules, the predictor, the networks and the reward read follow the robot
    assert (cfg.risk.n_beams, cfg.risk.l_max, cfg.predictor.n_beams, cfg.predictor.l_max) == (300, 8.0, 300, 8.0)
    assert cfg.td3.obs_dim == 55 and cfg.env.reward.l_crit == pytest.approx(cfg.risk.k_crit * 8.0)
    # a stored config reloads with every stored value as it was (derivation changes nothing that agrees)
    import json

    from crar_common.run_config import CRARConfig

    meta = json.loads(open(f"{MODEL}/meta.json").read())
    again = CRARConfig.from_dict(meta["config"]).to_dict()

    def leaves(d, pre=""):
        for k, v in d.items():
            yield from leaves(v, f"{pre}{k}.") if isinstance(v, dict) else [(pre + k, v)]

    stored, rebuilt = dict(leaves(meta["config"])), dict(leaves(again))
    assert all(json.dumps(rebuilt[k]) == json.dumps(v) for k, v in stored.items())


@pytest.mark.parametrize("variant", ["crar", "td3"])
def test_actor_warmup_ends_when_the_fleet_passes_warmup_steps(tmp_path, variant):
    cfg = tiny_config(variant, warmup_steps=25, learning_starts=10, utd=0.5)
    actor, learner = memory_wiring(cfg, tmp_path)
    learner.publish()
    actor.pull_weights()
    seen = []
    while learner.received < 40:
        before = learner.received
        actor.step()  # takes the weights (and their warm-up flag) before it acts
        seen.append((before, actor.warmup))
        learner.step(max_updates=None)
    actor.env.close()
    # warm while the learner had received fewer than warmup_steps transitions, off right after
    assert all(w for r, w in seen if r < 25) and not any(w for r, w in seen if r >= 25)


# ---------------------------------------------------------------------------- serving = evaluation
MODEL = "models/paper/crar-s0"


class _Recording:
    """`crar eval`'s policy for a checkpoint, recording every action it returns."""

    def __init__(self, path: str):
        from crar_common.evaluation import make_policy

        self.inner = make_policy(path)
        self.env_config = self.inner.env_config
        self.actions: list[tuple[float, float]] = []

    def reset(self, env) -> None:
        self.inner.reset(env)

    def act(self, obs, info):
        a = self.inner.act(obs, info)
        self.actions.append((float(a[0]), float(a[1])))
        return a


def test_rest_and_crar_eval_agree_bit_for_bit_on_test_env_2():
    """A whole seeded episode of test env 2: once as `crar eval` runs it, once with every action
    asked of /act over real HTTP (what a deployed robot sends). Equal at every step."""
    from crar_common.env.nav_env import NavEnv
    from crar_common.evaluation import run_episode
    from crar_common.scenes import episode_seed
    from tests.api_support import LiveServer

    rec = _Recording(MODEL)
    env = NavEnv("test2", rec.env_config)
    seed = episode_seed(0, 3)
    m, _ = run_episode(env, rec, seed)
    obs, info = env.reset(seed=seed)
    got = []
    with LiveServer(checkpoint=MODEL) as srv:
        while True:
            v, omega = info["velocity"]
            r = srv.client.post("/act", json={
                "robot_id": "r", "reset": not got, "scan": info["scan"].tolist(), "correct": False,
                "goal": {"distance": info["goal_distance"], "angle": info["goal_bearing"]},
                "velocity": {"v": v, "omega": omega}}).json()
            got.append((r["v"], r["omega"]))
            obs, _, term, trunc, info = env.step([r["v"], r["omega"]])
            if term or trunc:
                break
    env.close()
    assert len(rec.actions) > 50 and info["event"] == m.outcome
    assert got == rec.actions  # exact float equality, every step


def test_the_api_process_imports_no_simulator(tmp_path):
    """Loading a model and answering /act must not pull in pybullet or gymnasium."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "from fastapi.testclient import TestClient\n"
        "from services.api.app import create_app\n"
        "from services.api.settings import APISettings\n"
        f"app = create_app(APISettings(checkpoint={MODEL!r}))\n"
        "with TestClient(app) as c:\n"
        "    r = c.post('/act', json={'robot_id': 'a', 'scan': [3.5] * 180, 'goal': {'distance': 5, 'angle': 0.1},"
        " 'velocity': {'v': 0, 'omega': 0}})\n"
        "    assert r.status_code == 200, r.text\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('pybullet', 'gymnasium'))\n"
        "print('IMPORTED', bad)\n"
        "sys.exit(1 if bad else 0)\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_navigator_drives_an_episode_like_crar_eval():
    """The Python API on raw sensor data (no simulator inside it) gives `crar eval`'s actions."""
    from crar_common.env.nav_env import NavEnv
    from crar_common.evaluation import run_episode
    from crar_common.navigator import Navigator
    from crar_common.scenes import episode_seed

    rec = _Recording(MODEL)
    env = NavEnv("test1", rec.env_config)
    seed = episode_seed(0, 1)
    run_episode(env, rec, seed)
    nav = Navigator.load(MODEL)
    obs, info = env.reset(seed=seed)
    got = []
    while True:
        v, omega = info["velocity"]
        cmd = nav.act(info["scan"], info["goal_distance"], info["goal_bearing"], v, omega)
        got.append((cmd.v, cmd.omega))
        obs, _, term, trunc, info = env.step([cmd.v, cmd.omega])
        if term or trunc:
            break
    env.close()
    assert got == rec.actions
    with pytest.raises(ValueError, match="180 ranges"):
        nav.act([1.0] * 90, 3.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        nav.act([float("nan")] * 180, 3.0, 0.0)


# ---------------------------------------------------------------------------- actor reliability
class _Calls:
    """A weight store and a learner-status reader that record the order they are called in."""

    def __init__(self, statuses):
        self.calls, self.statuses = [], list(statuses)

    def progress(self):
        self.calls.append("status")
        s = self.statuses.pop(0) if len(self.statuses) > 1 else self.statuses[0]
        if isinstance(s, Exception):
            raise s
        return s

    def fetch_if_newer(self, version):
        self.calls.append("weights")
        return None


def _worker(cfg, calls, writer=None):
    from crar_common.transport.replay import InMemoryReplay

    return ActorWorker(cfg, 0, writer or InMemoryReplay(1000, cfg.hash), calls, progress=calls.progress,
                       pull_every=1, max_ahead=100)


@pytest.mark.parametrize("bad", [ConnectionError("redis away"), None, {"time": 0.0}])
def test_back_pressure_fails_closed(bad):
    """Status unreadable, missing, or lacking fields: the actor waits instead of collecting."""
    import threading
    import time

    cfg = tiny_config("td3", learning_starts=10)
    calls = _Calls([bad])
    w = _worker(cfg, calls)
    stop = threading.Event()
    threading.Timer(0.4, stop.set).start()
    t0 = time.monotonic()
    w.throttle(stop)
    assert time.monotonic() - t0 >= 0.35 and calls.calls.count("status") > 3
    # a learner still filling its replay lets the actor run at once
    ok = _Calls([{"replay_size": 0, "received": 0, "updates": 0, "time": time.time()}])
    w2 = _worker(cfg, ok)
    t0 = time.monotonic()
    w2.throttle(threading.Event())
    assert time.monotonic() - t0 < 0.2
    w.env.close()
    w2.env.close()


def test_weights_are_pulled_after_the_back_pressure_wait():
    import time

    cfg = tiny_config("td3", learning_starts=10)
    now = time.time()
    ahead = {"replay_size": 500, "received": 10_000, "updates": 0, "time": now}
    fine = {"replay_size": 500, "received": 10, "updates": 10, "time": now}
    calls = _Calls([ahead, ahead, fine])
    w = _worker(cfg, calls)
    w.step()
    w.env.close()
    assert calls.calls[:4] == ["status", "status", "status", "weights"]
    # the old order, kept for bench/bench_policy_lag.py: weights first, then the wait
    calls = _Calls([ahead, ahead, fine])
    w = _worker(cfg, calls)
    w.pull_after_wait = False
    w.step()
    w.env.close()
    assert calls.calls[:4] == ["weights", "status", "status", "status"]


def test_a_restarted_actor_draws_new_episodes():
    from crar_common.training.actor_loop import train_episode_seed

    assert train_episode_seed(0, 1, 5) == train_episode_seed(0, 1, 5, 0)  # the local wiring: unchanged
    seeds = {train_episode_seed(0, 1, 5, inc) for inc in (0, 12345, 2**62 + 7)}
    assert len(seeds) == 3


def test_status_rates_average_over_bursty_delivery(tmp_path, monkeypatch):
    """Transitions arrive in bursts (chunks, back-pressure); the status rate is taken
    over the last 10 s, so 40 rows every 4 s read as 10 rows/s, not 40 or 0 by turns."""
    import crar_common.training.learner_loop as loop

    now = [1000.0]
    monkeypatch.setattr(loop.time, "monotonic", lambda: now[0])
    cfg = tiny_config("crar")
    learner = LearnerService(cfg, make_replay(cfg), InMemoryWeightStore(cfg.hash), tmp_path, checkpoint_every=0)
    learner._report(force=True)  # first mark
    seen = []
    for t in range(1, 25):
        now[0] = 1000.0 + t
        if t % 4 == 0:
            learner.source.received += 40  # one burst
        learner._report()
        seen.append(learner.rates["transitions_per_s"])
    assert all(r > 0 for r in seen[4:])  # never reads 0 between bursts once a burst is in the window
    assert seen[-1] == pytest.approx(10.0, rel=0.25)
