"""`crar eval --correct`: a trained model with Algorithm 1 as a deploy-time shield, the way `/act`
runs it for a robot that sends `reset` at each episode's start (k_eta re-armed per episode)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from crar_common.evaluation import CheckpointPolicy, make_policy
from crar_common.run_config import build_config
from tests.checkpoint_support import fresh_checkpoint


def checkpoint(tmp_path, variant: str = "crar"):
    return fresh_checkpoint(build_config(variant, profile="general"), tmp_path / variant / "checkpoints")


def test_the_shield_is_rearmed_every_episode(tmp_path):
    path = checkpoint(tmp_path)
    pol = CheckpointPolicy(path, correct=True)
    assert pol.name.endswith("+RC") and pol.agent.state.correction
    k_max = pol.cfg.risk.k_eta_max
    # a gate that has switched itself off (eq. 13) comes back at the next episode
    pol.agent.state = dataclasses.replace(pol.agent.state, k_eta=k_max + 1, switched_off=True)
    assert not pol.agent.corrector.active()
    pol.reset(None)
    assert pol.agent.state.k_eta == 0 and not pol.agent.state.switched_off and pol.agent.corrector.active()
    plain = CheckpointPolicy(path)
    assert not plain.name.endswith("+RC") and not plain.agent.state.correction


def test_the_shield_changes_actions_near_an_obstacle(tmp_path):
    """A wall 0.3 m ahead, filling every beam within 20 degrees of the heading, with the goal behind it:
    the shielded robot's action differs from the policy's alone on some of the first steps."""
    path = checkpoint(tmp_path)
    scan = np.full(180, 3.5, np.float32)
    scan[:10] = 0.3
    scan[-10:] = 0.3
    info = {"scan": scan, "goal_distance": 5.0, "goal_bearing": 0.0, "velocity": (1.5, 0.0)}
    shielded, plain = CheckpointPolicy(path, correct=True), CheckpointPolicy(path)
    shielded.reset(None)
    plain.reset(None)
    differ = 0
    for _ in range(5):
        a, b = shielded.act(None, info), plain.act(None, info)
        differ += int(not np.array_equal(a, b))
    assert differ >= 1 and shielded.agent.state.n_activations >= 1


def test_correct_needs_a_trained_model():
    with pytest.raises(ValueError, match="trained CRAR-family model"):
        make_policy("goal", correct=True)
    r = subprocess.run([sys.executable, "-m", "services.cli", "eval", "--policy", "orca", "--correct",
                        "--episodes", "1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "trained CRAR-family model" in r.stderr
