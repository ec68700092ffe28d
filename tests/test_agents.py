"""Agents and replay: hand-computed expectations for TD3 / DDPG, the predictor and replay."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch
from torch import nn

from crar_common.agents import (
    FastRiskPredictor,
    InferencePolicy,
    PolicyNet,
    PredictorConfig,
    QNet,
    RiskPredictorLearner,
    RiskPredictorNet,
    TD3Config,
    TD3Learner,
    compute_td_target,
    masked_mse,
    to_env_action,
    to_norm_action,
)
from crar_common.config import config_hash, from_dict, to_dict
from crar_common.replay import ReplayBuffer, RiskLabeler, TransitionBatch, stack_transitions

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
    learner = TD3Learner(SMALL, seed=2)
    pol = InferencePolicy(SMALL)
    pol.load_state_dict(learner.policy_state())
    obs = np.random.default_rng(0).random((4, 35), dtype=np.float32)
    with torch.no_grad():
        expected = to_env_action(learner.actor(torch.from_numpy(obs)).numpy())
    np.testing.assert_allclose(pol.act(obs), expected, atol=1e-6)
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


# ----------------------------------------------------------------------------- predictor
@pytest.mark.parametrize("circular", [True, False])
def test_predictor_shapes_and_fast_path(circular: bool) -> None:
    cfg = PredictorConfig(conv_circular_pad=circular)
    net = RiskPredictorNet(cfg)
    # circular pad: 180 -> 90 -> 45 -> pool 22; no pad: 180 -> 88 -> 42 -> pool 21
    assert net.flat_dim == (16 * 22 if circular else 16 * 21)
    b = make_batch(7)
    scans = b.scans.clone()
    scans[0, 2, :10] = float("inf")  # no return: read as l_max
    out = net(scans, b.feats)
    assert out.shape == (7, 3) and out.dtype == torch.float32 and torch.isfinite(out).all()
    fast = FastRiskPredictor(net)
    for i in range(7):
        got = fast(scans[i].numpy(), b.feats[i].numpy())
        assert got.shape == (3,) and got.dtype == np.float32
        np.testing.assert_allclose(got, out[i].clamp(0, 1).detach().numpy(), atol=1e-5)


def test_masked_mse_ignores_masked_entries() -> None:
    pred = torch.tensor([[0.5, 9.0, 9.0], [0.2, 0.4, -9.0]])
    target = torch.tensor([[0.1, 0.0, 0.0], [0.2, 0.1, 0.0]])
    mask = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    loss, per_h, counts = masked_mse(pred, target, mask)
    # valid squared errors: 0.16, 0.0, 0.09 -> mean 0.25 / 3
    torch.testing.assert_close(loss, torch.tensor(0.25 / 3))
    torch.testing.assert_close(per_h[:2], torch.tensor([0.08, 0.09]))
    assert torch.isnan(per_h[2]) and counts.tolist() == [2.0, 1.0, 0.0]
    zero, _, _ = masked_mse(pred, target, torch.zeros_like(mask))
    assert zero.item() == 0.0


def test_predictor_trains_only_unlocked_heads() -> None:
    learner = RiskPredictorLearner(PredictorConfig(), seed=0)
    heads0 = learner.net.heads.weight.detach().clone()
    b = make_batch(32)
    m = learner.update(b.scans, b.feats, b.risk_labels, b.risk_masks)
    assert m["risk/stage"] == 1.0 and "risk/train_mse_h2" not in m
    heads = learner.net.heads.weight.detach()
    assert not torch.equal(heads[0], heads0[0])
    assert torch.equal(heads[1:], heads0[1:])  # zero gradient, zero Adam step


def _synthetic(n: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """risk'(t+sigma) = 1 - min(scan_t) / l_max, shifted down by 0.1 per horizon."""
    scans = rng.uniform(0.5, 3.5, (n, 3, 180)).astype(np.float32)
    closest = rng.uniform(0.12, 3.5, n).astype(np.float32)
    scans[np.arange(n), 2, rng.integers(0, 180, n)] = closest
    base = 1.0 - scans[:, 2].min(axis=1) / 3.5
    targets = np.clip(base[:, None] - 0.1 * np.arange(3), 0, 1).astype(np.float32)
    feats = rng.uniform(-1, 1, (n, 6)).astype(np.float32)
    return tuple(torch.from_numpy(x) for x in (scans, feats, targets, np.ones((n, 3), np.float32)))


def test_predictor_loss_falls_on_learnable_target() -> None:
    rng = np.random.default_rng(0)
    learner = RiskPredictorLearner(PredictorConfig(lr=3e-3), seed=0)
    learner.stage = 3
    held = _synthetic(512, rng)
    before = learner.evaluate(*held)
    for _ in range(300):
        learner.update(*_synthetic(64, rng))
    after = learner.evaluate(*held)
    assert np.all(after < 0.3 * before), (before, after)
    assert np.all(after < 0.02), after


