"""Shared pieces of the API tests: a live uvicorn server, real checkpoints, a torch reference agent."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import torch
import uvicorn

from crar_common import checkpoint as ckpt
from crar_common.acting import ActingParams, SensorInput
from crar_common.agent import CRARAgent
from crar_common.agents.policy import InferencePolicy
from crar_common.run_config import CRARConfig
from crar_common.training.local import LocalTrainer
from services.api.app import create_app
from services.api.server import http_protocol
from services.api.settings import APISettings
from tests.redis_server import free_port
from tests.test_training import tiny_config

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TOL = 1e-5  # NumPy kernels vs the agent's torch policy: float32 rounding


def make_run_dir(d: Path) -> Path:
    """A real run: two tiny episodes, one checkpoint after each (ckpt-000001, ckpt-000002)."""
    t = LocalTrainer(tiny_config("crar", episodes=2, checkpoint_every=1), d, progress=False, tensorboard=False)
    t.run(2)
    t.close()
    assert [p.name for p in ckpt.list_checkpoints(d / "checkpoints")] == ["ckpt-000001", "ckpt-000002"]
    return d


def make_trusted_ckpt(run_dir: Path, root: Path) -> Path:
    """ckpt-000002 with horizons t+1, t+2 marked trusted, so risk' in the state is the
    prediction (eq. 25) and the predictor's output reaches the action; and a low [k_risk] so
    Algorithm 1 fires in an ordinary episode (meta.json is not among the checksummed files)."""
    dst = root / "checkpoints" / "ckpt-000002"
    shutil.copytree(run_dir / "checkpoints" / "ckpt-000002", dst)
    meta = json.loads((dst / "meta.json").read_text())
    meta["trusted"] = [True, True, False]
    meta["config"]["risk"]["k_risk"] = 0.08
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


class LiveServer:
    """create_app(settings) under uvicorn in a background thread, on a free port, with the HTTP
    protocol ``crar api`` serves with (``http``: another of uvicorn's, e.g. "h11", whose /act
    requests go through the app's ASGI path)."""

    def __init__(self, http: str = "auto", **settings) -> None:
        self.settings = APISettings(**settings)
        self.app = create_app(self.settings)
        self.port = free_port()
        self.server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=self.port,
                                                    http=http_protocol(http, self.app),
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


def obs_for(scan, rho_max: float, rho: float, phi: float, v: float, omega: float, cfg: CRARConfig) -> np.ndarray:
    """Observation by the env's layout (crar_common.env.nav_env), written out independently."""
    r = cfg.env.robot
    s = np.clip(np.asarray(scan, np.float32), r.l_min, r.l_max)
    o = np.zeros(35, np.float32)
    o[:30] = np.minimum(r.l_max, s.reshape(-1, r.n_alpha).mean(axis=1)) / r.l_max
    o[30], o[31], o[32], o[33] = min(1.0, rho / rho_max), phi / np.pi, v / r.v_max, omega / r.omega_max
    return o

