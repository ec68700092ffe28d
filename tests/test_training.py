"""Acting function, variants, local training, checkpoints and exact resume."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from crar_common import checkpoint as ckpt
from crar_common.acting import ActingParams, SensorInput
from crar_common.agent import CRARAgent
from crar_common.agents.policy import InferencePolicy
from crar_common.config import EnvConfig, EpisodeConfig
from crar_common.evaluation import evaluate, make_policy
from crar_common.run_config import VARIANTS, CRARConfig, make_config
from crar_common.training.local import LocalTrainer


def tiny_config(variant: str = "crar", **train) -> CRARConfig:
    """Small nets, short episodes: the loop's logic with a CI-sized budget."""
    base = make_config(variant, **{"warmup_steps": 40, "learning_starts": 40, "utd": 0.25, "eval_every": 0,
                                   "checkpoint_every": 2, "torch_threads": 1, **train})
    td3 = dataclasses.replace(base.td3, batch_size=32, hidden=(32, 32))
    pred = dataclasses.replace(base.predictor, eval_every=20, heldout_size=256, batch_size=64)
    env = EnvConfig(episode=EpisodeConfig(time_limit_s=6.0))  # 60 steps
    return dataclasses.replace(base, td3=td3, predictor=pred, env=env)


def policy_for(cfg: CRARConfig) -> ActingParams:
    torch.manual_seed(0)
    pol = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
    return ActingParams.from_policy(cfg, pol)


def at_rest(scan) -> SensorInput:
    """A robot standing still on its goal (rho = phi = v = omega = 0) seeing ``scan``."""
    return SensorInput(scan, 0.0, 0.0, 0.0, 0.0)


def wall_scan(dist: float) -> np.ndarray:
    """A flat wall `dist` metres straight ahead (perpendicular): beam at angle a reads dist / cos a
    within the LiDAR range, l_max elsewhere."""
    ang = np.arange(180) * 2 * np.pi / 180
    with np.errstate(divide="ignore"):
        r = np.where(np.cos(ang) > 0, dist / np.cos(ang), np.inf)
    return np.clip(r, 0.12, 3.5).astype(np.float32)


def test_variants_differ_only_in_variant_config():
    base = make_config("crar").to_dict()
    for name in VARIANTS:
        d = make_config(name).to_dict()
        assert d["variant"]["name"] == name
        diff = {k for k in base if base[k] != d[k]}
        allowed = {"variant", "td3"} if VARIANTS[name].algo == "ddpg" else {"variant"}
        assert diff <= allowed, (name, diff)
    assert VARIANTS["sesn"].approximation and VARIANTS["o-td3"].approximation
    with pytest.raises(ValueError):
        make_config("ppo")


def test_config_round_trips_through_json():
    cfg = make_config("crar-d", episodes=7)
    again = CRARConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.hash == cfg.hash
    assert make_config("crar").hash != cfg.hash


@pytest.mark.parametrize("mode,expected", [("none", 0.0), ("instantaneous", None)])
def test_observe_fills_the_risk_slot(mode, expected):
    cfg = make_config("crar-rc" if mode == "none" else "crar-sc")
    agent = CRARAgent(policy_for(cfg))
    scan = wall_scan(0.5)
    o = agent.observe(at_rest(scan))
    from crar_common.risk import compute_real_risk_norm

    want = compute_real_risk_norm(scan, cfg.risk) if expected is None else expected
    assert o.obs[34] == pytest.approx(want)
    assert o.scans.shape == (3, 180) and np.array_equal(o.scans[0], scan)  # first frame repeated
    assert o.feats[4] == pytest.approx(0.5 / 3.5)  # nearest range / l_max


class ConstKernel:
    """A policy kernel that proposes the same normalised action for every observation."""

    def __init__(self, a_n):
        self.a_n = np.asarray(a_n, np.float32)

    def __call__(self, obs):
        return np.tile(self.a_n, (len(obs), 1))


