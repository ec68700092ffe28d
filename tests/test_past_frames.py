"""The policy's view of motion (``RobotConfig.past_frames``): the sectors of the scans at t-1 and
t-2 follow those of t in s_t, built the same by the env, the acting core and the README's
robot-side ONNX loop; at 0 (every stored config) s_t is eq. (26) as before and hashes unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crar_common.acting import ActingParams, SensorInput, initial_state, observe_batch
from crar_common.acting.observation import RHO, RISK
from crar_common.agents.policy import InferencePolicy
from crar_common.config import RobotConfig
from crar_common.run_config import CRARConfig, build_config
from tests.checkpoint_support import fresh_checkpoint, readme_robot_step

ROOT = Path(__file__).resolve().parents[1]


def motion_config(frames: int = 2) -> CRARConfig:
    return build_config("crar", {"env": {"robot": {"past_frames": frames}}}, profile="general")


def test_stored_configs_keep_their_hash_and_past_frames_changes_it():
    meta = json.loads((ROOT / "models" / "crar" / "meta.json").read_text())
    stored = CRARConfig.from_dict(meta["config"])
    assert stored.env.robot.past_frames == 0 and stored.hash == meta["config_hash"]
    assert stored.td3.obs_dim == 35
    two = motion_config(2)
    assert two.td3.obs_dim == 30 * 3 + 5 and two.env.robot.obs_dim == 95
    assert motion_config(1).td3.obs_dim == 65
    assert two.hash != build_config("crar", profile="general").hash
    with pytest.raises(ValueError, match="past_frames"):
        RobotConfig(past_frames=3)


def flat(d: float) -> np.ndarray:
    return np.full(180, d, np.float32)


def test_the_past_blocks_hold_the_earlier_scans_sectors():
    cfg = motion_config(2)
    torch.manual_seed(0)
    params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
    st = initial_state(params)
    seen = []
    for d in (1.0, 2.0, 3.0, 0.05):  # 0.05 is clipped to l_min = 0.12
        (o,), (st,) = observe_batch(params, [st], [SensorInput(flat(d), 5.0, 0.5, 1.0, -0.5)])
        seen.append(o.obs)
    # blocks: [t | t-1 | t-2], 30 sectors each, a flat scan's sector = range / l_max (3.5 m)
    want = [(1, 1, 1), (2, 1, 1), (3, 2, 1), (0.12, 3, 2)]
    for obs, (a, b, c) in zip(seen, want, strict=True):
        np.testing.assert_allclose(obs[:30], a / 3.5, rtol=1e-6)
        np.testing.assert_allclose(obs[30:60], b / 3.5, rtol=1e-6)
        np.testing.assert_allclose(obs[60:90], c / 3.5, rtol=1e-6)
        assert obs[RHO] == pytest.approx(0.5)  # rho' = 5 m / the general profile's 10 m


def test_env_observation_equals_the_acting_cores():
    from crar_common.env.nav_env import NavEnv

    cfg = motion_config(2)
    torch.manual_seed(0)
    params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
    env = NavEnv("test1", cfg.env)
    obs, info = env.reset(seed=3)
    st = initial_state(params)
    moved, k = 0.0, 0
    for k in range(25):
        (o,), (st,) = observe_batch(params, [st], [SensorInput.from_info(info)])
        np.testing.assert_array_equal(obs[:RISK], o.obs[:RISK])
        moved = max(moved, float(np.abs(obs[:30] - obs[30:60]).max()))
        obs, _, term, trunc, info = env.step(np.array([0.6, 0.8 if k % 10 < 5 else -0.8], np.float32))
        if term or trunc:
            break
    env.close()
    assert k >= 10
    assert moved > 0.01  # the robot moved, so t and t-1 differ


def test_readme_robot_loop_follows_past_frames(tmp_path):
    pytest.importorskip("onnxruntime")
    from crar_common.export import export_onnx
    from crar_common.navigator import Navigator

    path = fresh_checkpoint(motion_config(2), tmp_path / "run" / "checkpoints", seed=1)
    out = tmp_path / "onnx"
    export_onnx(path, out)
    assert json.loads((out / "constants.json").read_text())["past_frames"] == 2
    step = readme_robot_step(out)
    nav = Navigator.load(path)
    rng = np.random.default_rng(0)
    scan = rng.uniform(0.3, 3.5, 180).astype(np.float32)
    answers = []
    for _ in range(12):  # a scene that changes from step to step, so the past blocks matter
        scan = np.clip(scan + rng.normal(0, 0.3, 180), 0.12, 3.5).astype(np.float32)
        want = nav.act(scan, 4.0, 0.3, 1.0, 0.2)
        v, omega = step(scan, 4.0, 0.3, 1.0, 0.2)
        assert abs(v - want.v) <= 1e-5 and abs(omega - want.omega) <= 1e-5
        answers.append((want.v, want.omega))
    assert len(set(answers)) > 1
