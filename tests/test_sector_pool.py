"""How a LiDAR sector joins its beams (``RobotConfig.sector_pool``): "mean" is eq. (3) as written,
the field's default and the `paper` profile's (a stored config without the field keeps its hash
and its mean); "min" keeps each sector's nearest return, the `general` profile's. The env, the acting core (compiled and NumPy) and the README's robot-side ONNX loop
build the same s_t with either."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crar_common.acting import ActingParams, SensorInput, initial_state, observe_batch
from crar_common.acting.observation import RISK, build_observation
from crar_common.agents.policy import InferencePolicy
from crar_common.config import RobotConfig
from crar_common.run_config import CRARConfig, build_config
from tests.checkpoint_support import fresh_checkpoint, readme_robot_step

ROOT = Path(__file__).resolve().parents[1]


def pooled(pool: str, past_frames: int = 0) -> CRARConfig:
    return build_config("crar", {"env": {"robot": {"sector_pool": pool, "past_frames": past_frames}}},
                        profile="general")


def thin_post_scan() -> np.ndarray:
    """Free (3.5 m) everywhere but beam 2 at 1.0 m and beams 6-11 at 2.0 m."""
    scan = np.full(180, 3.5, np.float32)
    scan[2] = 1.0
    scan[6:12] = 2.0
    return scan


def test_stored_configs_keep_mean_and_their_hash_min_changes_it():
    meta = json.loads((ROOT / "models" / "paper" / "td3" / "meta.json").read_text())  # stored before the field
    stored = CRARConfig.from_dict(meta["config"])
    assert stored.env.robot.sector_pool == "mean" and stored.hash == meta["config_hash"]
    assert pooled("mean").hash != pooled("min").hash == build_config("crar", profile="general").hash
    assert build_config("crar", profile="general").env.robot.sector_pool == "min"  # the profile's choice
    assert build_config("crar", profile="paper").env.robot.sector_pool == "mean"  # eq. (3) as written
    assert pooled("min").td3.obs_dim == 35  # the same layout
    with pytest.raises(ValueError, match="sector_pool"):
        RobotConfig(sector_pool="max")


@pytest.mark.parametrize("compiled", [True, False])
def test_a_thin_obstacle_is_averaged_away_by_mean_and_kept_by_min(compiled, monkeypatch):
    from crar_common import jit

    monkeypatch.setattr(jit, "ENABLED", compiled and jit.ENABLED)
    # sector 0 (beams 0-5): mean (5 x 3.5 + 1.0) / 6 = 3.0833 m, min 1.0 m; sector 1 (6-11): 2.0 both
    want = {"mean": (18.5 / 6 / 3.5, 2.0 / 3.5), "min": (1.0 / 3.5, 2.0 / 3.5)}
    for pool, (s0, s1) in want.items():
        cfg = pooled(pool)
        torch.manual_seed(0)
        params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
        x = SensorInput(thin_post_scan(), 5.0, 0.5, 1.0, -0.5)
        (o,), _ = observe_batch(params, [initial_state(params)], [x])
        assert o.obs[0] == pytest.approx(s0, rel=1e-6) and o.obs[1] == pytest.approx(s1, rel=1e-6)
        np.testing.assert_allclose(o.obs[2:30], 1.0, rtol=1e-6)
        np.testing.assert_array_equal(o.obs[:RISK], build_observation(x, cfg.env.robot, params.rho_max)[:RISK])


def test_past_blocks_pool_the_same_way():
    cfg = pooled("min", past_frames=2)
    torch.manual_seed(0)
    params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
    st = initial_state(params)
    (o,), (st,) = observe_batch(params, [st], [SensorInput(thin_post_scan(), 5.0, 0.5, 1.0, -0.5)])
    (o,), _ = observe_batch(params, [st], [SensorInput(np.full(180, 3.0, np.float32), 5.0, 0.5, 1.0, -0.5)])
    assert o.obs[0] == pytest.approx(3.0 / 3.5)  # t: flat 3 m
    assert o.obs[30] == pytest.approx(1.0 / 3.5)  # t-1: the thin post's sector, its minimum


def test_env_observation_equals_the_acting_cores_with_min():
    from crar_common.env.nav_env import NavEnv

    cfg = pooled("min")
    torch.manual_seed(0)
    params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot))
    env = NavEnv("test1", cfg.env)
    obs, info = env.reset(seed=3)
    st = initial_state(params)
    k = 0
    for k in range(20):
        (o,), (st,) = observe_batch(params, [st], [SensorInput.from_info(info)])
        np.testing.assert_array_equal(obs[:RISK], o.obs[:RISK])
        sectors = np.minimum(info["scan"].clip(cfg.env.robot.l_min, cfg.env.robot.l_max).reshape(30, 6).min(1), 3.5)
        np.testing.assert_allclose(obs[:30], sectors / 3.5, rtol=1e-6)
        obs, _, term, trunc, info = env.step(np.array([0.6, 0.8 if k % 10 < 5 else -0.8], np.float32))
        if term or trunc:
            break
    env.close()
    assert k >= 10


def test_readme_robot_loop_follows_sector_pool(tmp_path):
    pytest.importorskip("onnxruntime")
    from crar_common.export import export_onnx
    from crar_common.navigator import Navigator

    path = fresh_checkpoint(pooled("min"), tmp_path / "run" / "checkpoints", seed=1)
    out = tmp_path / "onnx"
    export_onnx(path, out)
    assert json.loads((out / "constants.json").read_text())["sector_pool"] == "min"
    step = readme_robot_step(out)
    nav = Navigator.load(path)
    rng = np.random.default_rng(0)
    for _ in range(8):  # scans with single near beams, where mean and min sectors differ most
        scan = np.full(180, 3.5, np.float32)
        scan[rng.choice(180, 12, replace=False)] = rng.uniform(0.3, 2.0, 12)
        want = nav.act(scan, 4.0, 0.3, 1.0, 0.2)
        v, omega = step(scan, 4.0, 0.3, 1.0, 0.2)
        assert abs(v - want.v) <= 1e-5 and abs(omega - want.omega) <= 1e-5


def test_resuming_a_run_of_the_other_pool_names_the_setting(tmp_path):
    """A `general` run started with mean sectors (before the profile took the minimum) does not
    resume under today's profile, and the refusal says which setting differs."""
    from crar_common.checkpoint import resumable

    old, new = pooled("mean"), pooled("min")
    fresh_checkpoint(old, tmp_path, name="ckpt-000005", episode=5, sigma_stage=1, trusted=(False, False, False))
    assert resumable(tmp_path, old.hash, config=old.to_dict())[1]["episode"] == 5
    with pytest.raises(ValueError, match=r"env\.robot\.sector_pool: .*-> 'min'") as e:
        resumable(tmp_path, new.hash, config=new.to_dict())
    assert e.value.args[0].count(";") == 0  # nothing else differs
