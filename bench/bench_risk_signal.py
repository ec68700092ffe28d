"""What risk' and the correction see, on constructed scenes, with the paper's constants (not a
timed test).

    python bench/bench_risk_signal.py [--out PATH] [--test1 20] [--parts geometry,skill,gate]
                                      [--set l_leng_mode=reach l_reach=2.8 omega_per=second ...]

1. Real risk' (eq. 5-7, 25) and the shipped model's predicted risk' at t+1..t+3 (`models/paper/crar`,
   through the acting core's ``observe_batch``, the path acting takes) for one pedestrian, or a
   box, in an empty hall, against distance, bearing and closing speed. The scene is static and the
   robot is placed: "approaching at c" means the three stacked frames t-2, t-1, t are c * dt apart
   along the line of sight, and the robot reports v = 0 (the pedestrian moves) or v = c (the robot
   moves). "then" is the real risk' the same relative motion gives at t+1..t+3 (empty past contact).
   And a row of 1-8 standing pedestrians ahead (a crowded zone).
2. The predictor's skill per horizon against persistence (risk' at t+sigma := risk' at t) and a
   linear trend, over NavEnv episodes of five constructed scenes (a box ahead, a crossing, a
   head-on and an overtaking pedestrian, a corridor), driven by the goal seeker (blind) and by the
   shipped policy (correction off), and optionally episodes of test env 1 with the goal seeker.
   skill = 1 - MSE_pred / MSE_persistence against the realised real risk' at t+sigma.
3. Where Algorithm 1's gate first fires and what a* is there: the robot proposes (v, 0) straight at
   a head-on pedestrian or a box, the correction on (eq. 8-19), over start offsets and speeds; and
   at a pedestrian crossing its path, or walking past it on a parallel line 1 m to the side (no
   collision course: a firing there is a false alarm).

``--set key=value`` replaces RiskConfig fields of the shipped model's config (its predictor
still is the one trained with the paper's risk'); ``--parts`` runs only some of 1-3.

Markdown tables on stdout; ``--out PATH`` writes them as JSON too.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.acting import ActingParams, SensorInput, initial_state, observe_batch  # noqa: E402
from crar_common.acting.observation import clip_scan  # noqa: E402
from crar_common.agent import CRARAgent  # noqa: E402
from crar_common.agents.policy import to_norm_action  # noqa: E402
from crar_common.baselines import GoalSeekPolicy  # noqa: E402
from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.env.world import World  # noqa: E402
from crar_common.risk import RiskConfig, compute_real_risk_norm  # noqa: E402
from crar_common.run_config import with_fields  # noqa: E402
from crar_common.scenes import EpisodeSpec, Scene, episode_seed, load_scene, scene_from_dict  # noqa: E402

HALL = (40.0, 40.0)  # m, no walls: nothing but what a scene puts there is ever in range
CENTRE = (20.0, 20.0)
PED_RADIUS = 0.3  # m, the shipped scenes' pedestrians
BOX_DEPTH, BOX_WIDTH = 0.4, 1.0  # m, the probe box (x, y)
GOAL_AHEAD = 10.0  # m: rho, phi = 10 m, 0 in the predictor's features when the robot is placed
DISTANCES = (3.5, 3.0, 2.5, 2.0, 1.5, 1.2, 1.0, 0.9, 0.8, 0.7, 0.6, 0.5)  # m, pedestrian centre
BOX_DISTANCES = (3.4, 3.0, 2.0, 1.5, 1.0, 0.8, 0.6, 0.5, 0.4, 0.3)  # m, robot centre to box face
BEARINGS = (0, 45, -45, 90, -90, 180)  # deg, + = counter-clockwise
SPEEDS = (0.0, 0.5, 1.0, 2.0, 2.8)  # m/s closing
CROWD_SIZES = (1, 3, 5, 8)  # standing pedestrians in a row across the heading, 0.8 m apart
CROWD_GAPS = (1.0, 1.5, 2.5)  # m ahead (centres)
NEAR = 1.0  # m: the "near" rows of the skill table, min range at t under this


# ----------------------------------------------------------------------------------- model, scenes
def paper_model() -> ActingParams:
    """The shipped ``models/paper/crar``'s acting parameters; its risk constants are RiskConfig's
    defaults (the paper profile), checked here."""
    from crar_common.models import load_model

    params = load_model("paper/crar").params
    if params.cfg.risk != RiskConfig():
        raise RuntimeError("models/paper/crar's RiskConfig is not the paper's")
    return params


def with_risk(params: ActingParams, pairs: list[str]) -> ActingParams:
    """``params`` with RiskConfig fields replaced from "key=value" strings (typed as the field)."""
    if not pairs:
        return params
    return replace(params, cfg=replace(params.cfg, risk=with_fields(params.cfg.risk, pairs, "risk")))


def make_scene(obstacles=(), pedestrians=(), name: str = "bench", time_limit_s: float = 15.0) -> Scene:
    """A hand-made scene in an empty 40 x 40 m hall (as tests/conftest.py builds them)."""
    sx, sy = HALL
    return scene_from_dict({
        "name": name, "size": [sx, sy], "time_limit_s": time_limit_s, "obstacles": list(obstacles),
        "pedestrians": [{"route": [list(p) for p in route], "radius": PED_RADIUS} for route in pedestrians],
        "speed_range": [0.0, 2.0 * math.sqrt(2.0)], "start_region": {"x": [1, sx - 1], "y": [1, sy - 1]},
        "goal_region": {"x": [1, sx - 1], "y": [1, sy - 1]}, "min_start_goal": 1.0, "spawn_clearance": 0.1,
    })


def box(center, size, name: str = "box") -> dict:
    return {"kind": "box", "name": name, "center": list(center), "size": list(size)}


def episode(start, goal, ped_speeds=(), ped_phases=None) -> EpisodeSpec:
    speeds = tuple(float(s) for s in ped_speeds)
    return EpisodeSpec(start=tuple(start), goal=tuple(goal), ped_speeds=speeds,
                       ped_phases=tuple(ped_phases) if ped_phases is not None else (0.0,) * len(speeds),
                       mover_start_s=(), mover_speeds=())


# ------------------------------------------------------------------ 1. risk' against the geometry
class Probe:
    """One pedestrian (a 0.3 m cylinder) or one box at the hall's centre; scans from placed robots.

    ``gap``: pedestrian, the centre-to-centre distance (contact at 0.5 m); box, robot centre to
    the near face along the heading (bearing 0 only; contact at 0.2 m)."""

    def __init__(self, params: ActingParams, kind: str = "pedestrian"):
        self.params, self.kind = params, kind
        self.robot = params.cfg.env.robot
        if kind == "pedestrian":
            scene, spec = make_scene(pedestrians=[[CENTRE]]), episode((1, 1, 0), (2, 2), (0.0,))
            self.contact = PED_RADIUS + self.robot.radius
        elif kind == "box":
            scene, spec = make_scene([box(CENTRE, (BOX_DEPTH, BOX_WIDTH))]), episode((1, 1, 0), (2, 2))
            self.contact = self.robot.radius
        else:
            raise ValueError(kind)
        self.world = World(scene, self.robot)
        self.world.reset(spec)

    def scan(self, gap: float, bearing_deg: float = 0.0) -> np.ndarray:
        """float32[n_beams] metres, robot heading +x, the object at ``gap`` on ``bearing_deg``."""
        b = math.radians(bearing_deg)
        if self.kind == "box":
            if bearing_deg != 0:
                raise ValueError("the box probe is ahead only")
            return self.world.scan(CENTRE[0] - BOX_DEPTH / 2 - gap, CENTRE[1], 0.0)
        return self.world.scan(CENTRE[0] - gap * math.cos(b), CENTRE[1] - gap * math.sin(b), 0.0)

    def close(self) -> None:
        self.world.close()


def observe_frames(params: ActingParams, frames, v: float, omega: float = 0.0, rho: float = GOAL_AHEAD,
                   phi: float = 0.0):
    """The acting core's Observation of the last frame, the earlier ones as its t-2, t-1."""
    st = initial_state(params, correction=False).with_scans(np.stack(frames[:-1]), params)
    (o,), _ = observe_batch(params, [st], [SensorInput(frames[-1], rho, phi, v, omega)])
    return o