def test_curriculum_advance_and_trust() -> None:
    learner = RiskPredictorLearner(PredictorConfig(mse_thresholds=(0.01, 0.02, 0.03)))
    assert learner.stage == 1 and not learner.trusted().any()  # never evaluated
    assert not learner.maybe_advance([0.02, 0.0, 0.0])  # h1 above its threshold
    assert learner.stage == 1 and not learner.trusted().any()  # h2, h3 locked: not trusted
    assert learner.maybe_advance([0.01, 0.5, 0.5])  # at threshold counts as reached
    assert learner.stage == 2 and learner.trusted().tolist() == [True, False, False]
    assert not learner.maybe_advance([0.02, 0.025, 0.0])  # h2 still above 0.02
    assert learner.trusted().tolist() == [False, False, False]  # trust follows the latest error
    assert learner.maybe_advance([0.005, 0.01, 0.9])
    assert learner.stage == 3 and learner.trusted().tolist() == [True, True, False]
    assert not learner.maybe_advance([0.0, 0.0, 0.0])  # already at the last stage
    assert learner.trusted().all()
    learner.maybe_advance([float("nan"), 0.0, 0.0])  # no held-out labels: not trusted
    assert learner.trusted().tolist() == [False, True, True]


def test_predictor_state_dict_round_trip() -> None:
    cfg = PredictorConfig()
    a = RiskPredictorLearner(cfg, seed=0)
    b1, b2 = make_batch(32, seed=1), make_batch(32, seed=2)
    a.update(b1.scans, b1.feats, b1.risk_labels, b1.risk_masks)
    a.maybe_advance([0.001, 0.5, 0.5])
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = RiskPredictorLearner(cfg, seed=9)
    b.load_state_dict(torch.load(buf, weights_only=True))
    assert b.stage == 2 and b.updates == 1 and b.trusted().tolist() == [True, False, False]
    np.testing.assert_array_equal(a.heldout_mse, b.heldout_mse)
    assert a.update(b2.scans, b2.feats, b2.risk_labels, b2.risk_masks) == b.update(
        b2.scans, b2.feats, b2.risk_labels, b2.risk_masks
    )
    assert same(params(a.net), params(b.net))
    x = (b2.scans[0].numpy(), b2.feats[0].numpy())
    np.testing.assert_array_equal(a.predict(*x), b.predict(*x))


def test_predict_snapshot_refreshes_after_update() -> None:
    learner = RiskPredictorLearner(PredictorConfig(), seed=0)
    b = make_batch(32, risk_labels=np.ones((32, 3), np.float32))
    x = (b.scans[0].numpy(), b.feats[0].numpy())
    p0 = learner.predict(*x)
    learner.update(b.scans, b.feats, b.risk_labels, b.risk_masks)
    p1 = learner.predict(*x)
    np.testing.assert_allclose(
        p1, learner.predict_batch(b.scans[:1], b.feats[:1])[0].numpy(), atol=1e-5
    )
    assert not np.array_equal(p0, p1)


# ----------------------------------------------------------------------------- replay
def test_replay_add_sample_shapes_dtypes() -> None:
    buf = ReplayBuffer(100)
    buf.add(**transition(0), risk_labels=np.zeros(3), risk_masks=np.ones(3, bool))
    assert len(buf) == 1
    buf.add_batch(
        stack_transitions(
            [
                {**transition(i), "risk_labels": np.zeros(3), "risk_masks": np.ones(3)}
                for i in range(1, 10)
            ]
        )
    )
    assert len(buf) == 10 and buf.data["scans"].dtype == np.float16
    s = buf.sample(8, np.random.default_rng(0))
    assert isinstance(s, TransitionBatch)
    shapes = {k: tuple(v.shape) for k, v in s._asdict().items()}
    assert shapes == {
        "obs": (8, 35), "action": (8, 2), "reward": (8,), "next_obs": (8, 35),
        "terminated": (8,), "truncated": (8,), "scans": (8, 3, 180), "feats": (8, 6),
        "risk_labels": (8, 3), "risk_masks": (8, 3), "weights_version": (8,),
    }  # fmt: skip
    for k, v in s._asdict().items():
        assert v.dtype == (torch.int64 if k == "weights_version" else torch.float32), k
    # rows stay consistent: every field of a row comes from the same step
    i = s.reward.long()
    assert torch.equal(s.obs[:, 0].long(), i) and torch.equal(s.weights_version, i)
    torch.testing.assert_close(s.scans[:, 0, 0], 1.0 + i / 100, atol=2e-3, rtol=0)  # float16
    s2 = buf.sample(8, np.random.default_rng(0))
    assert torch.equal(s.obs, s2.obs)  # deterministic given rng
    with pytest.raises(KeyError):
        buf.add_batch({"obs": np.zeros((1, 35))})
    with pytest.raises(ValueError):
        ReplayBuffer(4).sample(1, np.random.default_rng(0))


