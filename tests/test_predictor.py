"""The risk predictor (Fig. 2, eq. 4) and its sigma curriculum; the learner step shared by both wirings."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from crar_common.agents import (
    FastRiskPredictor,
    PredictorConfig,
    RiskPredictorLearner,
    RiskPredictorNet,
    TD3Config,
    masked_mse,
)
from crar_common.config import config_hash, from_dict, to_dict
from crar_common.replay import ReplayBuffer, RiskLabeler, TransitionBatch, stack_transitions
from tests.test_agents import make_batch, params, same, transition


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


@pytest.mark.parametrize("circular", [True, False])
def test_predictor_forward_equals_torch_layers_bit_for_bit(circular: bool) -> None:
    """The forward's concatenated circular padding and its max of even / odd positions give the
    values and gradients of Conv1d(padding_mode="circular") and MaxPool1d(2), exactly."""
    torch.manual_seed(3)
    net = RiskPredictorNet(PredictorConfig(conv_circular_pad=circular))
    ref_pool = torch.nn.MaxPool1d(net.pool)

    def reference(scans: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        h = net.attention(net.conv(torch.clamp(scans * net.inv_l_max, 0.0, 1.0)))
        z = torch.cat([net.scan_fc(ref_pool(h).flatten(1)), net.robot_fc(feats)], dim=-1)
        return net.heads(net.fuse(z))

    scans, feats = torch.rand(64, 3, 180) * 4.0, torch.rand(64, 6) * 2 - 1
    target = torch.rand(64, 3)
    grads = []
    for fn in (net.forward, reference):
        net.zero_grad(set_to_none=True)
        out = fn(scans, feats)
        ((out - target) ** 2).mean().backward()
        grads.append((out.detach(), [p.grad.clone() for p in net.parameters()]))
    (out_a, g_a), (out_b, g_b) = grads
    assert torch.equal(out_a, out_b)
    assert all(torch.equal(a, b) for a, b in zip(g_a, g_b, strict=True))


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