def real_risk(scan: np.ndarray, params: ActingParams) -> float:
    """Normalised real risk' of one raw scan (eq. 5-7, 25)."""
    return compute_real_risk_norm(clip_scan(scan, params.cfg.env.robot), params.cfg.risk)


def probe_risk(probe: Probe, gap: float, bearing: float = 0.0, closing: float = 0.0,
               robot_moves: bool = False) -> dict:
    """real and predicted risk' with the object at ``gap`` approaching at ``closing`` m/s along
    the line of sight; ``robot_moves``: the robot reports v = closing (else v = 0)."""
    params = probe.params
    dt = probe.robot.dt
    frames = [probe.scan(gap + closing * k * dt, bearing) for k in (2, 1, 0)]
    o = observe_frames(params, frames, v=closing if robot_moves else 0.0)
    then = []
    for k in (1, 2, 3):
        g = gap - closing * k * dt
        then.append(real_risk(probe.scan(g, bearing), params) if g >= probe.contact else None)
    return {"gap": gap, "bearing": bearing, "closing": closing, "robot_moves": robot_moves,
            "min_range": float(o.scan.min()), "real": o.risk_now, "pred": [float(x) for x in o.predicted],
            "then": then}


def crowd_risk(params: ActingParams, n: int, gap: float, spacing: float = 0.8) -> dict:
    """A row of ``n`` standing pedestrians across the heading, centres ``gap`` ahead and
    ``spacing`` apart (a crowded zone ahead, none of it under l_crit): real and predicted risk'."""
    peds = [[(CENTRE[0] + gap, CENTRE[1] + (k - (n - 1) / 2) * spacing)] for k in range(n)]
    world = World(make_scene(pedestrians=peds), params.cfg.env.robot)
    try:
        world.reset(episode((1, 1, 0), (2, 2), (0.0,) * n))
        scan = world.scan(*CENTRE, 0.0)
    finally:
        world.close()
    o = observe_frames(params, [scan, scan, scan], v=0.0)
    return {"n": n, "gap": gap, "min_range": float(o.scan.min()), "real": o.risk_now,
            "pred": [float(x) for x in o.predicted]}


