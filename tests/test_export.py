"""`crar export --onnx`: the files run in onnxruntime, agree with the engine's kernels to 1e-5 on
real scans, and the README's robot-side loop (numpy + onnxruntime only) drives like the engine."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ort = pytest.importorskip("onnxruntime")
ROOT = Path(__file__).resolve().parents[1]
MODEL = "models/crar"
TOL = 1e-5


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("onnx")
    r = subprocess.run([sys.executable, "-m", "services.cli", "export", "--onnx", str(out), "--checkpoint", MODEL],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert {p.name for p in out.iterdir()} == {"policy.onnx", "risk_predictor.onnx", "constants.json", "laser.py"}
    return out


def real_inputs(n_steps: int = 80):
    """Observations, scan stacks and features the engine built on a seeded test env 1 episode."""
    from crar_common.acting import SensorInput
    from crar_common.agent import CRARAgent
    from crar_common.env.nav_env import NavEnv
    from crar_common.evaluation import CheckpointPolicy

    pol = CheckpointPolicy(MODEL)
    agent = CRARAgent(pol.params)
    env = NavEnv("test1", pol.env_config)
    _, info = env.reset(seed=5)
    rows, sensors = [], []
    for _ in range(n_steps):
        x = SensorInput.from_info(info)
        o = agent.observe(x)
        rows.append(o)
        sensors.append(x)
        _, _, term, trunc, info = env.step(agent.act(o, correct=False).action)
        if term or trunc:
            break
    env.close()
    return pol.params, rows, sensors


def test_onnx_agrees_with_the_engine_kernels_on_real_scans(exported):
    params, rows, _ = real_inputs()
    pol = ort.InferenceSession(str(exported / "policy.onnx"))
    pred = ort.InferenceSession(str(exported / "risk_predictor.onnx"))
    obs = np.stack([o.obs for o in rows])
    scans, feats = np.stack([o.scans for o in rows]), np.stack([o.feats for o in rows])
    np.testing.assert_allclose(pol.run(None, {"obs": obs})[0], params.policy(obs), atol=TOL)
    got = pred.run(None, {"scans": scans, "feats": feats})[0]
    np.testing.assert_allclose(got, params.predictor.batch(scans, feats), atol=TOL)
    assert np.ptp(got, axis=0).max() > 0  # real, varying predictions
    c = json.loads((exported / "constants.json").read_text())
    assert c["obs_dim"] == 35 and c["slots"] == {"rho": 30, "phi": 31, "v": 32, "omega": 33, "risk": 34}
    assert c["rho_max"] == pytest.approx(params.rho_max) and c["trusted"] == list(params.trusted)


def test_readme_robot_loop_drives_like_the_engine(exported):
    from crar_common.navigator import Navigator

    text = (ROOT / "README.md").read_text()
    code = re.search(r"<!-- onnx-loop -->\s*```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 25  # a short loop, as documented
    ns: dict = {}
    exec(code.replace('d = "export"', f'd = {str(exported)!r}'), ns)  # noqa: S102 - our own README
    _, _, sensors = real_inputs()
    nav = Navigator.load(MODEL)
    for x in sensors:
        want = nav.act(x.scan, x.rho, x.phi, x.v, x.omega)
        v, omega = ns["step"](x.scan, x.rho, x.phi, x.v, x.omega)
        assert abs(v - want.v) <= TOL and abs(omega - want.omega) <= TOL


def test_readme_python_api_example_runs():
    text = (ROOT / "README.md").read_text()
    block = text[text.index("**Python API**"):]
    code = re.search(r"```python\n(.*?)```", block, re.S).group(1)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    v, omega, *_ = r.stdout.split()
    assert 0.0 <= float(v) <= 2.0 and -2.0 <= float(omega) <= 2.0


def test_the_exported_resampler_runs_with_numpy_alone(exported):
    """laser.py beside the ONNX files is the engine's resampler and imports nothing of crar."""
    code = ("import sys, math, numpy as np; sys.modules['torch'] = None; from laser import LaserScan, resample; "
            "out, cov = resample(LaserScan(-math.pi / 2, math.radians(1), np.full(181, 2.0)), 180, 0.12, 3.5); "
            "print(round(cov, 3), float(out[0]))")
    r = subprocess.run([sys.executable, "-c", code], cwd=exported, capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin", "PYTHONPATH": ""})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0.506", "2.0"]  # 91 of 180 sectors seen (-90..+90 deg), ahead at 2 m
