"""What the replay tools share: their command line and the run over ``crar eval``'s seeded episodes."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.evaluation import eval_reset, make_policy  # noqa: E402


def replay_parser(doc: str, scene: str, window: float, window_help: str) -> argparse.ArgumentParser:
    """--policy, --scene, --episodes, --seed, --window and --out, with these defaults."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--scene", default=scene)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="the test seed (crar eval's --seed)")
    ap.add_argument("--window", type=float, default=window, help=window_help)
    ap.add_argument("--out", type=Path)
    return ap


def replay(measure: Callable[..., list[dict]], a: argparse.Namespace) -> tuple[list[dict], NavEnv]:
    """``measure(policy, env, resets, window)`` over episodes i < a.episodes of ``a.scene`` at
    evaluation seed ``a.seed``, exactly as ``crar eval`` plays them (``eval_reset``, and the policy's
    own env config); returns its rows and the (closed) env."""
    policy = make_policy(a.policy)
    # as `crar eval`: the policy's own env config (a checkpoint's goal horizon and sector pooling) and,
    # in a family, world i for episode i
    env = NavEnv(a.scene, getattr(policy, "env_config", None))
    try:
        rows = measure(policy, env, [eval_reset(a.seed, i) for i in range(a.episodes)], a.window)
    finally:
        env.close()
    return rows, env


def write_out(a: argparse.Namespace, key: str, rows: list[dict]) -> None:
    """``--out``: the run's arguments and its rows under ``key``, as JSON (nothing without --out)."""
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"policy": a.policy, "scene": a.scene, "episodes": a.episodes, "seed": a.seed,
                                     "window_s": a.window, key: rows}, indent=1))