def risk_geometry(params: ActingParams) -> dict:
    """Every probe of part 1, as lists of probe_risk rows."""
    ped = Probe(params, "pedestrian")
    bx = Probe(params, "box")
    try:
        out = {
            "speed": [probe_risk(ped, d, 0.0, c) for d in DISTANCES for c in SPEEDS],
            "bearing": [probe_risk(ped, d, b, 2.0) for d in DISTANCES for b in BEARINGS],
            "robot_moves": [probe_risk(ped, d, 0.0, c, robot_moves=True) for d in DISTANCES for c in SPEEDS],
            "box": [probe_risk(bx, d, 0.0, c, robot_moves=m) for d in BOX_DISTANCES for c, m in
                    ((0.0, False), (2.0, False), (2.0, True))],
            "crowd": [crowd_risk(params, n, g) for g in CROWD_GAPS for n in CROWD_SIZES],
        }
    finally:
        ped.close()
        bx.close()
    return out


# ------------------------------------------------------------- 2. skill against persistence
def constructed_episodes() -> list[tuple[str, Scene, EpisodeSpec]]:
    """(family, scene, episode) of the five constructed families, six variants each. The robot
    starts at (5, 20) heading +x; the goal lies ahead."""
    y0 = CENTRE[1]
    out = []
    for d, lat in ((3.0, 0.0), (4.0, 0.0), (5.0, 0.0), (3.0, 0.3), (4.0, -0.3), (5.0, 0.45)):  # a box ahead
        out.append(("box ahead", make_scene([box((5 + d + 0.2, y0 + lat), (0.4, 1.0))]),
                    episode((5, y0, 0), (5 + d + 3, y0))))
    for s, late in ((1.0, -0.5), (1.0, 0.0), (1.0, 0.5), (2.0, -0.5), (2.0, 0.0), (2.0, 0.5)):  # crossing
        # the pedestrian walks +y across x = 9; it reaches the robot's line about when a 2 m/s robot does
        route = [(9.0, y0 - 6.0), (9.0, y0 + 6.0)]
        out.append(("crossing", make_scene(pedestrians=[route]),
                    episode((5, y0, 0), (15, y0), (s,), (max(0.0, 6.0 - 2.0 * s + late * s),))))
    for s, lat in ((1.0, 0.0), (2.0, 0.0), (2.8, 0.0), (1.0, 0.4), (2.0, 0.4), (2.8, -0.4)):  # head-on
        route = [(12.0, y0 + lat), (0.0, y0 + lat)]
        out.append(("head-on", make_scene(pedestrians=[route]), episode((5, y0, 0), (15, y0), (s,))))
    for s, lat in ((2.8, 0.6), (2.8, -0.6), (2.8, 0.8), (2.4, 0.6), (2.4, -0.7), (2.8, 0.0)):  # overtaking
        route = [(1.0, y0 + lat), (39.0, y0 + lat)]
        out.append(("overtaking", make_scene(pedestrians=[route]), episode((5, y0, 0), (25, y0), (s,))))
    for w, off in ((1.2, 0.0), (1.2, 0.15), (1.6, 0.0), (1.6, 0.3), (2.0, 0.0), (2.0, -0.4)):  # corridor
        walls = [box((12.0, y0 + s * (w / 2 + 0.1)), (20.0, 0.2), f"wall{k}") for k, s in enumerate((1, -1))]
        out.append(("corridor", make_scene(walls), episode((3.5, y0 + off, 0), (20, y0))))
    return out


