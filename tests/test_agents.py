"""Agents and replay: hand-computed expectations for TD3 / DDPG, the predictor and replay."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch
from torch import nn

from crar_common.agents import (
    InferencePolicy,
    PolicyNet,
    PredictorConfig,
    QNet,
    RiskPredictorLearner,
    TD3Config,
    TD3Learner,
    compute_td_target,
    to_env_action,
    to_norm_action,
)
from crar_common.replay import TransitionBatch

SMALL = TD3Config(hidden=(32, 32), batch_size=16)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny tensors: one thread is fastest and immune to oversubscription on shared cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ----------------------------------------------------------------------------- helpers
class ConstQ(nn.Module):
    """Q'(s, a) = c for every row."""

    def __init__(self, c: float) -> None:
        super().__init__()
        self.c = c

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.full((obs.shape[0],), self.c)


class SumQ(nn.Module):
    """Q'(s, a) = a_0 + a_1: exposes the smoothed target action."""

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return action.sum(-1)


class ConstPolicy(nn.Module):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.full((obs.shape[0], 2), self.value)


def make_batch(n: int, seed: int = 0, **overrides: np.ndarray) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    f = {
        "obs": rng.random((n, 35), np.float32),
        "action": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_obs": rng.random((n, 35), np.float32),
        "terminated": np.zeros(n, np.float32),
        "truncated": np.zeros(n, np.float32),
        "scans": rng.uniform(0.12, 3.5, (n, 3, 180)).astype(np.float32),
        "feats": rng.uniform(-1, 1, (n, 6)).astype(np.float32),
        "risk_labels": rng.random((n, 3), np.float32),
        "risk_masks": np.ones((n, 3), np.float32),
        "weights_version": np.zeros(n, np.int64),
    }
    f.update(overrides)
    return TransitionBatch(**{k: torch.as_tensor(v) for k, v in f.items()})


def transition(i: int, terminated: bool = False, truncated: bool = False) -> dict:
    """A replay transition whose every field encodes the step index i."""
    return {
        "obs": np.full(35, i, np.float32),
        "action": np.full(2, i / 10, np.float32),
        "reward": np.float32(i),
        "next_obs": np.full(35, i + 1, np.float32),
        "terminated": terminated,
        "truncated": truncated,
        "scans": np.full((3, 180), 1.0 + i / 100, np.float32),
        "feats": np.full(6, i / 10, np.float32),
        "weights_version": i,
    }


def params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# ----------------------------------------------------------------------------- TD target
def test_td_target_terminated_zeroes_bootstrap_truncated_does_not() -> None:
    # rows: (r, terminated, truncated) = (1, 0, 0), (2, 1, 0), (3, 0, 1); Q1' = 10, Q2' = 7
    # min(Q1', Q2') = 7, gamma = 0.9:
    #   y0 = 1 + 0.9 * 7 = 7.3     (ordinary step)
    #   y1 = 2 + 0                 (terminated: no bootstrap)
    #   y2 = 3 + 0.9 * 7 = 9.3     (truncated: still bootstraps)
    batch = make_batch(
        3,
        reward=np.array([1.0, 2.0, 3.0], np.float32),
        terminated=np.array([0.0, 1.0, 0.0], np.float32),
        truncated=np.array([0.0, 0.0, 1.0], np.float32),
    )
    y = compute_td_target(batch, ConstPolicy(0.0), [ConstQ(10.0), ConstQ(7.0)], gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([7.3, 2.0, 9.3]))
    # one critic (DDPG): bootstrap on Q' = 10 -> y0 = 10, y2 = 12
    y = compute_td_target(batch, ConstPolicy(0.0), [ConstQ(10.0)], gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([10.0, 2.0, 12.0]))


def test_td_target_smoothing_noise_is_clipped_then_action_clipped() -> None:
    # pi'(s') = 0.9 per component, noise eps * 3 clipped to +-0.5, then the action to [-1, 1];
    # Q' = a_0 + a_1, r = 0, gamma = 1, so y = sum_j clip(0.9 + clip(3 eps_j, -.5, .5), -1, 1).
    # With std 3 almost every eps is clipped: y mostly in {0.4 + 0.4, 0.4 + 1.0, 1.0 + 1.0}.
    batch = make_batch(256, reward=np.zeros(256, np.float32))
    y = compute_td_target(
        batch,
        ConstPolicy(0.9),
        [SumQ()],
        gamma=1.0,
        target_noise=3.0,
        noise_clip=0.5,
        generator=torch.Generator().manual_seed(0),
    )
    eps = torch.randn((256, 2), generator=torch.Generator().manual_seed(0))
    expected = (0.9 + (3.0 * eps).clamp(-0.5, 0.5)).clamp(-1.0, 1.0).sum(-1)
    torch.testing.assert_close(y, expected)
    assert y.min() >= 0.8 - 1e-6 and y.max() <= 2.0 + 1e-6
    corners = torch.isclose(y[:, None], torch.tensor([0.8, 1.4, 2.0])).any(-1)
    assert corners.float().mean() > 0.7
    # no noise: exactly 1.8
    y0 = compute_td_target(batch, ConstPolicy(0.9), [SumQ()], gamma=1.0)
    torch.testing.assert_close(y0, torch.full((256,), 1.8))