def test_correction_fires_on_high_risk_and_k_eta_counts_the_policys_own_agreement():
    cfg = make_config("crar")
    agent = CRARAgent(policy_for(cfg))
    o = agent.observe(at_rest(wall_scan(0.3)))  # wall 0.3 m ahead: risk' well over k_risk
    assert o.risk_now >= cfg.risk.k_risk
    res = agent.act(o)
    assert res.corrected and res.gate.sigma == 0  # no horizon trusted yet: the current risk triggered
    # the executed action is a* and is stored normalised: v = (a_n + 1) / 2 * 2
    assert res.action_norm[0] == pytest.approx(res.action[0] - 1.0, abs=1e-6)
    a_star_n = np.array([res.action[0] - 1.0, res.action[1] / 2.0], np.float32)
    # a policy that has learned a*: agreement even with heavy exploration noise on the proposal
    learned = CRARAgent(dataclasses.replace(agent.params, policy=ConstKernel(a_star_n)))
    r = learned.act(learned.observe(at_rest(wall_scan(0.3))), explore_std=0.8, rng=np.random.default_rng(1))
    assert r.corrected and r.gate.agreed and learned.corrector.k_eta == 1
    off = (abs(r.policy_action[0] - r.gate.v_star) > cfg.risk.k_nu
           or abs(r.policy_action[1] - r.gate.omega_star) > cfg.risk.k_omega)
    assert off  # the noisy proposal alone would have failed eq. (14)
    # a policy far from a*: no agreement even when the proposal (warm-up) happens to equal a*
    naive = CRARAgent(dataclasses.replace(agent.params, policy=ConstKernel([1.0, 1.0])))
    r = naive.act(naive.observe(at_rest(wall_scan(0.3))), a_n=a_star_n)
    assert r.corrected and not r.gate.agreed and naive.corrector.k_eta == 0
    # warm-up (the action is the uniform one given, the net untrained): a policy whose own action
    # is a* agrees, and the agreement is reported but not counted
    warm = CRARAgent(dataclasses.replace(agent.params, policy=ConstKernel(a_star_n)))
    r = warm.act(warm.observe(at_rest(wall_scan(0.3))), a_n=np.array([0.3, -0.7], np.float32))
    assert r.corrected and r.gate.agreed and warm.corrector.k_eta == 0
    r = warm.act(warm.observe(at_rest(wall_scan(0.3))))  # the policy itself acts: counted
    assert r.corrected and r.gate.agreed and warm.corrector.k_eta == 1
    # a free scan does not trigger
    assert not agent.act(agent.observe(at_rest(np.full(180, 3.5, np.float32)))).corrected


def test_baseline_variants_never_correct_or_penalise():
    cfg = make_config("td3")
    agent = CRARAgent(policy_for(cfg))
    for _ in range(5):
        res = agent.act(agent.observe(at_rest(wall_scan(0.3))))
        assert not res.corrected and res.risk_penalty == 0.0


def test_risk_reward_after_t_cons_steps():
    cfg = make_config("crar-rs")  # risk reward on, correction off
    agent = CRARAgent(policy_for(cfg))
    pens = [agent.act(agent.observe(at_rest(wall_scan(0.3)))).risk_penalty for _ in range(4)]
    # t_cons = 3: steps 1, 2 no penalty; steps 3, 4 -e^{-0} r_risk = -5 (sigma 0: real risk)
    assert pens == [0.0, 0.0, -5.0, -5.0]


def _params(tr: LocalTrainer) -> np.ndarray:
    return torch.cat([p.detach().flatten() for p in tr.td3.actor.parameters()]).numpy()


