"""`crar render`, `crar risk-map`, `crar plot` and `crar video`: pictures of scenes, risk maps,
training curves and episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from crar_common.scenes import episode_seed, load_scene, sample_episode
from services.cli.common import fail, policy_or_fail, scene_or_fail


def render_cmd(
    scene: Annotated[str, typer.Option(
        help="a shipped scene (crar scenes), a scene .json or a world family (unseen, validation, ...)")] = "test2",
    seed: Annotated[int, typer.Option(help="evaluation seed; episode --index of it is drawn")] = 0,
    index: Annotated[int, typer.Option(help="episode index within the seed (a family: its world --index)")] = 0,
    out: Annotated[Path, typer.Option(help="PNG file to write")] = Path("scene.png"),
    policy: Annotated[str | None, typer.Option(help="drive this policy and draw its trajectory")] = None,
) -> None:
    """Top-down picture of a scene with start, goal, obstacles, routes and optionally a driven path."""
    # lazy: crar_common.render (matplotlib), adds 0.6 s to crar --help (measured)
    from crar_common.render import render_scene

    # lazy: crar_common.scenes.families (scipy), adds 0.4 s to crar --help (measured)
    from crar_common.scenes.families import WorldSource, is_family

    scene_or_fail(scene)
    # a world family (``unseen``, ``validation``, ...): the world episode --index runs in, as crar eval runs it
    family = is_family(scene)
    sc = WorldSource(scene).scene(episode_seed(seed, index), index) if family else load_scene(scene)
    path, title = None, None
    if policy:
        # lazy: NavEnv and run_episode (torch, pybullet), add 2.2 s to crar --help (measured)
        from crar_common.env.nav_env import NavEnv
        from crar_common.evaluation import run_episode

        pol = policy_or_fail(policy)
        env = NavEnv(scene if family else sc, getattr(pol, "env_config", None))
        m, extra = run_episode(env, pol, episode_seed(seed, index), index)
        env.close()
        spec, path = extra["spec"], extra["path"]
        title = f"{sc.name} seed {seed} ep {index}: {getattr(pol, 'name', policy)} -> {m.outcome} ({m.time_s:.1f} s)"
    else:
        spec = sample_episode(sc, np.random.default_rng(episode_seed(seed, index)))
    typer.echo(f"wrote {render_scene(out, sc, spec, path, title)}")


def risk_map_cmd(
    scene: Annotated[str, typer.Option(help="a shipped scene (crar scenes) or a scene .json")] = "test2",
    seed: Annotated[int, typer.Option(help="evaluation seed")] = 0,
    index: Annotated[int, typer.Option(help="episode index within the seed")] = 0,
    step: Annotated[int | None, typer.Option(
        help="drive this many steps with --policy before drawing (default: up to the first step where "
             "something is near, the real risk' at [k_risk])")] = None,
    policy: Annotated[str, typer.Option(help="who drives until --step: orca | goal | random | stop | a checkpoint")] = "goal",
    out: Annotated[Path, typer.Option(help="PNG file to write")] = Path("risk.png"),
) -> None:
    """Fig. 4: a local top view beside the risk-score heatmap with the corrected path's cells."""
    # lazy: crar_common.risk_map (torch, pybullet, matplotlib), adds 2.3 s to crar --help (measured)
    from crar_common.risk_map import render_risk_map

    scene_or_fail(scene)
    policy_or_fail(policy)
    typer.echo(f"wrote {render_risk_map(out, scene, seed, index, step, policy)}")


def plot_cmd(
    runs: Annotated[list[Path], typer.Argument(help="run directories (each with a metrics.jsonl)")],
    out: Annotated[Path, typer.Option(help="PNG file to write")] = Path("training.png"),
) -> None:
    """Training curves: return, success rate (with validation), k_eta, sigma stage, env steps/s."""
    # lazy: crar_common.plot (matplotlib), adds 0.4 s to crar --help (measured)
    from crar_common.plot import plot_runs

    for r in runs:
        if not r.exists():
            fail(f"no such path: {r}")
    try:
        typer.echo(f"wrote {plot_runs(runs, out)}")
    except ValueError as e:
        fail(str(e))


def video_cmd(
    scene: Annotated[str, typer.Option(help="a shipped scene (crar scenes) or a scene .json")] = "test2",
    policy: Annotated[str, typer.Option(help="orca | goal | random | stop | a checkpoint or model")] = "models/crar",
    seed: Annotated[int, typer.Option(help="evaluation seed")] = 0,
    index: Annotated[int, typer.Option(help="episode index within the seed")] = 0,
    every: Annotated[int, typer.Option(min=1, help="control steps (0.1 s each) per frame")] = 3,
    fps: Annotated[float, typer.Option(min=1.0, max=50.0, help="frames per second when played")] = 10.0,
    out: Annotated[Path, typer.Option(help="GIF file to write")] = Path("episode.gif"),
) -> None:
    """One episode as an animated GIF: pedestrians and moving obstacles as they move, the robot and its path."""
    # lazy: crar_common.video (torch, pybullet, matplotlib), adds 2.2 s to crar --help (measured)
    from crar_common.video import render_episode_gif

    scene_or_fail(scene)
    pol = policy_or_fail(policy)
    path, outcome, n = render_episode_gif(out, scene, pol, seed, index, every, fps, getattr(pol, "env_config", None))
    typer.echo(f"wrote {path} ({n} frames, {outcome})")
