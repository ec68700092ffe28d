"""The acting core: one batched, pure step from (parameters, per-robot state, raw sensor data) to
(actions, new state, risk diagnostics). Actors, ``crar eval``, ``/act`` and ``/act/batch``, the
Python API and the one-robot wrapper ``CRARAgent`` all call it.

A step is two halves, because training needs s_{t+1} (with risk' filled) before it acts on it:

    obs, states = observe_batch(params, states, inputs)      # real risk (eq. 5-7), prediction,
                                                             # risk' (eq. 25) into s_t (eq. 26)
    results, states = decide_batch(params, states, obs)      # TD3 policy, then Algorithm 1
                                                             # (eq. 11-19) and eq. (28)'s risk term

Nothing is mutated: each call returns new ``RobotState`` objects. The networks run once over the
batch (``crar_common.agents.kernels``); everything else is per robot, in input order, so a robot
gets the same numbers whether it is stepped alone or in a batch of the same size.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from crar_common import jit
from crar_common.acting.observation import (
    N_FEATS,
    OMEGA,
    PHI,
    RHO,
    RISK,
    SensorInput,
    V,
    beam_bearings,
    build_observations,
    clip_scan,
    fill_past_sectors,
    robot_features,
)
from crar_common.acting.params import ActingParams
from crar_common.agents.policy import to_norm_action
from crar_common.risk.gate import GateResult, RiskCorrector, risk_penalty, state_risk
from crar_common.risk.real_risk import (
    compute_real_risk_norm,
    real_risk_norm_from_parts,
    real_risk_norms_from_parts,
    scan_constant,
)

N_FRAMES = 3  # the predictor's scan stack: t-2, t-1, t (Sec. IV-A)
_NO_TRUST = (False, False, False)


@dataclass(frozen=True, slots=True)
class RobotState:
    """Everything the core remembers about one robot between steps."""

    scans: tuple[np.ndarray, ...] = ()  # up to 3 clipped float32[n_beams] frames, oldest first
    v_prev: float = 0.0  # m/s executed at t-1 (eq. 16-17)
    omega_prev: float = 0.0  # rad/s executed at t-1
    risk_streak: int = 0  # consecutive steps with risk^{t+sigma} >= [k_risk] (eq. 28)
    k_eta: int = 0  # eq. (13)-(14)
    switched_off: bool = False  # eq. (13): k_eta passed [k_eta], pi = pi* for good
    n_activations: int = 0  # corrections so far
    episode_counted: bool = False  # k_eta_mode "episodes": an agreement of this episode counted
    correction: bool = True  # the Risk Correction module may fire for this robot

    def new_episode(self, rearm: bool = False) -> RobotState:
        """Empty stack, zero previous action and streak. The corrector's counters carry over
        (training: the gate learns across episodes); ``rearm`` zeroes k_eta (a deployed robot)."""
        s = replace(self, scans=(), v_prev=0.0, omega_prev=0.0, risk_streak=0, episode_counted=False)
        return replace(s, k_eta=0, switched_off=False) if rearm else s

    def with_stack(self, scans: tuple[np.ndarray, ...]) -> RobotState:
        """This state with the stack ``scans`` (clipped frames, oldest first); the rest kept."""
        return RobotState(scans=scans, v_prev=self.v_prev, omega_prev=self.omega_prev, risk_streak=self.risk_streak,
                          k_eta=self.k_eta, switched_off=self.switched_off, n_activations=self.n_activations,
                          episode_counted=self.episode_counted, correction=self.correction)

    def with_scans(self, scans: np.ndarray, params: ActingParams) -> RobotState:
        """Replace the stack with frames float[k, n_beams] metres (t-2, t-1 sent by a robot)."""
        return replace(self, scans=tuple(clip_scan(np.asarray(scans), params.cfg.env.robot)[-N_FRAMES:]))

    def corrector(self, params: ActingParams) -> RiskCorrector:
        """A RiskCorrector holding this state's counters (a copy: deciding on it changes nothing here)."""
        c = RiskCorrector(params.cfg.risk, enabled=self.correction)
        c.k_eta, c.switched_off, c.n_activations = self.k_eta, self.switched_off, self.n_activations
        c.episode_counted = self.episode_counted
        return c

    def corrector_state(self) -> dict:
        return {"k_eta": self.k_eta, "switched_off": self.switched_off, "n_activations": self.n_activations,
                "enabled": self.correction}


