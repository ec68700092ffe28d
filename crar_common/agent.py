"""The one acting function: policy, then risk prediction, then the gated correction.

Used by local training and the actor service with exploration, by evaluation and ``/act``
without. Per step:

    filled = agent.observe(obs, scan)       # real risk (eq. 5-7), predicted risk, risk' (eq. 25)
    result = agent.act(filled, explore_std, rng)   # TD3 policy, then Algorithm 1 / eq. (11)-(19)

``observe`` keeps the 3-scan stack (t-2, t-1, t) the predictor reads; ``act`` returns the action
to execute (the corrected one when the correction fired) and the risk-reward bookkeeping of
eq. (28).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from crar_common.agents.policy import InferencePolicy, to_norm_action
from crar_common.env.nav_env import RISK_INDEX, robot_features
from crar_common.env.reward import risk_term
from crar_common.risk import RiskCorrector, compute_real_risk_norm, state_risk
from crar_common.risk.gate import GateResult
from crar_common.run_config import CRARConfig


@dataclass
class Observation:
    """An observation with the risk slot filled, and what the risk modules computed for it."""

    obs: np.ndarray  # float32[35], obs[34] = risk'
    scan: np.ndarray  # float32[180] metres at t
    scans: np.ndarray  # float32[3, 180]: t-2, t-1, t
    feats: np.ndarray  # float32[6] robot features
    risk_now: float  # normalised real risk at t
    predicted: np.ndarray  # float32[3] normalised predicted risk at t+1..t+3 (zeros without predictor)
    goal_bearing: float  # rad


@dataclass
class ActResult:
    action: np.ndarray  # float32[2] (v m/s, omega rad/s) to execute
    action_norm: np.ndarray  # float32[2] the executed action in the networks' [-1, 1] space (replay)
    policy_action: np.ndarray  # float32[2] what the policy proposed (m/s, rad/s)
    corrected: bool
    gate: GateResult | None
    risk_penalty: float  # eq. (28) risk term for this step (0 when inactive)
    risk_sigma: int


class CRARAgent:
    def __init__(self, cfg: CRARConfig, policy: InferencePolicy, corrector: RiskCorrector | None = None):
        self.cfg = cfg
        self.policy = policy
        v = cfg.variant
        self.use_predictor = v.predictor and policy.predictor is not None
        self.corrector = corrector or RiskCorrector(cfg.risk, enabled=v.correction)
        self.trusted = np.zeros(3, dtype=bool)  # set from the learner's curriculum (Algorithm 1's eps test)
        self.reset()

    def reset(self) -> None:
        """Start of an episode: empty scan stack, zero previous action, zero risk streak."""
        self._scans: deque[np.ndarray] = deque(maxlen=3)
        self.v_prev = 0.0
        self.omega_prev = 0.0
        self.risk_streak = 0

    def set_trusted(self, trusted) -> None:
        self.trusted = np.asarray(trusted, dtype=bool).reshape(3)

    # ------------------------------------------------------------------ sensing
    def observe(self, obs: np.ndarray, scan: np.ndarray, goal_bearing: float | None = None) -> Observation:
        """Fill obs[34] with risk' (eq. 25) from the real risk (eq. 5-7) and the prediction."""
        cfg = self.cfg
        scan = np.asarray(scan, dtype=np.float32)
        if not self._scans:  # first frame of an episode: repeat it to fill t-2, t-1
            self._scans.extend([scan, scan])
        self._scans.append(scan)
        scans = np.stack(self._scans)
        obs = np.array(obs, dtype=np.float32, copy=True)
        feats = robot_features(obs, scan, cfg.env.robot.l_max)
        risk_now = compute_real_risk_norm(scan, cfg.risk)
        predicted = (np.asarray(self.policy.predict_risk(scans, feats), dtype=np.float32)
                     if self.use_predictor else np.zeros(3, dtype=np.float32))
        trusted = self.trusted if self.use_predictor else np.zeros(3, dtype=bool)
        obs[RISK_INDEX] = state_risk(risk_now, predicted, trusted, cfg.variant.state_risk)
        phi = float(obs[31]) * np.pi if goal_bearing is None else goal_bearing
        return Observation(obs, scan, scans, feats, risk_now, predicted, phi)

    # ------------------------------------------------------------------ acting
    def act(self, o: Observation, explore_std: float = 0.0, rng: np.random.Generator | None = None,
            correct: bool = True, a_n: np.ndarray | None = None) -> ActResult:
        """Policy action, then Algorithm 1. ``correct=False`` bypasses the correction (evaluation);
        ``a_n`` replaces the policy's normalised action (uniform warm-up exploration)."""
        cfg = self.cfg
        if a_n is None:
            a_n = self.policy.act_norm(o.obs, explore_std, rng)
        r = cfg.env.robot
        v = float((a_n[0] + 1.0) * 0.5 * r.v_max)
        omega = float(a_n[1] * r.omega_max)
        trusted = self.trusted if self.use_predictor else np.zeros(3, dtype=bool)
        gate = None
        if correct and self.corrector.active():
            gate = self.corrector.decide(o.risk_now, o.predicted, trusted, o.scan, o.goal_bearing, v, omega,
                                         self.v_prev, self.omega_prev)
        corrected = gate is not None and gate.activated
        action = np.array([gate.v, gate.omega] if corrected else [v, omega], dtype=np.float32)
        # eq. (28) risk reward: consecutive steps with risk^{t+sigma} >= [k_risk]
        penalty, sigma = 0.0, 0
        if cfg.variant.risk_reward:
            sigma = self._risk_sigma(o, trusted)
            self.risk_streak = self.risk_streak + 1 if sigma is not None else 0
            sigma = sigma or 0
            penalty = risk_term(self.risk_streak, sigma, cfg.env.reward)
        self.v_prev, self.omega_prev = float(action[0]), float(action[1])
        return ActResult(action=action, action_norm=to_norm_action(action, r.v_max, r.omega_max),
                         policy_action=np.array([v, omega], dtype=np.float32), corrected=corrected, gate=gate,
                         risk_penalty=penalty, risk_sigma=sigma)

    def _risk_sigma(self, o: Observation, trusted: np.ndarray) -> int | None:
        """The horizon whose risk is at or over [k_risk]: the farthest trusted prediction, else 0 for
        the real risk now, else None (the same order as Algorithm 1)."""
        k = self.cfg.risk.k_risk
        for s in (2, 1, 0):
            if trusted[s] and o.predicted[s] >= k:
                return s + 1
        return 0 if o.risk_now >= k else None

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"corrector": self.corrector.state_dict(), "trusted": [bool(x) for x in self.trusted]}

    def load_state_dict(self, state: dict) -> None:
        self.corrector.load_state_dict(state["corrector"])
        self.set_trusted(state["trusted"])
