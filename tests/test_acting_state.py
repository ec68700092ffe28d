"""The acting core's per-robot state is carried whole from step to step: the fast constructors
that replaced ``dataclasses.replace`` on the hot path keep every field they do not set."""

from __future__ import annotations

import dataclasses

import numpy as np

from crar_common.acting.core import RobotState, decide_batch, initial_state, observe_batch
from crar_common.acting.observation import SensorInput
from crar_common.acting.params import ActingParams
from crar_common.agents.policy import InferencePolicy
from crar_common.run_config import make_config


def _odd_state() -> RobotState:
    """A state whose every field differs from its default."""
    return RobotState(scans=(np.full(180, 1.0, np.float32),) * 3, v_prev=0.5, omega_prev=-0.25, risk_streak=2,
                      k_eta=3, switched_off=True, n_activations=7, episode_counted=True, correction=False)


def test_with_stack_keeps_every_other_field():
    st = _odd_state()
    frames = (np.zeros(180, np.float32),) * 3
    new = st.with_stack(frames)
    assert new.scans is frames
    for f in dataclasses.fields(RobotState):  # a field added later is checked too
        if f.name != "scans":
            assert getattr(new, f.name) == getattr(st, f.name), f.name


def test_an_idle_corrector_leaves_the_counters_and_sets_the_previous_action():
    cfg = make_config("crar")
    params = ActingParams.from_policy(cfg, InferencePolicy(cfg.td3, cfg.predictor, cfg.env.robot), rho_max=10.0)
    st = _odd_state()  # correction off and switched off: the gate never runs
    obs, states = observe_batch(params, [st], [SensorInput(np.full(180, 0.3, np.float32), 5.0, 0.0, 0.0, 0.0)])
    res, states = decide_batch(params, states, obs, correct=True)
    new = states[0]
    assert not res[0].corrected and res[0].gate is None
    for name in ("k_eta", "switched_off", "n_activations", "episode_counted", "correction"):
        assert getattr(new, name) == getattr(st, name), name
    assert (new.v_prev, new.omega_prev) == (float(res[0].action[0]), float(res[0].action[1]))
    # the executed action in the networks' space: v in [0, 2] m/s -> [-1, 1], omega / 2 rad/s
    v, om = res[0].action
    np.testing.assert_allclose(res[0].action_norm, [v - 1.0, om / 2.0], atol=1e-6)
    fresh = initial_state(params)
    assert fresh.correction and fresh.k_eta == 0