def test_resume_continues_identically(tmp_path):
    cfg = tiny_config("crar", episodes=4)
    a = LocalTrainer(cfg, tmp_path / "a", save_replay=True, progress=False, tensorboard=False)
    a.run(4)
    a.close()
    b = LocalTrainer(cfg, tmp_path / "b", save_replay=True, progress=False, tensorboard=False)
    b.run(2)
    b.close()
    c = LocalTrainer(cfg, tmp_path / "b", resume=True, save_replay=True, progress=False, tensorboard=False)
    assert c.episode == 2 and c.env_steps == b.env_steps and c.updates == b.updates
    c.run(4)
    c.close()
    assert a.updates > 0 and (a.env_steps, a.updates) == (c.env_steps, c.updates)
    np.testing.assert_array_equal(_params(a), _params(c))
    ra = [json.loads(x)["return"] for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    rb = [json.loads(x)["return"] for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert ra == rb
    # the checkpoint evaluates like any other policy
    pol = make_policy(str(tmp_path / "a"))
    res = evaluate(pol, "test1", episodes=1, seed=0, config=pol.env_config, progress=False)
    assert res["aggregate"]["episodes"] == 1


def test_a_run_resumed_with_more_episodes_continues_as_one_run(tmp_path):
    """A run of 2 episodes resumed under a config asking for 4 (only train.episodes differs) goes on
    to episode 4 exactly as a run that asked for 4 from the start: the episode budget is read by no
    step, only by the stop."""
    a = LocalTrainer(tiny_config("crar", episodes=4), tmp_path / "a", save_replay=True, progress=False,
                     tensorboard=False)
    a.run()
    a.close()
    b = LocalTrainer(tiny_config("crar", episodes=2), tmp_path / "b", save_replay=True, progress=False,
                     tensorboard=False)
    b.run()
    b.close()
    assert b.episode == 2
    c = LocalTrainer(tiny_config("crar", episodes=4), tmp_path / "b", resume=True, save_replay=True,
                     progress=False, tensorboard=False)
    assert c.episode == 2
    c.run()
    c.close()
    assert c.episode == 4 and a.updates > 0 and (a.env_steps, a.updates) == (c.env_steps, c.updates)
    np.testing.assert_array_equal(_params(a), _params(c))
    # the episode budget and another setting: refused, naming both
    with pytest.raises(ValueError, match=r"train\.episodes: 4 -> 6.*train\.utd"):
        LocalTrainer(tiny_config("crar", episodes=6, utd=0.5), tmp_path / "b", resume=True, progress=False,
                     tensorboard=False)


def test_resume_refuses_another_config(tmp_path):
    cfg = tiny_config("crar", episodes=2)
    t = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    t.run(2)
    t.close()
    with pytest.raises(ValueError, match="config"):
        LocalTrainer(tiny_config("crar", episodes=2, utd=0.5), tmp_path, resume=True, progress=False,
                     tensorboard=False)


def test_corrupt_newest_checkpoint_is_skipped(tmp_path, caplog):
    cfg = tiny_config("td3", episodes=4)
    t = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    t.run(4)
    t.close()
    cks = ckpt.list_checkpoints(tmp_path / "checkpoints")
    assert [p.name for p in cks] == ["ckpt-000002", "ckpt-000004"]
    (cks[-1] / "weights.safetensors").write_bytes(b"garbage")
    assert ckpt.latest_valid(tmp_path / "checkpoints") == cks[0]
    assert "skipping corrupt checkpoint" in caplog.text
    r = LocalTrainer(cfg, tmp_path, resume=True, progress=False, tensorboard=False)
    assert r.episode == 2
    r.close()


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_trains_one_episode(tmp_path, variant):
    t = LocalTrainer(tiny_config(variant, episodes=1, warmup_steps=10, learning_starts=10), tmp_path,
                     progress=False, tensorboard=False)
    out = t.run(1)
    t.close()
    assert out["episodes"] == 1 and out["updates"] >= 1


def test_ctrl_c_writes_a_final_checkpoint(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "services.cli", "train", "--local", "--variant", "td3", "--episodes", "500",
           "--run-dir", str(tmp_path), "--eval-every", "0", "--checkpoint-every", "1000", "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    deadline = time.time() + 60
    while time.time() < deadline and not (tmp_path / "metrics.jsonl").exists():
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "resume with" in out
    found = ckpt.latest_valid(tmp_path / "checkpoints")
    assert found is not None and ckpt.read_meta(found)["variant"] == "td3"


def test_two_trainers_never_share_a_run_dir(tmp_path):
    """A second trainer (or `crar reproduce`) on a run directory in use is refused with the holder's
    pid; once the first closes, the directory is free again."""
    import os

    from crar_common.training.dirlock import DirLock, DirLockedError

    cfg = tiny_config("td3", episodes=1)
    first = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    with pytest.raises(DirLockedError, match=f"pid {os.getpid()}"):
        LocalTrainer(cfg, tmp_path, resume=True, progress=False, tensorboard=False)
    first.close()
    LocalTrainer(cfg, tmp_path, resume=True, progress=False, tensorboard=False).close()
    with DirLock(tmp_path / "repro", "crar reproduce"), pytest.raises(DirLockedError, match="crar reproduce"):
        DirLock(tmp_path / "repro", "crar reproduce").acquire()


@pytest.mark.parametrize("overtime", ["terminal", "bootstrap"])
def test_a_timeout_is_learned_as_the_config_says(overtime):
    """The time-limit step: "terminal" keeps r_overtime and stops the bootstrap; "bootstrap" keeps
    the bootstrap and takes r_overtime out; other steps are untouched."""
    from crar_common.training.actor_loop import timeout_for_learning

    info = {"reward_terms": {"overtime": -50.0, "progress": 0.3}}
    r, term = timeout_for_learning(-49.7, False, True, info, overtime)
    assert (r, term) == ((-49.7, True) if overtime == "terminal" else (pytest.approx(0.3), False))
    assert timeout_for_learning(-100.0, True, False, {"reward_terms": {}}, overtime) == (-100.0, True)
    assert timeout_for_learning(0.5, False, False, info, overtime) == (0.5, False)


def test_two_runs_never_mix_in_one_directory(tmp_path):
    """Without --resume a directory that holds a run is refused (naming --resume and --force);
    --force deletes the old run, so metrics.jsonl holds the new run only."""
    from crar_common.training.local import RunExistsError

    cfg = tiny_config("td3", episodes=1, warmup_steps=10, learning_starts=10)
    t = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    t.run(1)
    t.close()
    with pytest.raises(RunExistsError, match="--resume.*--force"):
        LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "services.cli", "train", "--local", "--variant", "td3", "--episodes", "1",
           "--run-dir", str(tmp_path), "--no-progress"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1],
                       timeout=120)
    assert r.returncode == 2 and "--resume" in r.stderr and "--force" in r.stderr and "Traceback" not in r.stderr
    t = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False, force=True)
    assert not (tmp_path / "checkpoints").exists()
    t.run(1)
    t.close()
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [x["episode"] for x in lines] == [1]