@dataclass
class Trace:
    """What the acting core saw along one episode: per step t (the terminal state included)."""

    family: str
    driver: str
    risk: list[float]  # real risk' at t
    pred: list[list[float]]  # predicted risk' at t+1..t+3, made at t
    min_range: list[float]  # m
    event: str | None


def run_episode(params: ActingParams, scene: Scene | str, spec: EpisodeSpec | None, driver: str,
                family: str, seed: int | None = None, time_limit_s: float | None = None) -> Trace:
    """One NavEnv episode; ``driver`` "goal" (GoalSeekPolicy) or "crar" (the shipped policy with
    the correction off). The acting core observes every state, whoever drives."""
    cfg = params.cfg.env
    if time_limit_s is not None:
        cfg = replace(cfg, episode=replace(cfg.episode, time_limit_s=time_limit_s))
    env = NavEnv(scene, config=cfg)
    try:
        obs, info = env.reset(seed=seed, options={"episode": spec} if spec is not None else None)
        agent = CRARAgent(params, correction=False)
        goal = GoalSeekPolicy()
        goal.reset(env)
        tr = Trace(family, driver, [], [], [], None)
        while True:
            o = agent.observe(SensorInput.from_info(info))
            tr.risk.append(o.risk_now)
            tr.pred.append([float(x) for x in o.predicted])
            tr.min_range.append(float(o.scan.min()))
            if info["event"] is not None:
                tr.event = info["event"]
                return tr
            a = goal.act(obs, info) if driver == "goal" else agent.act(o, correct=False).action
            obs, _, _, _, info = env.step(a)
    finally:
        env.close()


def horizon_errors(traces, horizons=(0, 1, 2, 3), near: float | None = None) -> list[dict]:
    """Per horizon sigma: n, MSE of the predictor, of persistence (risk'_t) and of a linear
    trend (risk'_t + sigma (risk'_t - risk'_{t-1}), clipped to [0, 1]) against the realised
    risk'_{t+sigma}, and skill = 1 - MSE_pred / MSE_persistence. Horizon 0 compares risk'_t with
    itself (every MSE 0, skill undefined). bias_pred: mean(pred - realised). ``near``: only steps
    whose min range at t is under it."""
    rows = []
    for h in horizons:
        e_pred, e_pers, e_trend, bias = [], [], [], []
        for tr in traces:
            r = np.asarray(tr.risk, np.float64)
            p = np.asarray(tr.pred, np.float64).reshape(-1, 3)
            m = np.asarray(tr.min_range, np.float64)
            t = np.arange(len(r) - h)
            if near is not None:
                t = t[m[t] < near]
            if t.size == 0:
                continue
            target = r[t + h]
            pred = r[t] if h == 0 else p[t, h - 1]
            trend = np.clip(r[t] + h * (r[t] - r[np.maximum(t - 1, 0)]), 0.0, 1.0)
            e_pred.append((pred - target) ** 2)
            e_pers.append((r[t] - target) ** 2)
            e_trend.append((trend - target) ** 2)
            bias.append(pred - target)
        n = int(sum(x.size for x in e_pred))
        mp = float(np.concatenate(e_pred).mean()) if n else float("nan")
        ms = float(np.concatenate(e_pers).mean()) if n else float("nan")
        mt = float(np.concatenate(e_trend).mean()) if n else float("nan")
        skill = 1.0 - mp / ms if n and ms > 0 else None
        rows.append({"sigma": h, "n": n, "mse_pred": mp, "mse_persist": ms, "mse_trend": mt, "skill": skill,
                     "bias_pred": float(np.concatenate(bias).mean()) if n else float("nan")})
    return rows


