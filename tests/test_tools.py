"""The analysis tools under tools/ on hand-built scenes (expected numbers worked out in the comments)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from crar_common.baselines import StopPolicy
from crar_common.env.nav_env import NavEnv
from tests.conftest import make_scene, spec

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from collision_anatomy import anatomy  # noqa: E402

PED = {"route": [[2.0, 10.0], [8.0, 10.0]], "radius": 0.3}


class Forward:
    """Drives straight on at 1 m/s."""

    name = "forward"

    def reset(self, env) -> None:
        pass

    def act(self, obs, info):
        return [1.0, 0.0]


def test_a_pedestrian_walking_into_a_standing_robot():
    # robot stands at (5, 10); the pedestrian walks from (2, 10) at 1 m/s: contact at step 25
    # (x = 4.5, tests/test_env.py). 1 s before (step 15) it was at x = 3.5, 1.5 m away: it closed
    # 1.0 m of the gap, the robot none
    env = NavEnv(make_scene([], [PED]))
    rows = anatomy(StopPolicy(), env, [{"seed": 0, "options": {"episode": spec((5.0, 10.0, 0.0), (18.0, 18.0),
                                                                               n_peds=1)}}], 1.0)
    env.close()
    assert len(rows) == 1
    r = rows[0]
    assert r["pedestrian"] == 0 and r["steps"] == 25 and r["kind"] == "walked into"
    assert r["gap_m"] == pytest.approx(1.5) and r["closed_by_pedestrian_m"] == pytest.approx(1.0)
    assert r["closed_by_robot_m"] == pytest.approx(0.0) and r["robot_speed_at_contact"] == 0.0
    assert r["pedestrian_speed"] == 1.0


def test_a_robot_driving_into_a_standing_pedestrian():
    # the pedestrian stands at (2, 10) (speed 0); the robot starts at (5, 10) facing it and drives
    # at 1 m/s: in the last second it closed 1.0 m, the pedestrian none
    env = NavEnv(make_scene([], [PED]))
    rows = anatomy(Forward(), env, [{"seed": 0, "options": {"episode": spec((5.0, 10.0, math.pi), (18.0, 18.0),
                                                                            n_peds=1, ped_speed=0.0)}}], 1.0)
    env.close()
    assert len(rows) == 1
    r = rows[0]
    assert r["kind"] == "driven into" and r["closed_by_robot_m"] == pytest.approx(1.0)
    assert r["closed_by_pedestrian_m"] == pytest.approx(0.0)
    assert r["robot_speed_mean"] == pytest.approx(1.0) and r["robot_speed_at_contact"] == pytest.approx(1.0)


def test_scene_variant_changes_only_the_speed_range(tmp_path):
    """tools/scene_variant.py: the side study's training hall is the shipped one with other speeds."""
    import json
    from importlib import resources

    import numpy as np
    from scene_variant import main

    from crar_common.scenes import load_scene, sample_episode

    out = tmp_path / "fast.json"
    assert main(["--scene", "train", "--speed-range", "0", "2.8284", "--name", "fast", "--out", str(out)]) == 0
    shipped = json.loads(resources.files("crar_common.scenes").joinpath("train.json").read_text())
    made = json.loads(out.read_text())
    assert {k for k in shipped if shipped[k] != made[k]} == {"name", "speed_range"}
    sc = load_scene(out)
    assert sc.speed_range == (0.0, 2.8284) and sc.name == "fast"
    # the drawn walking speeds come from the new range: 9 pedestrians x 50 episodes, some above the
    # shipped hall's 1.5 m/s top (P(one draw > 1.5) = 1.33 / 2.83, so all 450 under it is ~1e-120)
    rng = np.random.default_rng(0)
    speeds = [v for _ in range(50) for v in sample_episode(sc, rng).ped_speeds]
    assert all(0.0 <= v <= 2.8284 for v in speeds) and max(speeds) > 1.5
    for bad in (["--speed-range", "2", "1"], ["--speed-range", "-1", "1"]):
        with pytest.raises(SystemExit):
            main(["--scene", "train", *bad, "--name", "x", "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        main(["--scene", "nowhere", "--speed-range", "0", "1", "--name", "x", "--out", str(tmp_path / "x.json")])


def test_q_bias_discounted_returns_by_hand():
    from q_bias import discounted_returns

    # gamma 0.5: G2 = 3, G1 = 2 + 0.5 * 3 = 3.5, G0 = 1 + 0.5 * 3.5 = 2.75
    assert discounted_returns([1.0, 2.0, 3.0], 0.5) == [2.75, 3.5, 3.0]
    assert discounted_returns([], 0.99) == []


def test_q_bias_replays_the_evaluation_episodes(tmp_path):
    """tools/q_bias.py on a real (tiny) DDPG run: the episodes are crar eval's, Q - G is reported,
    and a weights-only copy (no critics) is refused with what to use instead."""
    import shutil

    from q_bias import main, q_bias

    from crar_common.evaluation import CheckpointPolicy, evaluate
    from crar_common.training.local import LocalTrainer
    from tests.test_training import tiny_config

    run = tmp_path / "run"
    t = LocalTrainer(tiny_config("ddpg", episodes=2, checkpoint_every=2), run, progress=False, tensorboard=False)
    t.run(2)
    t.close()
    ck = run / "checkpoints" / "ckpt-000002"
    r = q_bias(ck, "test1", 2, 0)
    pol = CheckpointPolicy(ck)
    ev = evaluate(pol, "test1", 2, 0, config=pol.env_config, progress=False)
    assert [e["steps"] for e in r["per_episode"]] == [e.steps for e in ev["episodes"]]
    assert r["algo"] == "ddpg" and r["steps"] == sum(e.steps for e in ev["episodes"])
    assert abs(r["mean_bias_t0"] - (r["mean_q0"] - r["mean_g0"])) < 1e-9
    weights_only = tmp_path / "weights-only"
    shutil.copytree(ck, weights_only, ignore=shutil.ignore_patterns("trainer.pt", "replay.npz"))
    with pytest.raises(SystemExit):
        main(["--checkpoint", str(weights_only), "--episodes", "1"])


def test_timeout_anatomy_a_robot_frozen_before_a_box():
    # the robot stands at (3, 10) facing the box whose face is x = 5.5 (tests/test_env.py: the
    # straight-ahead beam reads 2.5 m); 3 s limit at dt 0.1 = 30 steps, all at speed 0: frozen,
    # still for all 3.0 s, no progress toward the goal 12 m east
    from timeout_anatomy import timeouts

    box = {"kind": "box", "name": "box", "center": [6.0, 10.0], "size": [1.0, 1.0], "height": 1.0}
    env = NavEnv(make_scene([box], [], time_limit_s=3.0))
    rows = timeouts(StopPolicy(), env, [{"seed": 0, "options": {"episode": spec((3.0, 10.0, 0.0), (15.0, 10.0))}}],
                    1.0)
    env.close()
    assert len(rows) == 1
    r = rows[0]
    assert r["kind"] == "frozen" and r["steps"] == 30 and r["still_s"] == pytest.approx(3.0)
    assert r["progress_m"] == 0.0 and r["rho_start_m"] == pytest.approx(12.0)
    assert r["speed_last_window"] == 0.0 and r["min_range_end_m"] == pytest.approx(2.5, abs=1e-3)


def test_timeout_anatomy_a_robot_driving_away_and_an_arrival_left_out():
    # at 1 m/s facing away from a goal 3 m east: after 30 steps it is 6 m off, progress -3 m,
    # closest 3 m (the start), moving over the last second: wandering. The same drive facing the
    # goal arrives (3 m at 1 m/s within the 3 s) and is not a timeout: no record
    from timeout_anatomy import timeouts

    env = NavEnv(make_scene([], [], time_limit_s=3.0))
    rows = timeouts(Forward(), env, [{"seed": 0, "options": {"episode": spec((15.0, 10.0, math.pi), (18.0, 10.0))}},
                                     {"seed": 0, "options": {"episode": spec((15.0, 10.0, 0.0), (18.0, 10.0))}}], 1.0)
    env.close()
    assert [r["episode"] for r in rows] == [0]
    r = rows[0]
    assert r["kind"] == "wandering" and r["still_s"] == 0.0
    assert r["progress_m"] == pytest.approx(-3.0) and r["rho_min_m"] == pytest.approx(3.0)
    assert r["speed_last_window"] == pytest.approx(1.0)


class Circle:
    """Drives a circle: 1 m/s at 1 rad/s (radius 1 m, one lap in 2 pi s)."""

    name = "circle"

    def reset(self, env) -> None:
        pass

    def act(self, obs, info):
        return [1.0, 1.0]


def test_timeout_anatomy_a_robot_circling():
    # 10 s limit, window 6.3 s = 63 steps of 0.1 m each turning by 0.1 rad: 6.3 m driven along a
    # regular polygon (side 0.1 m, exterior angle 0.1 rad) whose vertices lie on a circle of radius
    # R = 0.05 / sin(0.05); the chord between the window's ends is 2 R |sin(6.3 / 2)| = 0.017 m,
    # under a quarter of the path: circling. A straight drive over the same window nets all of it
    from timeout_anatomy import timeouts

    env = NavEnv(make_scene([], [], time_limit_s=10.0))
    rows = timeouts(Circle(), env, [{"seed": 0, "options": {"episode": spec((10.0, 10.0, 0.0), (18.0, 3.0))}}], 6.3)
    straight = timeouts(Forward(), env, [{"seed": 0, "options": {"episode": spec((2.0, 10.0, 0.0), (2.0, 18.0))}}],
                        6.3)
    env.close()
    r = rows[0]
    assert r["kind"] == "circling" and r["speed_last_window"] == pytest.approx(1.0)
    assert r["path_last_window_m"] == pytest.approx(6.3)
    assert r["net_last_window_m"] == pytest.approx(2 * 0.05 / math.sin(0.05) * abs(math.sin(6.3 / 2)), abs=1e-6)
    s = straight[0]
    assert s["kind"] == "wandering" and s["net_last_window_m"] == pytest.approx(6.3)


def test_goal_clip_changes_only_a_distance_beyond_the_limit():
    from goal_clip import ClippedGoal, longest_start_goal

    from crar_common.scenes import scene_from_dict

    class Recorder:
        name = "rec"
        env_config = "cfg"

        def __init__(self):
            self.seen = []

        def reset(self, env):
            pass

        def act(self, obs, info):
            self.seen.append(dict(info))
            return [0.0, 0.0]

    rec = Recorder()
    clip = ClippedGoal(rec, 29.5)
    far = {"goal_distance": 53.4, "goal_bearing": 0.3, "scan": "s", "velocity": (0.0, 0.0)}
    near = {"goal_distance": 12.0, "goal_bearing": -1.0, "scan": "s", "velocity": (1.0, 0.5)}
    clip.act(None, far)
    clip.act(None, near)
    assert rec.seen[0] == {**far, "goal_distance": 29.5} and far["goal_distance"] == 53.4  # caller's dict kept
    assert rec.seen[1] == near and clip.env_config == "cfg"
    # a hall whose start is always (2, 2) and goal always (5, 6): every draw is 5 m (3-4-5)
    hall = scene_from_dict({
        "name": "fixed", "size": [20.0, 20.0], "time_limit_s": 10.0, "obstacles": [], "pedestrians": [],
        "speed_range": [1.0, 1.0], "start_region": {"x": [2, 2], "y": [2, 2]},
        "goal_region": {"x": [5, 5], "y": [6, 6]}, "min_start_goal": 1.0, "spawn_clearance": 0.1})
    assert longest_start_goal(hall, 5) == pytest.approx(5.0)


def test_time_to_quality_curve_and_its_first_checkpoint_at_target():
    from time_to_quality import curve, format_report

    rows = [{"episode": 50, "wall_s": 600.0, "env_steps": 9000, "sr": 0.7},
            {"episode": 25, "wall_s": 300.0, "env_steps": 5000, "sr": 0.4},
            {"episode": 100, "wall_s": 1500.0, "env_steps": 20000, "sr": 0.92},
            {"episode": 75, "wall_s": 1100.0, "env_steps": 15000, "sr": 0.9}]
    res = curve(rows, 0.9)
    assert [r["episode"] for r in res["rows"]] == [25, 50, 75, 100]  # by wall time
    assert res["first_at_target"]["episode"] == 75  # 0.9 counts as reached: SR >= target
    assert curve(rows, 0.95)["first_at_target"] is None
    text = format_report(res)
    assert "| 75 | 18.3 min | 15,000 | 0.90 |" in text and "episode 75 after 18.3 min" in text


def test_budget_curves_takes_the_validations_out_of_the_training_time(tmp_path):
    import json

    from budget_curves import curve, first_at, validation_seconds

    # 12 episodes of 100 steps, 1 s each; a 30 s validation after episode 10 and one after 12
    wall, lines = 0.0, []
    for ep in range(1, 13):
        wall += 1.0 + (30.0 if ep == 11 else 0.0)
        lines.append({"episode": ep, "steps": 100, "env_steps": 100 * ep, "wall_s": wall})
        if ep == 10:
            lines.append({"eval": {"episode": 10, "SR": 0.5, "CR": 0.3, "TR": 0.2}})
    lines.append({"eval": {"episode": 12, "SR": 0.75, "CR": 0.25, "TR": 0.0}})
    lines.insert(3, {"episode": 3, "steps": 100, "env_steps": 300, "wall_s": 99.0, "refill": True})  # ignored
    m = tmp_path / "metrics.jsonl"
    m.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    from budget_curves import read_metrics

    episodes, _ = read_metrics(m)
    assert validation_seconds(episodes, 10) == pytest.approx(30.0)  # gap 31 s less the 1 s episode 11 takes
    assert validation_seconds(episodes, 12) == 0.0  # no episode after it yet
    rows = curve(m)
    assert [(r["episode"], r["wall_s"], r["train_s"]) for r in rows] == [(10, 10.0, 10.0), (12, 42.0, 12.0)]
    assert first_at(rows, 0.7)["episode"] == 12 and first_at(rows, 0.9) is None


def test_policy_variant_target_and_average(tmp_path):
    """The target actor replaces the policy with the trainer state's actor_target; the average of
    two checkpoints is their elementwise midpoint; the predictor stays the source's; the result
    loads as a policy for `crar eval`; checkpoints of two configs refuse to average."""
    import torch
    from policy_variant import averaged_policy, main, target_policy

    from crar_common.checkpoint import load_weights, read_meta, write_checkpoint
    from crar_common.evaluation import make_policy
    from crar_common.run_config import build_config
    from tests.checkpoint_support import fresh_checkpoint

    cfg = build_config("crar", {}, profile="general")
    a = fresh_checkpoint(cfg, tmp_path / "ck", seed=0, name="ckpt-000001")
    b = fresh_checkpoint(cfg, tmp_path / "ck", seed=1, name="ckpt-000002")
    wa, wb = load_weights(a), load_weights(b)
    k = "policy.net.0.weight"
    assert not torch.equal(wa[k], wb[k])

    avg = averaged_policy([a, b])
    x, y = wa[k][3, 4].item(), wb[k][3, 4].item()
    assert avg[k][3, 4].item() == pytest.approx((x + y) / 2, abs=1e-7)
    assert all(torch.equal(avg[n], wb[n]) for n in wb if not n.startswith("policy."))  # the last one's predictor

    # a trainer state whose target actor is the online actor plus 0.5 everywhere
    online = {n[len("policy."):]: t for n, t in wa.items() if n.startswith("policy.")}
    c = write_checkpoint(tmp_path / "ck", "ckpt-000003", dict(wa), read_meta(a),
                         trainer_state={"td3": {"actor_target": {n: t + 0.5 for n, t in online.items()}}})
    tgt = target_policy(c)
    assert tgt[k][3, 4].item() == pytest.approx(x + 0.5, abs=1e-6)
    assert torch.equal(tgt["policy.out.bias"], tgt["policy.net.4.bias"])  # the two names of the output layer
    with pytest.raises(ValueError, match="no trainer state"):
        target_policy(a)

    assert main(["average", "--checkpoint", str(a), "--checkpoint", str(b), "--out", str(tmp_path / "avg")]) == 0
    assert read_meta(tmp_path / "avg")["policy_variant"].startswith("mean policy of")
    make_policy(str(tmp_path / "avg"))  # loads as any checkpoint
    other = fresh_checkpoint(build_config("crar", {"env": {"robot": {"sector_pool": "mean"}}}, profile="general"),
                             tmp_path / "other", name="ckpt-000001")
    assert main(["average", "--checkpoint", str(a), "--checkpoint", str(other), "--out", str(tmp_path / "x")]) == 2


def test_a_replay_plays_the_episodes_crar_eval_scored():
    # A `general` checkpoint (goal horizon 10 m, sector minima) on a scene family: the replay tools
    # must act in the policy's own env config and play world i in episode i, as `crar eval` does, or
    # they measure other episodes than the ones scored (the default config has a 72.1 m horizon and
    # mean sectors; a family without an index draws its world from the reset seed).
    import argparse

    from replay_common import replay

    from crar_common.evaluation import evaluate, make_policy

    def played(policy, env, resets, window):
        rows = []
        for kw in resets:
            obs, info = env.reset(**kw)
            policy.reset(env)
            steps = 0
            while True:
                obs, _, term, trunc, info = env.step(policy.act(obs, info))
                steps += 1
                if term or trunc:
                    break
            rows.append((env.scene.name, info["event"], steps))
        return rows

    rows, env = replay(played, argparse.Namespace(policy="crar", scene="unseen", episodes=2, seed=0, window=1.0))
    assert env.cfg.rho_max == 10.0 and env.cfg.robot.sector_pool == "min"
    pol = make_policy("crar")
    res = evaluate(pol, "unseen", episodes=2, seed=0, config=pol.env_config, progress=False)
    assert rows == [(w["world"], e.outcome, e.steps) for w, e in zip(res["worlds"], res["episodes"], strict=True)]
    assert rows[0][0] != rows[1][0]  # two different worlds of the family