def test_refill_episodes_after_a_resume_do_not_count(tmp_path):
    """Resumed without --save-replay, the episodes that only refill the replay up to
    learning_starts are logged as refill episodes and do not count toward the budget."""
    cfg = tiny_config("crar", episodes=3)
    a = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    a.run(3)
    a.close()
    b = LocalTrainer(cfg, tmp_path, resume=True, progress=False, tensorboard=False)
    assert b.episode == 3 and b.refilling()  # the replay was not saved: empty, below learning_starts
    b.run(5)
    assert b.episode == 5 and b.refill_episodes >= 1 and not b.refilling()
    b.close()
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    refills = [r for r in rows if r.get("refill")]
    counted = [r for r in rows if "episode" in r and "outcome" in r]
    assert len(refills) == b.refill_episodes and "episode" not in refills[0]
    assert [r["episode"] for r in counted] == [1, 2, 3, 4, 5]
    assert sum(r["steps"] for r in refills) >= cfg.train.learning_starts  # they refilled the replay
    c = LocalTrainer(cfg, tmp_path, resume=True, progress=False, tensorboard=False)
    assert c.episode == 5 and c.refill_episodes == b.refill_episodes  # kept in the checkpoint
    c.close()


def test_next_validation_after_a_count():
    from crar_common.training.evaluator_loop import next_eval_at

    # by hand: every 50 fleet episodes; a count on a multiple waits for the next one
    assert [next_eval_at(n, 50) for n in (0, 1, 49, 50, 51, 130)] == [50, 50, 50, 100, 100, 150]


def test_the_cluster_evaluator_validates_as_local_training_does(tmp_path):
    """The cluster's evaluator runs local training's validation (the same seeds, scene and
    acting core) on the newest published weights, once each time the fleet's count passes a
    multiple of eval_every; before any weights are published it waits."""
    from crar_common.training.evaluator_loop import EvaluatorWorker
    from crar_common.transport.weights import InMemoryWeightStore

    cfg = tiny_config("crar", eval_episodes=3)
    sent: list[dict] = []
    counts = iter([None, {"episodes": 0}, {"episodes": 2}])
    waiting = EvaluatorWorker(cfg, InMemoryWeightStore(cfg.hash), sent.append, lambda: next(counts), every=2)
    assert [waiting.poll() for _ in range(3)] == [None, None, None] and waiting.next_at == 2 and not sent

    tr = LocalTrainer(cfg, tmp_path, progress=False, tensorboard=False)
    try:
        tr.run(3)  # ends with a checkpoint: published weights == the actor's
        local = tr.evaluate()
        counts = iter([{"episodes": 0}, {"episodes": 1}, {"episodes": 2}, {"episodes": 3}, {"episodes": 5},
                       {"episodes": 5}])
        ev = EvaluatorWorker(cfg, tr.weights, sent.append, lambda: next(counts), every=2)
        for _ in range(6):
            ev.poll()
    finally:
        tr.close()
    assert [r["eval"]["episode"] for r in sent] == [2, 5]  # at 2, not again at 3, at 5 (past 4), not again
    for r in sent:
        same = json.dumps({k: r["eval"][k] for k in local}, sort_keys=True) == json.dumps(local, sort_keys=True)
        assert same and r["eval"]["episodes"] == 3  # (json: the rho columns are NaN with no success)
        assert r["eval"]["weights_version"] == tr.weights.version
    restarted = EvaluatorWorker(cfg, tr.weights, sent.append, lambda: {"episodes": 130}, every=50)
    assert restarted.poll() is None and restarted.next_at == 150  # the next multiple, not the missed ones