def skill_runs(params: ActingParams, test1: int = 20) -> list[Trace]:
    traces = [run_episode(params, scene, spec, driver, fam)
              for fam, scene, spec in constructed_episodes() for driver in ("goal", "crar")]
    if test1:
        scene = load_scene("test1")
        traces += [run_episode(params, scene, None, "goal", "test1", seed=episode_seed(0, i), time_limit_s=30.0)
                   for i in range(test1)]
    return traces


# ----------------------------------------------------------------- 3. where the gate fires
def gate_cases() -> list[tuple[str, float, Scene, EpisodeSpec]]:
    """(case, commanded v, scene, episode): the robot at (5, 20) heading +x, the goal 25 m ahead;
    a pedestrian walking -x at 1 / 2 / 2.8 m/s, its centre 4.0-4.32 m ahead, or a box, its face 4.0-4.08 m
    ahead; 0 or 0.15 m off the line; or a 1.2 / 1.6 m corridor, the robot 0-0.25 m off its centre."""
    y0 = CENTRE[1]
    out = []
    for s in (1.0, 2.0, 2.8):  # offsets within one step's closing (0.3-0.48 m): different phases
        for off in (0.0, 0.08, 0.16, 0.24, 0.32):
            for lat in (0.0, 0.15):
                route = [(5.0 + 4.0 + off, y0 + lat), (0.0, y0 + lat)]
                out.append((f"head-on pedestrian {s:g} m/s", 2.0, make_scene(pedestrians=[route]),
                            episode((5, y0, 0), (30, y0), (s,))))
    for v in (1.0, 2.0):  # offsets within one step (0.1 / 0.2 m)
        for off in (0.0, 0.02, 0.04, 0.06, 0.08):
            for lat in (0.0, 0.15):
                out.append((f"box, robot {v:g} m/s", v, make_scene([box((5 + 4.0 + off + 0.2, y0 + lat), (0.4, 1.0))]),
                            episode((5, y0, 0), (30, y0))))
    for w in (1.2, 1.6):  # nothing ahead: a corridor, the robot off its centre line
        walls = [box((16.0, y0 + s * (w / 2 + 0.1)), (30.0, 0.2), f"wall{k}") for k, s in enumerate((1, -1))]
        for off in (0.0, 0.1, 0.15, 0.2, 0.25):
            out.append((f"corridor {w:g} m, robot 2 m/s", 2.0, make_scene(walls), episode((3.0, y0 + off, 0), (30, y0))))
    for s in (1.0, 2.0):  # a pedestrian walking +y across x = 9.5, at the robot's line when the robot's
        for late in (-0.3, -0.15, 0.0, 0.15, 0.3):  # centre (2 m/s from x = 5) is, give or take `late` s
            route = [(9.5, y0 - 6.0), (9.5, y0 + 6.0)]
            phase = max(0.0, 6.0 - 2.25 * s + late * s)
            out.append((f"crossing pedestrian {s:g} m/s", 2.0, make_scene(pedestrians=[route]),
                        episode((5, y0, 0), (30, y0), (s,), (phase,))))
    for s in (1.0, 2.0):  # walking head-on on a parallel line 1.0 / 1.2 m to the side: no collision course
        for lat in (1.0, -1.0, 1.2, -1.2):
            route = [(5.0 + 5.0, y0 + lat), (0.0, y0 + lat)]
            out.append((f"passing pedestrian {s:g} m/s, 1-1.2 m aside", 2.0, make_scene(pedestrians=[route]),
                        episode((5, y0, 0), (30, y0), (s,))))
    return out