def initial_state(params: ActingParams, correction: bool | None = None) -> RobotState:
    """A robot before its first step; ``correction`` defaults to the variant's (Table III/IV)."""
    return RobotState(correction=bool(params.cfg.variant.correction if correction is None else correction))


@dataclass(frozen=True, slots=True)
class Observation:
    """s_t with the risk slot filled, and what the risk modules computed for it."""

    obs: np.ndarray  # float32[obs_dim], obs[RISK] = risk'
    scan: np.ndarray  # float32[n_beams] metres at t, clipped to [l_min, l_max]
    scans: np.ndarray  # float32[3, n_beams]: t-2, t-1, t
    feats: np.ndarray  # float32[6] the predictor's robot features
    risk_now: float  # normalised real risk at t (eq. 5-7, 25)
    predicted: np.ndarray  # float32[3] normalised predicted risk at t+1..t+3 (zeros without predictor)
    goal_bearing: float  # rad, + = counter-clockwise


@dataclass(frozen=True, slots=True)
class ActResult:
    action: np.ndarray  # float32[2] (v m/s, omega rad/s) to execute
    action_norm: np.ndarray  # float32[2] the executed action in the networks' [-1, 1] space (replay)
    policy_action: np.ndarray  # float32[2] what was proposed, exploration included (m/s, rad/s)
    corrected: bool
    gate: GateResult | None
    risk_penalty: float  # eq. (28) risk term for this step (0 when the variant has none)
    risk_sigma: int


def _trusted(params: ActingParams) -> tuple[bool, ...]:
    return params.trusted if params.use_predictor else _NO_TRUST


def observe_batch(params: ActingParams, states: Sequence[RobotState],
                  inputs: Sequence[SensorInput]) -> tuple[list[Observation], list[RobotState]]:
    """Build s_t for each robot from its raw data and push its scan onto its stack."""
    cfg, robot = params.cfg, params.cfg.env.robot
    n = len(inputs)
    raw = (np.stack([np.asarray(x.scan, np.float32) for x in inputs]) if n > 1
           else np.asarray(inputs[0].scan, np.float32)[None])
    if jit.ENABLED and raw.ndim == 2 and raw.shape[1] == robot.n_beams:  # one compiled pass, same values
        scans, obs, feats_arr, risks = _observe_compiled(params, raw, inputs)
        feats = list(feats_arr)
    else:
        scans = clip_scan(raw, robot)
        obs = build_observations(scans, [x.rho for x in inputs], [x.phi for x in inputs], [x.v for x in inputs],
                                 [x.omega for x in inputs], robot, params.rho_max)
        feats = [robot_features(obs[i], scans[i], robot.l_max) for i in range(n)]
        feats_arr = feats[0][None] if n == 1 else np.stack(feats)
        risks = [compute_real_risk_norm(scans[i], cfg.risk) for i in range(n)]  # eq. (5)-(7)
    stacked = np.empty((n, N_FRAMES, scans.shape[1]), np.float32)  # [robot, t-2..t, beam]
    for i, st in enumerate(states):
        frames = (*(st.scans if st.scans else (scans[i], scans[i])), scans[i])[-N_FRAMES:]
        for k, frame in enumerate(frames):  # the first frame of an episode fills t-2 and t-1
            stacked[i, k] = frame
    stacks = list(stacked)
    if robot.past_frames:  # the policy's own view of motion: the past frames' sectors
        fill_past_sectors(obs, stacked, robot)
    if params.use_predictor:
        predicted = params.predictor.batch(stacked, feats_arr)
    else:
        predicted = np.zeros((n, 3), np.float32)
    trusted = _trusted(params)
    out, new = [], []
    for i, (st, x) in enumerate(zip(states, inputs, strict=True)):
        risk_now = risks[i]
        obs[i, RISK] = state_risk(risk_now, predicted[i], trusted, cfg.variant.state_risk)  # eq. (25)
        out.append(Observation(obs[i], scans[i], stacks[i], feats[i], float(risk_now), predicted[i],
                               float(x.phi)))
        new.append(st.with_stack(tuple(stacks[i])))
    return out, new


