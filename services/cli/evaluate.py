"""`crar eval`, `crar models` and `crar scenes`: evaluate a policy, list the shipped models and scenes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from crar_common.metrics import format_row
from crar_common.scenes import SCENE_NAMES, load_scene, write_scene
from services.cli.common import policy_or_fail, scene_or_fail


def eval_cmd(
    policy: Annotated[str, typer.Option(help="orca | goal | random | stop | path to a checkpoint")] = "orca",
    scene: Annotated[str, typer.Option(help="train | test1 | test2 | density0 | density5 | density10 | maze | "
                                            "unseen | validation | longhall | generated | file.json")] = "test1",
    episodes: Annotated[int, typer.Option(min=1, help="seeded episodes")] = 100,
    seed: Annotated[int, typer.Option(help="evaluation seed: episode i is episode_seed(seed, i); 0 = test")] = 0,
    out: Annotated[Path | None, typer.Option(
        help="output prefix, writes <out>.json and <out>.csv; default runs/eval/<policy>_<scene>_s<seed>, "
             "<policy> being the policy's name or its path with / as _")] = None,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="no progress bar")] = False,
    correct: Annotated[bool, typer.Option(
        "--correct", help="a trained model with its Risk Correction as a deploy-time shield (as /act with "
                          "\"correct\": true and a reset per episode); the name gets +RC")] = False,
) -> None:
    """Evaluate a policy on seeded episodes and print a row in the layout of Table III."""
    # lazy: crar_common.evaluation (torch, pybullet), adds 2.2 s to crar --help (measured)
    from crar_common.evaluation import evaluate, write_results

    scene_or_fail(scene)
    pol = policy_or_fail(policy, correct)
    res = evaluate(pol, scene, episodes, seed, config=getattr(pol, "env_config", None), progress=not no_progress)
    name = getattr(pol, "name", policy)
    if out is None:  # named after the run: two checkpoints of different runs never collide
        tag = policy.strip("./").replace("/", "_") if Path(policy).exists() else policy
        out = Path("runs/eval") / f"{tag}{'_rc' if correct else ''}_{Path(scene).stem}_s{seed}"
    js, cs = write_results(out, name, scene, seed, res)
    typer.echo(format_row(name, Path(scene).stem, res["aggregate"]))
    for key, unit in (("density", "floor blocked"), ("goal_distance", "m to the goal")):
        for b in res.get("bins", {}).get(key, []):
            if b["episodes"]:
                hi = "" if b["hi"] >= 1e8 or (key == "density" and b["hi"] >= 1) else f"{b['hi']:g}"
                typer.echo(f"  {unit} [{b['lo']:g}, {hi or 'up'}): {b['episodes']:>3} episodes  SR {b['SR']:.2f}  "
                           f"CR {b['CR']:.2f}  TR {b['TR']:.2f}")
    typer.echo(f"wrote {js} and {cs}")


def _cell(x, w: int) -> str:
    return f"{x:>{w}.2f}" if isinstance(x, (int, float)) and x == x else f"{'-':>{w}}"


def _model_dirs(directory: Path) -> list[Path]:
    """The models in ``directory`` (folders with meta.json), then those one folder down
    (``models/paper/crar``), each group by name."""
    if not directory.is_dir():
        return []
    subs = sorted(p for p in directory.iterdir() if p.is_dir())
    top = [p for p in subs if (p / "meta.json").exists()]
    return top + [q for p in subs if p not in top for q in sorted(p.iterdir()) if (q / "meta.json").exists()]


def models_cmd(
    directory: Annotated[Path, typer.Argument(help="where the shipped models are")] = Path("models"),
) -> None:
    """List the shipped models with their model cards (method, seed, budget, validation and test SR) and
    the profile each was trained under: `general` (generated worlds; models/crar, models/td3) or `paper`
    (the fixed training hall; models/paper/...)."""
    # lazy: crar_common.checkpoint (torch, safetensors), adds 1.6 s to crar --help (measured)
    from crar_common import checkpoint as ckpt
    from crar_common.run_config import profile_of

    found = _model_dirs(directory)
    if not found:
        typer.echo(f"error: no models in {directory}", err=True)
        raise typer.Exit(2)
    typer.echo(f"{'model':<18} {'method':<9} {'seed':>4} {'episodes':>8} {'env steps':>10} {'train h':>7} "
               f"{'val SR':>6} {'unseen SR':>9} {'test1 SR':>8} {'test2 SR':>8}  profile")
    for p in found:
        name = p.relative_to(directory).as_posix()
        meta = ckpt.read_meta(p, verify=False)
        profile = profile_of(meta.get("config") or {}) or "?"
        card = meta.get("card")
        if card is None:  # an export without a card: what the checkpoint itself says
            v = meta.get("config", {}).get("variant", {}).get("name", "?")
            seed = meta.get("config", {}).get("train", {}).get("seed", "?")
            typer.echo(f"{name:<18} {v:<9} {seed:>4} {meta.get('episode', '?'):>8} {meta.get('env_steps', '?'):>10} "
                       f"{'?':>7} {'?':>6} {'?':>9} {'?':>8} {'?':>8}  {profile} (no model card)")
            continue
        rows = card["test"]["rows"]
        # a reproduction's card names its budget profile (crar reproduce --profile full): said beside the training profile
        budget = f" ({card['profile']} budget)" if card.get("profile") not in (None, profile) else ""
        typer.echo(f"{name:<18} {card['method']:<9} {card['seed']:>4} {card['episodes']:>8} {card['env_steps']:>10,} "
                   f"{_cell((card['training_wall_s'] or float('nan')) / 3600, 7)} "
                   f"{_cell(card['validation']['best_sr'], 6)} {_cell(rows.get('unseen', {}).get('SR'), 9)} "
                   f"{_cell(rows.get('test1', {}).get('SR'), 8)} {_cell(rows.get('test2', {}).get('SR'), 8)}  "
                   f"{profile}{budget}")


scenes_app = typer.Typer(add_completion=False, help="The shipped scenes and world families; generate a world.")


@scenes_app.callback(invoke_without_command=True)
def scenes_cmd(ctx: typer.Context) -> None:
    """List the shipped scenes and the world families (one JSON line each)."""
    if ctx.invoked_subcommand is not None:
        return
    for n in SCENE_NAMES:
        s = load_scene(n)
        movers = sum(o.moving for o in s.obstacles)
        static = sum(o.kind != "wall" and not o.moving for o in s.obstacles)
        typer.echo(json.dumps({"name": n, "size": s.size, "pedestrians": len(s.pedestrians), "static": static,
                               "moving": movers, "time_limit_s": s.time_limit_s}))
    # lazy: crar_common.scenes.families (scipy), adds 0.4 s to crar --help (measured)
    from crar_common.scenes.families import FAMILIES

    for f in FAMILIES.values():
        typer.echo(json.dumps({"name": f.name, "family": True, "worlds": f.size or "drawn per episode",
                               "use": f.use}))


@scenes_app.command("generate")
def generate_cmd(
    seed: Annotated[int, typer.Option(help="world seed: the same seed gives the same world")],
    out: Annotated[Path, typer.Option(help="scene JSON to write (crar train --scene / crar render --scene take it)")],
    long_hall: Annotated[bool, typer.Option("--long-hall", help="a long hall, start and goal 100 m apart")] = False,
) -> None:
    """Write one generated factory world (the training family's spec) as a scene file."""
    # lazy: crar_common.scenes.families (scipy), adds 0.4 s to crar --help (measured)
    from crar_common.scenes.families import LONG_HALL_SPEC, TRAINING_SPEC
    from crar_common.scenes.generate import generate_world

    try:
        world = generate_world(seed, LONG_HALL_SPEC if long_hall else TRAINING_SPEC)
    except RuntimeError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {write_scene(world, out)}: {world.description}")