def first_firing(params: ActingParams, scene: Scene, spec: EpisodeSpec, v_cmd: float = 2.0,
                 after_steps: int = 30, max_steps: int = 80) -> dict:
    """Propose (v_cmd, 0) every step with the correction on (the acting core, correct=True; the
    proposal passed as a_n, so k_eta is not counted and the gate stays armed). Returns the first
    firing (min range, the body's clearance, risk', prediction, sigma, a*) and how the episode went
    in the ``after_steps`` steps after it (corrections, the end, metres moved from where it fired)."""
    r = params.cfg.env.robot
    env = NavEnv(scene, config=params.cfg.env)
    try:
        _, info = env.reset(options={"episode": spec})
        agent = CRARAgent(params, correction=True)
        a_n = to_norm_action(np.array([v_cmd, 0.0]), r.v_max, r.omega_max)
        first, fired, min_clear, event = None, 0, math.inf, None
        for step in range(max_steps):
            o = agent.observe(SensorInput.from_info(info))
            res = agent.act(o, correct=True, a_n=a_n)
            if res.corrected:
                fired += 1
                if first is None:
                    first = {"step": step, "min_range": float(o.scan.min()),
                             "clearance": float(info["clearance"]), "real": o.risk_now,
                             "pred": [float(x) for x in o.predicted], "sigma": res.gate.sigma,
                             "v_star": float(res.gate.v_star), "omega_star": float(res.gate.omega_star),
                             "v_prev": float(info["velocity"][0]), "pose": info["pose"]}
            _, _, term, trunc, info = env.step(res.action)
            if first is not None:
                min_clear = min(min_clear, float(info["clearance"]))
            if term or trunc:
                event = info["event"]
                break
            if first is not None and step - first["step"] >= after_steps:
                break
        moved = None if first is None else math.dist(first["pose"][:2], info["pose"][:2])
        return {"first": first, "corrections": fired, "event": event,
                "min_clearance_after": None if first is None else min_clear, "moved_after": moved,
                "steps_after": None if first is None else step - first["step"]}
    finally:
        env.close()


def gate_runs(params: ActingParams) -> list[dict]:
    return [{"case": case, **first_firing(params, scene, spec, v)} for case, v, scene, spec in gate_cases()]


def gate_summary(runs: list[dict]) -> list[dict]:
    """Per case: runs, runs that fired, medians of min range / clearance at the first firing,
    counts of sigma and of a* there, and how many runs collided anyway."""
    out = []
    for case in dict.fromkeys(r["case"] for r in runs):
        rs = [r for r in runs if r["case"] == case]
        f = [r["first"] for r in rs if r["first"] is not None]

        def med(key, f=f):
            return statistics.median(x[key] for x in f) if f else None

        out.append({"case": case, "runs": len(rs), "fired": len(f), "min_range": med("min_range"),
                    "min_range_lo": min((x["min_range"] for x in f), default=None),
                    "min_range_hi": max((x["min_range"] for x in f), default=None),
                    "clearance": med("clearance"), "real": med("real"),
                    "pred3": statistics.median(x["pred"][2] for x in f) if f else None,
                    "sigma": dict(Counter(str(x["sigma"]) for x in f)),
                    "v_star": med("v_star"),
                    "omega_star": dict(Counter(f"{round(x['omega_star'], 2) + 0.0:+.2f}" for x in f)),
                    "collided": sum(r["event"] == "collision" for r in rs),
                    "collided_unfired": sum(r["event"] == "collision" and r["first"] is None for r in rs),
                    "moved_after": statistics.median(r["moved_after"] for r in rs if r["first"] is not None) if f else None,
                    "steps_after": statistics.median(r["steps_after"] for r in rs if r["first"] is not None) if f else None})
    return out