def test_td_target_min_over_twin_critics_is_elementwise() -> None:
    # Q1' = a_0 + a_1 = 0.4 (policy 0.2), Q2' = 0.3: min = 0.3; Q2' = 0.5: min = 0.4
    batch = make_batch(2, reward=np.zeros(2, np.float32))
    y = compute_td_target(batch, ConstPolicy(0.2), [SumQ(), ConstQ(0.3)], gamma=1.0)
    torch.testing.assert_close(y, torch.full((2,), 0.3))
    y = compute_td_target(batch, ConstPolicy(0.2), [SumQ(), ConstQ(0.5)], gamma=1.0)
    torch.testing.assert_close(y, torch.full((2,), 0.4))


# ----------------------------------------------------------------------------- TD3 learner
def test_policy_delay_and_polyak_exact() -> None:
    learner = TD3Learner(SMALL, seed=1)
    batch = make_batch(16)
    actor0 = params(learner.actor)
    actor_t0, critic_t0 = params(learner.actor_target), params(learner.critic_targets)
    critic0 = params(learner.critics)

    m1 = learner.update(batch)  # critic step only
    assert "losses/actor" not in m1 and {"losses/qf1", "losses/qf2"} <= m1.keys()
    assert same(params(learner.actor), actor0)
    assert not same(params(learner.critics), critic0)
    assert same(params(learner.actor_target), actor_t0)  # targets move with the actor only
    assert same(params(learner.critic_targets), critic_t0)

    m2 = learner.update(batch)  # critic + actor + polyak
    assert "losses/actor" in m2 and learner.actor_updates == 1 and learner.critic_updates == 2
    assert not same(params(learner.actor), actor0)
    tau = SMALL.tau
    for new_t, old_t, online in zip(
        params(learner.actor_target), actor_t0, params(learner.actor), strict=True
    ):
        torch.testing.assert_close(new_t, tau * online + (1 - tau) * old_t, rtol=0, atol=1e-7)
    for new_t, old_t, online in zip(
        params(learner.critic_targets), critic_t0, params(learner.critics), strict=True
    ):
        torch.testing.assert_close(new_t, tau * online + (1 - tau) * old_t, rtol=0, atol=1e-7)


def test_ddpg_single_critic_updates_every_step() -> None:
    cfg = TD3Config.ddpg(hidden=(32, 32))
    assert cfg.n_critics == 1 and cfg.policy_delay == 1 and cfg.target_noise == 0.0
    learner = TD3Learner(cfg, seed=0)
    assert len(learner.critics) == 1 and len(learner.critic_targets) == 1
    actor0, target0 = params(learner.actor), params(learner.actor_target)
    m = learner.update(make_batch(16))
    assert "losses/qf2" not in m and "losses/actor" in m
    assert not same(params(learner.actor), actor0)
    assert not same(params(learner.actor_target), target0)
    # DDPG's target: y = r + gamma (1 - term) Q'(s', pi'(s')), no noise
    batch = make_batch(4, seed=3)
    with torch.no_grad():
        expected = batch.reward + cfg.gamma * learner.critic_targets[0](
            batch.next_obs, learner.actor_target(batch.next_obs)
        )
    torch.testing.assert_close(learner.td_target(batch), expected)


def test_ddpg_config_must_be_truthful() -> None:
    with pytest.raises(ValueError):
        TD3Config(algo="ddpg")  # TD3's delay/smoothing would be silently ignored
    with pytest.raises(ValueError):
        TD3Config(algo="sac")


def test_td3_state_dict_exact_resume() -> None:
    batches = [make_batch(16, seed=s) for s in range(6)]
    a = TD3Learner(SMALL, seed=5)
    for b in batches[:3]:
        a.update(b)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)  # must survive the weights_only loader
    buf.seek(0)
    b_ = TD3Learner(SMALL, seed=99)  # different init: everything must come from the state
    b_.load_state_dict(torch.load(buf, weights_only=True))
    assert (b_.critic_updates, b_.actor_updates) == (3, 1)
    for b in batches[3:]:
        ma, mb = a.update(b), b_.update(b)
        assert ma == mb
    for name in ("actor", "critics", "actor_target", "critic_targets"):
        assert same(params(getattr(a, name)), params(getattr(b_, name)))
    with pytest.raises(ValueError):
        TD3Learner(TD3Config(hidden=(16, 16))).load_state_dict(a.state_dict())


