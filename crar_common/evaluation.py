"""Seeded evaluation: run a policy on N episodes of a scene and compute the paper's metrics.

Episode i of a run with seed s is reset with ``episode_seed(s, i)``, so every policy sees the
same N episodes. Policies follow the small protocol of ``crar_common.baselines``:
``reset(env)`` then ``act(obs, info) -> (v, omega)`` each step.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from crar_common.acting.observation import SensorInput
from crar_common.agent import CRARAgent
from crar_common.baselines import BUILTIN
from crar_common.config import EnvConfig
from crar_common.env.nav_env import NavEnv
from crar_common.metrics import (
    DENSITY_BINS,
    DISTANCE_BINS,
    TABLE_COLUMNS,
    EpisodeMetrics,
    aggregate,
    binned,
    episode_metrics,
)
from crar_common.models import find_model, load_model
from crar_common.scenes import episode_seed

log = logging.getLogger(__name__)


class CheckpointPolicy:
    """A trained policy for evaluation: the acting core without exploration or correction
    (the paper evaluates the learned policy alone, Sec. IV-C). Follows the baselines' protocol.
    It runs the same kernels on the same inputs as ``/act``, so both give the same actions.
    ``path``: anything ``load_model`` takes (a shipped name, a model, checkpoint or run dir).
    ``correct``: Algorithm 1 as a deploy-time shield, as ``/act`` with ``"correct": true`` and a
    ``reset`` at each episode's start runs it (k_eta re-armed every episode)."""

    def __init__(self, path: str | Path, correct: bool = False):
        model = load_model(path)
        self.params, meta = model.params, model.meta
        self.path = model.path
        self.cfg = self.params.cfg
        self.env_config = self.cfg.env
        self.agent = CRARAgent(self.params, correction=correct and self.cfg.variant.correction)
        self.correct = correct
        self.meta = meta
        self.name = f"{self.cfg.variant.name}@{self.path.name}" + ("+RC" if self.agent.state.correction else "")

    def reset(self, env) -> None:
        self.agent.reset(rearm=True)  # a deployed robot's new episode; k_eta counts only when correcting

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        o = self.agent.observe(SensorInput.from_info(info))
        return self.agent.act(o, correct=self.correct).action


def make_policy(name: str, correct: bool = False):
    """A built-in policy by name (orca, goal, random, stop) or a trained model: anything
    ``load_model`` takes (a shipped name such as ``crar``, a model, checkpoint or run dir);
    ``correct`` runs a trained model with its correction as a deploy-time shield."""
    if name in BUILTIN:
        if correct:
            raise ValueError(f"policy {name!r}: the correction applies to a trained CRAR-family model only")
        return BUILTIN[name]()
    if find_model(name) is not None:
        return CheckpointPolicy(name, correct=correct)
    if "/" in name or name.startswith((".", "~")):
        raise ValueError(f"policy {name!r}: no such path (a checkpoint, run or model directory)")
    raise ValueError(f"unknown policy {name!r}: use one of {', '.join(BUILTIN)}, a shipped model or a checkpoint path")


def eval_reset(seed: int, index: int) -> dict[str, Any]:
    """``env.reset`` arguments of episode ``index`` of an evaluation with seed ``seed``: the episode's
    seed and, in a scene family, world ``index``. Every replay of an evaluation's episodes (the
    replay tools, videos, risk maps) resets with these, so it meets the episode `crar eval` scored."""
    return {"seed": episode_seed(seed, index), "options": {"index": index}}


def run_episode(env: NavEnv, policy, seed: int, index: int = 0) -> tuple[EpisodeMetrics, dict[str, Any]]:
    obs, info = env.reset(seed=seed, options={"index": index})  # a family's world `index`
    policy.reset(env)
    path = [info["pose"][:2]]
    clearances = [info["clearance"]]
    ret = 0.0
    while True:
        action = policy.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += reward
        path.append(info["pose"][:2])
        clearances.append(info["clearance"])
        if terminated or truncated:
            break
    m = episode_metrics(index, info["event"], np.array(path), np.array(clearances), env.cfg.robot.dt, ret, info["hit"])
    return m, {"path": np.array(path), "spec": env.episode}


class EvaluationStopped(Exception):
    """`evaluate(stop=...)` was asked to stop between two episodes: no result."""


def evaluate(policy, scene: str, episodes: int = 100, seed: int = 0, config: EnvConfig | None = None,
             progress: bool = True, keep_paths: bool = False, stop=None) -> dict[str, Any]:
    """`episodes` seeded episodes of `scene`; `stop` (a threading.Event) set raises EvaluationStopped
    before the next episode."""
    env = NavEnv(scene, config)
    results, paths, worlds = [], [], []
    try:
        bar = tqdm(range(episodes), desc=f"eval {getattr(policy, 'name', 'policy')} on {scene}", disable=not progress,
                   unit="ep")
        for i in bar:
            if stop is not None and stop.is_set():
                raise EvaluationStopped(f"stopped after {i} of {episodes} episodes")
            m, extra = run_episode(env, policy, episode_seed(seed, i), i)
            results.append(m)
            if env.worlds is not None:  # a family: which world, how dense, how far the goal
                gen = env.scene.extra.get("generated", {})
                worlds.append({"world": env.scene.name, "density": gen.get("density", float("nan")),
                               "goal_distance": float(np.hypot(env.episode.goal[0] - env.episode.start[0],
                                                               env.episode.goal[1] - env.episode.start[1]))})
            if keep_paths:
                paths.append(extra)
            sr = sum(e.outcome == "success" for e in results) / len(results)
            bar.set_postfix(SR=f"{sr:.2f}", last=m.outcome)
    finally:
        env.close()
    out = {"episodes": results, "aggregate": aggregate(results), "paths": paths}
    if worlds:
        out["worlds"] = worlds
        out["bins"] = {"density": binned(results, [w["density"] for w in worlds], DENSITY_BINS),
                       "goal_distance": binned(results, [w["goal_distance"] for w in worlds], DISTANCE_BINS)}
    return out


def write_results(out_prefix: str | Path, method: str, scene: str, seed: int, result: dict[str, Any]) -> tuple[Path, Path]:
    """Write <prefix>.json (aggregate + every episode) and <prefix>.csv (one row per episode)."""
    out_prefix = Path(out_prefix)
    out_prefix.parent.mkdir(parents=True, exist_ok=True)
    # appended, not with_suffix: a prefix such as runs/eval/crar@ckpt-1.5_test1 keeps its dots
    js, cs = out_prefix.parent / f"{out_prefix.name}.json", out_prefix.parent / f"{out_prefix.name}.csv"
    agg = result["aggregate"]
    doc = {"method": method, "scene": scene, "seed": seed, "aggregate": agg, "columns": list(TABLE_COLUMNS),
           "episodes": [asdict(e) for e in result["episodes"]]}
    if "bins" in result:  # a world family: each episode's world, and the results by bin
        doc["bins"] = result["bins"]
        for e, w in zip(doc["episodes"], result["worlds"], strict=True):
            e.update(w)
    js.write_text(json.dumps(doc, indent=1, default=float))
    with cs.open("w", newline="") as f:
        rows = [asdict(e) for e in result["episodes"]]
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    return js, cs