# ------------------------------------------------------------------------------------ output
def md(headers, rows) -> str:
    def cell(x):
        if x is None:
            return ""
        if isinstance(x, float):
            return f"{x:.3f}"
        return str(x)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def pick(rows, **kw):
    return next(r for r in rows if all(r[k] == v for k, v in kw.items()))


def tables(geo: dict | None, skill: dict | None, gate: list[dict] | None) -> list[tuple[str, str]]:
    out = []
    if geo is not None:
        out += _geometry_tables(geo)
    if skill is not None:
        out += _skill_tables(skill)
    if gate is not None:
        out += _gate_tables(gate)
    return out


def _geometry_tables(geo: dict) -> list[tuple[str, str]]:
    out = []
    sp = geo["speed"]
    out.append(("One pedestrian ahead approaching at 2 m/s (robot still): real risk' and the predictor",
                md(["centre gap m", "min range m", "real", "pred t+1", "pred t+2", "pred t+3",
                    "then t+1", "then t+2", "then t+3"],
                   [[d, r["min_range"], r["real"], *r["pred"], *r["then"]]
                    for d in DISTANCES for r in [pick(sp, gap=d, closing=2.0)]])))
    out.append(("Predicted risk' t+3 against closing speed, pedestrian ahead, robot still (real: the same for every speed)",
                md(["centre gap m", "real", *[f"{c:g} m/s" for c in SPEEDS], "then t+3 at 2.8"],
                   [[d, pick(sp, gap=d, closing=0.0)["real"], *[pick(sp, gap=d, closing=c)["pred"][2] for c in SPEEDS],
                     pick(sp, gap=d, closing=2.8)["then"][2]] for d in DISTANCES])))
    rm = geo["robot_moves"]
    out.append(("The same frames with the robot reporting v = closing speed (its own motion): predicted risk' t+3",
                md(["centre gap m", *[f"{c:g} m/s" for c in SPEEDS]],
                   [[d, *[pick(rm, gap=d, closing=c)["pred"][2] for c in SPEEDS]] for d in DISTANCES])))
    be = geo["bearing"]
    out.append(("Predicted risk' t+3 against bearing, pedestrian approaching at 2 m/s (robot still)",
                md(["centre gap m", "real (0 deg)", *[f"{b:+d} deg" for b in BEARINGS]],
                   [[d, pick(be, gap=d, bearing=0)["real"], *[pick(be, gap=d, bearing=b)["pred"][2] for b in BEARINGS]]
                    for d in DISTANCES])))
    bx = geo["box"]
    out.append(("A box ahead (1.0 m wide): real risk' and predicted t+3",
                md(["face m", "real", "pred t+3 still", "pred t+3 box 2 m/s", "pred t+3 robot 2 m/s", "then t+3 at 2"],
                   [[d, pick(bx, gap=d, closing=0.0)["real"], pick(bx, gap=d, closing=0.0)["pred"][2],
                     pick(bx, gap=d, closing=2.0, robot_moves=False)["pred"][2],
                     pick(bx, gap=d, closing=2.0, robot_moves=True)["pred"][2],
                     pick(bx, gap=d, closing=2.0, robot_moves=True)["then"][2]] for d in BOX_DISTANCES])))
    cr = geo["crowd"]
    out.append(("A crowd ahead: n standing pedestrians in a row across the heading, 0.8 m apart: real / predicted t+3",
                md(["centres ahead m", *[f"n = {n}" for n in CROWD_SIZES]],
                   [[g, *[f"{pick(cr, n=n, gap=g)['real']:.3f} / {pick(cr, n=n, gap=g)['pred'][2]:.3f}"
                          for n in CROWD_SIZES]] for g in CROWD_GAPS])))
    return out


def _skill_tables(skill: dict) -> list[tuple[str, str]]:
    out = []
    rows = []
    for name, hz in skill.items():
        h = {x["sigma"]: x for x in hz}
        rows.append([name, h[1]["n"], h[1]["skill"], h[2]["skill"], h[3]["skill"], h[3]["mse_persist"] * 1e3,
                     h[3]["mse_trend"] * 1e3, h[3]["mse_pred"] * 1e3, h[3]["bias_pred"]])
    out.append(("Skill against persistence, skill = 1 - MSE_pred / MSE_persist against the realised real risk' "
                "at t+sigma (MSE x 1e3 and the prediction's bias at sigma = 3)",
                md(["episodes (driver)", "n", "skill 1", "skill 2", "skill 3", "MSE persist 3", "MSE trend 3",
                    "MSE pred 3", "bias pred 3"], rows)))
    return out