def test_learner_is_deterministic_and_leaves_global_rng() -> None:
    torch.manual_seed(123)
    expected = torch.rand(1)
    torch.manual_seed(123)
    a, b = TD3Learner(SMALL, seed=7), TD3Learner(SMALL, seed=7)
    assert torch.equal(torch.rand(1), expected)
    batch = make_batch(16)
    for _ in range(2):
        assert a.update(batch) == b.update(batch)
    assert same(params(a.actor), params(b.actor))
    assert not same(
        params(TD3Learner(SMALL, seed=8).actor), params(TD3Learner(SMALL, seed=7).actor)
    )


def test_networks_shapes_and_init() -> None:
    pi, q = PolicyNet(SMALL), QNet(SMALL)
    obs = torch.rand(5, 35)
    a = pi(obs)
    assert a.shape == (5, 2) and a.abs().max() < 0.05  # small output layer: starts near a_n = 0
    assert q(obs, a).shape == (5,)
    assert torch.count_nonzero(pi.net[0].bias) == 0  # Kaiming init zeroes hidden biases


# ----------------------------------------------------------------------------- policy
def test_action_mapping_round_trip() -> None:
    a_n = np.array([[-1.0, -1.0], [0.0, 0.0], [1.0, 1.0], [0.5, -0.25]], np.float32)
    env = to_env_action(a_n)
    np.testing.assert_allclose(env, [[0, -2], [1, 0], [2, 2], [1.5, -0.5]])
    np.testing.assert_allclose(to_norm_action(env), a_n, atol=1e-6)
    np.testing.assert_allclose(to_norm_action(np.array([3.0, -9.0])), [1.0, -1.0])  # clipped


def test_inference_policy_matches_learner_and_explores_reproducibly() -> None:
    learner = TD3Learner(dataclasses.replace(SMALL, bf16=True), seed=2)
    pol = InferencePolicy(SMALL)
    pol.load_state_dict(learner.policy_state())
    obs = np.random.default_rng(0).random((4, 35), dtype=np.float32)
    assert learner.actor.bf16 and not pol.net.bf16  # the learner trains in bf16, acting is fp32
    with torch.no_grad():
        mixed = to_env_action(learner.actor(torch.from_numpy(obs)).numpy())
        learner.actor.bf16 = False
        expected = to_env_action(learner.actor(torch.from_numpy(obs)).numpy())
    np.testing.assert_allclose(pol.act(obs), expected, atol=1e-6)
    # bf16 keeps about 3 significant digits in the hidden layers: (v, omega) within 0.02 of fp32
    np.testing.assert_allclose(mixed, expected, atol=0.02)
    single = pol.act(obs[0])
    assert single.shape == (2,) and single.dtype == np.float32
    e1 = pol.act(obs[0], explore_std=0.3, rng=np.random.default_rng(1))
    e2 = pol.act(obs[0], explore_std=0.3, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(e1, e2)
    assert 0.0 <= e1[0] <= 2.0 and -2.0 <= e1[1] <= 2.0
    with pytest.raises(ValueError):
        pol.act(obs[0], explore_std=0.3)

    with pytest.raises(KeyError):
        pol.load_state_dict({**learner.policy_state(), "predictor.x": torch.zeros(1)})


def test_bf16_auto_follows_the_hardware() -> None:
    from crar_common.agents.td3 import native_bf16, use_bf16

    native = bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    assert native_bf16("cpu") == native and use_bf16(None, "cpu") == native
    assert use_bf16(True) and not use_bf16(False)
    assert SMALL.bf16 is None and TD3Learner(SMALL, seed=0).actor.bf16 == native


def test_inference_policy_with_predictor() -> None:
    pcfg = PredictorConfig()
    learner, pred = TD3Learner(SMALL), RiskPredictorLearner(pcfg, seed=3)
    pol = InferencePolicy(SMALL, pcfg)
    pol.load_state_dict({**learner.policy_state(), **pred.net_state()})
    b = make_batch(1)
    np.testing.assert_allclose(
        pol.predict_risk(b.scans[0].numpy(), b.feats[0].numpy()),
        pred.predict(b.scans[0].numpy(), b.feats[0].numpy()),
    )
    assert set(pol.state_dict()) == set(learner.policy_state()) | set(pred.net_state())
