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

from crar_common.config import EnvConfig
from crar_common.env.nav_env import NavEnv
from crar_common.env.scene import episode_seed
from crar_common.metrics import TABLE_COLUMNS, EpisodeMetrics, aggregate, episode_metrics

log = logging.getLogger(__name__)


def shipped_model(path: Path) -> Path | None:
    """`models/crar` when only seeded copies ship (`models/crar-s0`, ...): the one whose model card
    has the best validation score (then the lowest seed), or None."""
    import re

    if not path.parent.is_dir():
        return None
    found = []
    for p in path.parent.iterdir():
        m = re.fullmatch(re.escape(path.name) + r"-s(\d+)", p.name)
        if m and (p / "meta.json").exists():
            card = json.loads((p / "meta.json").read_text()).get("card") or {}
            best = (card.get("validation") or {}).get("best_sr")
            found.append((-(best if best is not None else -1.0), int(m.group(1)), p))
    if not found:
        return None
    pick = min(found)[2]
    log.info("%s: using %s (the shipped seed with the best validation score)", path, pick)
    return pick


def make_policy(name: str):
    """A built-in policy by name (orca, goal, random, stop) or a trained checkpoint by path."""
    from crar_common.baselines import BUILTIN

    if name in BUILTIN:
        return BUILTIN[name]()
    path = Path(name)
    if not path.exists():
        path = shipped_model(path) or path
    if path.exists():
        from crar_common.training.checkpoint import load_policy_from_checkpoint

        return load_policy_from_checkpoint(path)
    if "/" in name or name.startswith((".", "~")):
        raise ValueError(f"policy {name!r}: no such path (a checkpoint, run or model directory)")
    raise ValueError(f"unknown policy {name!r}: use one of {', '.join(BUILTIN)} or a checkpoint path")


def run_episode(env: NavEnv, policy, seed: int, index: int = 0) -> tuple[EpisodeMetrics, dict[str, Any]]:
    obs, info = env.reset(seed=seed)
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
    results, paths = [], []
    try:
        bar = tqdm(range(episodes), desc=f"eval {getattr(policy, 'name', 'policy')} on {scene}", disable=not progress,
                   unit="ep")
        for i in bar:
            if stop is not None and stop.is_set():
                raise EvaluationStopped(f"stopped after {i} of {episodes} episodes")
            m, extra = run_episode(env, policy, episode_seed(seed, i), i)
            results.append(m)
            if keep_paths:
                paths.append(extra)
            sr = sum(e.outcome == "success" for e in results) / len(results)
            bar.set_postfix(SR=f"{sr:.2f}", last=m.outcome)
    finally:
        env.close()
    return {"episodes": results, "aggregate": aggregate(results), "paths": paths}


def write_results(out_prefix: str | Path, method: str, scene: str, seed: int, result: dict[str, Any]) -> tuple[Path, Path]:
    """Write <prefix>.json (aggregate + every episode) and <prefix>.csv (one row per episode)."""
    out_prefix = Path(out_prefix)
    out_prefix.parent.mkdir(parents=True, exist_ok=True)
    # appended, not with_suffix: a prefix such as runs/eval/crar@ckpt-1.5_test1 keeps its dots
    js, cs = out_prefix.parent / f"{out_prefix.name}.json", out_prefix.parent / f"{out_prefix.name}.csv"
    agg = result["aggregate"]
    js.write_text(json.dumps({"method": method, "scene": scene, "seed": seed, "aggregate": agg,
                              "columns": list(TABLE_COLUMNS),
                              "episodes": [asdict(e) for e in result["episodes"]]}, indent=1, default=float))
    with cs.open("w", newline="") as f:
        rows = [asdict(e) for e in result["episodes"]]
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    return js, cs