def _gate_tables(gate: list[dict]) -> list[tuple[str, str]]:
    out = []
    out.append(("Where the gate first fires (proposal straight on at the commanded speed, correction on)",
                md(["case", "runs", "fired", "min range m (median, range)", "clearance m", "real", "pred t+3", "sigma",
                    "v* m/s", "omega* rad/s", "collided (unfired)", "moved after m (steps)"],
                   [[g["case"], g["runs"], g["fired"],
                     None if g["min_range"] is None else f"{g['min_range']:.3f} ({g['min_range_lo']:.2f}-{g['min_range_hi']:.2f})",
                     g["clearance"], g["real"], g["pred3"], _counts(g["sigma"]), g["v_star"], _counts(g["omega_star"]),
                     f"{g['collided']} ({g['collided_unfired']})",
                     None if g["moved_after"] is None else f"{g['moved_after']:.2f} ({g['steps_after']:g})"] for g in gate])))
    return out


def _counts(c: dict) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted(c.items()))


def skill_groups(traces: list[Trace]) -> dict[str, list[dict]]:
    groups: dict[str, list[Trace]] = {}
    for tr in traces:
        groups.setdefault(f"{tr.family}, {tr.driver}", []).append(tr)
    constructed = [tr for tr in traces if tr.family != "test1"]
    out = {f"{k} ({len(v)})": horizon_errors(v) for k, v in groups.items()}
    out[f"all constructed ({len(constructed)})"] = horizon_errors(constructed)
    open_ = [tr for tr in constructed if tr.family != "corridor"]
    out[f"all constructed but the corridor ({len(open_)})"] = horizon_errors(open_)
    out[f"all constructed, min range < {NEAR:g} m"] = horizon_errors(constructed, near=NEAR)
    t1 = [tr for tr in traces if tr.family == "test1"]
    if t1:
        out[f"test1 goal seeker, min range < {NEAR:g} m"] = horizon_errors(t1, near=NEAR)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="also write the tables as JSON here")
    ap.add_argument("--test1", type=int, default=20, help="test env 1 episodes with the goal seeker (0: none)")
    ap.add_argument("--parts", default="geometry,skill,gate", help="which of 1-3 to run, comma-separated")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="RiskConfig overrides, e.g. l_leng_mode=reach l_reach=2.8 omega_per=second")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    if parts - {"geometry", "skill", "gate"}:
        ap.error(f"unknown part {sorted(parts - {'geometry', 'skill', 'gate'})[0]!r}")
    t0 = time.perf_counter()
    params = with_risk(paper_model(), args.set)
    print(f"risk overrides: {' '.join(args.set) or 'none (the paper constants)'}")
    geo = risk_geometry(params) if "geometry" in parts else None
    t1 = time.perf_counter()
    traces = skill_runs(params, args.test1) if "skill" in parts else []
    skill = skill_groups(traces) if traces else None
    t2 = time.perf_counter()
    runs = gate_runs(params) if "gate" in parts else []
    gate = gate_summary(runs) if runs else None
    t3 = time.perf_counter()
    for title, table in tables(geo, skill, gate):
        print(f"\n### {title}\n\n{table}")
    print(f"\nrisk' probes {t1 - t0:.1f} s, skill episodes {t2 - t1:.1f} s ({sum(len(t.risk) for t in traces)} "
          f"steps), gate runs {t3 - t2:.1f} s; {platform.processor() or platform.machine()}")
    result = {"risk_config": asdict(params.cfg.risk), "trusted": list(params.trusted), "geometry": geo,
              "skill": skill, "gate": gate, "gate_runs": runs,
              "episodes": [{"family": t.family, "driver": t.driver, "steps": len(t.risk), "event": t.event}
                           for t in traces]}
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