def _labelled(i: int) -> dict:
    return {**transition(i), "risk_labels": np.zeros(3), "risk_masks": np.ones(3, bool)}


def test_replay_ring_wraps_around() -> None:
    buf = ReplayBuffer(5)
    buf.add_batch(stack_transitions([_labelled(i) for i in range(4)]))
    buf.add_batch(stack_transitions([_labelled(i) for i in range(4, 7)]))  # split write
    # slots: [5, 6, 2, 3, 4]; the oldest two (0, 1) were overwritten
    assert len(buf) == 5 and buf.ptr == 2 and buf.total_added == 7
    assert buf.data["reward"].tolist() == [5, 6, 2, 3, 4]
    buf.add_batch(stack_transitions([_labelled(i) for i in range(10, 22)]))  # more than capacity
    assert sorted(buf.data["reward"].tolist()) == [17, 18, 19, 20, 21] and buf.total_added == 19
    assert buf.data["reward"][(buf.ptr - 1) % 5] == 21  # newest just before the write pointer


def test_replay_state_dict_round_trip() -> None:
    buf = ReplayBuffer(5)
    buf.add_batch(stack_transitions([_labelled(i) for i in range(7)]))
    other = ReplayBuffer(5)
    other.load_state_dict(copy.deepcopy(buf.state_dict()))
    assert (other.ptr, other.size, other.total_added) == (buf.ptr, buf.size, buf.total_added)
    for k in buf.data:
        np.testing.assert_array_equal(other.data[k], buf.data[k])
    other.add(**_labelled(7))
    assert other.data["reward"][2] == 7
    with pytest.raises(ValueError):
        ReplayBuffer(6).load_state_dict(buf.state_dict())


def test_risk_labeler_five_step_episode() -> None:
    # next risks after steps 0..4: r1..r5 = 0.1..0.5; the episode terminates at step 4.
    # step 0 -> (r1, r2, r3) 111 | step 1 -> (r2, r3, r4) 111 | step 2 -> (r3, r4, r5) 111
    # step 3 -> (r4, r5, 0) 110  | step 4 -> (r5, 0, 0) 100
    risks = [0.1, 0.2, 0.3, 0.4, 0.5]
    lab = RiskLabeler(3)
    out_per_push = []
    for t, r in enumerate(risks):
        out_per_push.append(lab.push(transition(t, terminated=(t == 4)), r))
    assert [len(o) for o in out_per_push] == [0, 0, 1, 1, 3]  # step 0 completes with r3
    done = [tr for o in out_per_push for tr in o]
    assert [int(tr["reward"]) for tr in done] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(
        np.stack([tr["risk_labels"] for tr in done]),
        [[0.1, 0.2, 0.3], [0.2, 0.3, 0.4], [0.3, 0.4, 0.5], [0.4, 0.5, 0.0], [0.5, 0.0, 0.0]],
    )
    np.testing.assert_array_equal(
        np.stack([tr["risk_masks"] for tr in done]),
        [[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 0, 0]],
    )
    assert len(lab) == 0
    buf = ReplayBuffer(8)
    buf.add_batch(stack_transitions(done))
    assert buf.data["risk_masks"][:5].sum() == 12


def test_risk_labeler_truncation_and_flush() -> None:
    lab = RiskLabeler(3)
    assert lab.push(transition(0), 0.7) == []
    out = lab.push(transition(1, truncated=True), 0.9)  # time limit: episode over, flush
    assert [tr["risk_masks"].tolist() for tr in out] == [[True, True, False], [True, False, False]]
    np.testing.assert_allclose(out[0]["risk_labels"], [0.7, 0.9, 0.0])
    assert not out[1]["terminated"] and out[1]["truncated"]  # flags pass through untouched
    lab.push(transition(0), 0.3)
    out = lab.flush()  # e.g. the env was reset from outside
    assert len(out) == 1 and out[0]["risk_masks"].tolist() == [True, False, False]
    assert lab.flush() == []


# ----------------------------------------------------------------------------- configs
def test_configs_round_trip_through_dict() -> None:
    for cfg in (TD3Config(), TD3Config.ddpg(), PredictorConfig()):
        data = to_dict(cfg)
        # lists, as after JSON, must come back equal (tuples) with the same hash
        data = {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}
        back = from_dict(type(cfg), data)
        assert back == cfg and config_hash(back) == config_hash(cfg)
    with pytest.raises(ValueError):
        PredictorConfig(mse_thresholds=(0.1, 0.1))