_SLOTS: dict[int, np.ndarray] = {}


def _observe_compiled(params: ActingParams, raw: np.ndarray,
                      inputs: Sequence[SensorInput]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """clip_scan, build_observations, robot_features and the real risk of every robot in one
    compiled pass (``jit.observe``; the same values as the NumPy path, tests/test_jit.py)."""
    cfg, robot = params.cfg, params.cfg.env.robot
    n, n_l = raw.shape
    slots = _SLOTS.get(robot.obs_dim)
    if slots is None:
        slots = _SLOTS[robot.obs_dim] = np.array([robot.obs_dim + k for k in (RHO, PHI, V, OMEGA)], np.int64)
    scalars = np.array([(x.rho, x.phi, x.v, x.omega) for x in inputs], np.float64)
    scans = np.empty((n, n_l), np.float32)
    obs = np.empty((n, robot.obs_dim), np.float32)
    feats = np.empty((n, N_FEATS), np.float32)
    parts = np.empty((n, 3))
    rc = cfg.risk
    jit.observe(np.ascontiguousarray(raw), float(robot.l_min), float(robot.l_max), robot.n_alpha,
                robot.sector_pool == "min", scalars,
                float(params.rho_max), float(robot.v_max), float(robot.omega_max), slots, beam_bearings(n_l),
                float(rc.l_max), float(rc.hit_eps), scan_constant(n_l), float(rc.range_jump_abs),
                float(rc.breakpoint_rel), scans, obs, feats, parts)
    if n > 4:  # eq. (5)-(7); one NumPy pass pays from a few robots on
        risks = real_risk_norms_from_parts(parts, rc).tolist()
    else:
        risks = [real_risk_norm_from_parts(float(p[0]), int(p[1]), float(p[2]), rc) for p in parts]
    return scans, obs, feats, risks


def decide_batch(params: ActingParams, states: Sequence[RobotState], observations: Sequence[Observation], *,
                 explore_std: float = 0.0, rng: np.random.Generator | None = None,
                 a_n: Sequence[np.ndarray | None] | None = None,
                 correct: bool | Sequence[bool] = True) -> tuple[list[ActResult], list[RobotState]]:
    """The policy's action for each robot, then Algorithm 1 and the risk term of eq. (28).

    ``explore_std`` > 0 adds N(0, std^2) noise in normalised units from ``rng``, robot by robot
    in input order; ``a_n[i]`` replaces robot i's policy action (uniform warm-up exploration);
    ``correct`` False bypasses the correction (evaluation of the learned policy alone).
    """
    n = len(observations)
    given = list(a_n) if a_n is not None else [None] * n
    flags = [bool(correct)] * n if isinstance(correct, bool | np.bool_) else [bool(c) for c in correct]
    gated = [flags[i] and states[i].correction and not states[i].switched_off for i in range(n)]
    # the noise-free policy action of every robot that proposes with it or may be corrected
    # (eq. 14 compares a* with it; during warm-up, a_n given, the test is reported, not counted)
    run = [i for i in range(n) if given[i] is None or gated[i]]
    pol = params.policy(np.stack([observations[i].obs for i in run])) if run else None
    clean = {i: pol[k] for k, i in enumerate(run)}
    proposed: list[np.ndarray] = list(given)
    for i in range(n):
        if given[i] is not None:
            continue
        a = clean[i]
        if explore_std > 0.0:
            if rng is None:
                raise ValueError("exploration needs an explicit rng (np.random.Generator)")
            a = np.clip(a + rng.normal(0.0, explore_std, a.shape), -1.0, 1.0).astype(np.float32)
        proposed[i] = a
    decided = [_decide_one(params, states[i], observations[i], proposed[i], clean.get(i), flags[i],
                           count=given[i] is None) for i in range(n)]
    if not decided:
        return [], []
    r = params.cfg.env.robot
    # the executed actions in the networks' space, one elementwise pass for the batch (the same
    # float32 operations, so the same values, as one robot at a time)
    norm = to_norm_action(np.stack([d[0] for d in decided]), r.v_max, r.omega_max)
    out = [ActResult(action=action, action_norm=norm[i], policy_action=policy, corrected=corrected, gate=gate,
                     risk_penalty=penalty, risk_sigma=sigma)
           for i, (action, policy, corrected, gate, penalty, sigma, _) in enumerate(decided)]
    return out, [d[6] for d in decided]


def _decide_one(params: ActingParams, st: RobotState, o: Observation, a_n: np.ndarray,
                a_clean: np.ndarray | None, correct: bool, count: bool = True) -> tuple:
    """(action, policy action, corrected, gate, risk penalty, risk sigma, new state) of one robot."""
    cfg, r = params.cfg, params.cfg.env.robot
    v = float((a_n[0] + 1.0) * 0.5 * r.v_max)
    omega = float(a_n[1] * r.omega_max)
    trusted = _trusted(params)
    gate = None
    k_eta, switched_off, n_act, counted = st.k_eta, st.switched_off, st.n_activations, st.episode_counted
    # RiskCorrector.active() of this state's counters (eq. 13), without building one when idle
    if correct and st.correction and not switched_off and k_eta <= cfg.risk.k_eta_max:
        corrector = st.corrector(params)
        ref = a_n if a_clean is None else a_clean
        gate = corrector.decide(o.risk_now, o.predicted, trusted, o.scan, o.goal_bearing, v, omega,
                                st.v_prev, st.omega_prev, v_policy=float((ref[0] + 1.0) * 0.5 * r.v_max),
                                omega_policy=float(ref[1] * r.omega_max), count=count)
        k_eta, switched_off = corrector.k_eta, corrector.switched_off
        n_act, counted = corrector.n_activations, corrector.episode_counted
    corrected = gate is not None and gate.activated
    action = np.array([gate.v, gate.omega] if corrected else [v, omega], dtype=np.float32)
    penalty, sigma, streak = 0.0, 0, st.risk_streak
    if cfg.variant.risk_reward:  # eq. (28): consecutive steps with risk^{t+sigma} >= [k_risk]
        over = _risk_sigma(o, trusted, cfg.risk.k_risk)
        streak = streak + 1 if over is not None else 0
        sigma = over or 0
        penalty = risk_penalty(streak, sigma, cfg.env.reward.r_risk, cfg.env.reward.t_cons)
    new = RobotState(scans=st.scans, v_prev=float(action[0]), omega_prev=float(action[1]), risk_streak=streak,
                     k_eta=k_eta, switched_off=switched_off, n_activations=n_act, episode_counted=counted,
                     correction=st.correction)  # not dataclasses.replace: a quarter of the time
    return action, np.array([v, omega], dtype=np.float32), corrected, gate, penalty, sigma, new


def _risk_sigma(o: Observation, trusted: Sequence[bool], k: float) -> int | None:
    """The horizon whose risk is at or over [k_risk]: the farthest trusted prediction, else 0 for
    the real risk now, else None (the same order as Algorithm 1)."""
    for s in (2, 1, 0):
        if trusted[s] and o.predicted[s] >= k:
            return s + 1
    return 0 if o.risk_now >= k else None


def act_batch(params: ActingParams, states: Sequence[RobotState], inputs: Sequence[SensorInput], **kw):
    """observe_batch then decide_batch: (observations, results, new states)."""
    obs, states = observe_batch(params, states, inputs)
    res, states = decide_batch(params, states, obs, **kw)
    return obs, res, states