def test_the_evaluator_stops_mid_validation_and_idles_when_disabled(tmp_path):
    """A stop asked for during a validation ends it between episodes with nothing sent (the process
    exits within its grace period); eval_every 0 idles instead of failing the cluster."""
    import threading

    from crar_common.training.evaluator_loop import EvaluatorWorker
    from crar_common.transport.weights import InMemoryWeightStore

    cfg = tiny_config("crar", eval_episodes=3)
    store = InMemoryWeightStore(cfg.hash)
    store.publish(InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot).state_dict(), trusted=[False] * 3)
    sent: list[dict] = []
    counts = iter([{"episodes": 0}, {"episodes": 4}, {"episodes": 4}])
    ev = EvaluatorWorker(cfg, store, sent.append, lambda: next(counts), every=2)
    assert ev.poll() is None and ev.next_at == 2
    ev.stop.set()
    assert ev.poll() is None and not sent and ev.next_at == 2  # stopped before an episode: not sent, still due
    ev.stop.clear()
    assert ev.poll()["episode"] == 4 and len(sent) == 1 and ev.next_at == 6  # the same validation, finished
    off = EvaluatorWorker(cfg, store, sent.append, lambda: {"episodes": 100}, every=0)
    stop = threading.Event()
    t = threading.Thread(target=off.run, args=(stop,))
    t.start()
    time.sleep(0.3)
    assert t.is_alive() and off.poll() is None  # idles, never validates
    stop.set()
    t.join(5)
    assert not t.is_alive() and len(sent) == 1  # only the first evaluator's


def test_fleet_episodes_skip_a_malformed_validation_record(tmp_path):
    from crar_common.training.episode_log import EpisodeLog, FleetEpisodes

    class Source:
        def __init__(self):
            self.batches = [[{"eval": "SR 0.5"}, {"eval": {"episode": 3, "SR": 0.5}},
                             {"actor_id": 0, "episode": 1, "outcome": "success", "env_steps": 50}]]

        def poll(self):
            return self.batches.pop(0) if self.batches else []

    log = EpisodeLog(tmp_path)  # with TensorBoard: a record without CR / TR / rho_T is not fatal
    fleet = FleetEpisodes(log, Source())
    assert fleet.poll({"updates": 7}) == 3 and fleet.episode == 1 and fleet.last_eval == {"episode": 3, "SR": 0.5}
    log.close()
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows[0] == {"eval": {"episode": 3, "SR": 0.5}} and rows[1]["episode"] == 1 and len(rows) == 2


def test_the_actor_trains_under_the_margin_and_validation_does_not():
    from crar_common.training.actor_loop import ActorWorker
    from crar_common.transport.replay import InMemoryReplay
    from crar_common.transport.weights import InMemoryWeightStore

    cfg = tiny_config("td3")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(
        cfg.env, episode=dataclasses.replace(cfg.env.episode, train_margin=0.1)))
    worker = ActorWorker(cfg, 0, InMemoryReplay(100), InMemoryWeightStore(cfg.hash))
    try:
        assert worker.env.cfg.episode.collision_clearance == pytest.approx(0.1)
    finally:
        worker.env.close()
    assert cfg.env.episode.collision_clearance == 0.0  # what validation and evaluation run
    # off by default: a config stored before the field keeps its hash (models/crar)
    meta = json.loads((Path(__file__).resolve().parents[1] / "models" / "crar" / "meta.json").read_text())
    assert "train_margin" not in meta["config"]["env"]["episode"]
    assert CRARConfig.from_dict(meta["config"]).hash == meta["config_hash"]


def test_the_actor_draws_its_training_worlds_under_the_density_curriculum():
    from crar_common.scenes import families as F
    from crar_common.training.actor_loop import ActorWorker, train_episode_seed
    from crar_common.transport.replay import InMemoryReplay
    from crar_common.transport.weights import InMemoryWeightStore

    cfg = tiny_config("td3", scene="generated", density_ramp_episodes=4, density_ramp_start=0.05)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, rho_max=10.0))
    worker = ActorWorker(cfg, 1, InMemoryReplay(100), InMemoryWeightStore(cfg.hash))
    fam = F.FAMILIES["generated"]
    try:
        for episode, cap in ((0, 0.05), (2, 0.125), (4, None)):  # 0.05 + 0.15 * episode / 4, then none
            worker.stats.episodes = episode
            worker._begin_episode()
            seed = train_episode_seed(cfg.train.seed, 1, episode)
            assert worker.env.scene == F.drawn_world(fam, seed, density_max=cap)
            if cap is not None:
                assert worker.env.scene.extra["generated"]["target_density"] <= cap + 1e-9
    finally:
        worker.env.close()
    with pytest.raises(ValueError, match="density curriculum needs drawn training worlds"):
        ActorWorker(tiny_config("td3", density_ramp_episodes=4), 0, InMemoryReplay(100), InMemoryWeightStore(cfg.hash))
