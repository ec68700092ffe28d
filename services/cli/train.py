"""`crar train` and `crar reproduce`: train one policy, or every method of the paper with its
evaluations, tables and figures."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from tqdm.contrib.logging import logging_redirect_tqdm

from crar_common.reproduce.profiles import ALL_METHODS, PROFILES
from crar_common.run_config import DEFAULT_PROFILE, VARIANTS, TrainConfig
from crar_common.run_config import PROFILES as CONFIG_PROFILES
from crar_common.training.dirlock import DirLockedError
from services.cli.common import fail, settings_config
from services.settings import SettingsBase

_T = TrainConfig()  # the CLI's training defaults are the config's (tests/test_cli_config.py checks)
_VARIANTS = " | ".join(VARIANTS)
_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def train_cmd(
    local: Annotated[bool, typer.Option("--local/--distributed", help="single process (default)")] = True,
    config: Annotated[Path | None, typer.Option(
        "--config", help="a TOML settings file: variant, profile, seed, ... and the tables train, td3, risk, "
                         "env and predictor (docs/CLI.md); flags and CRAR_ variables win over it")] = None,
    profile: Annotated[str | None, typer.Option(
        help=f"{' | '.join(CONFIG_PROFILES)}: the config's starting point (default {DEFAULT_PROFILE})")] = None,
    variant: Annotated[str | None, typer.Option(help=f"{_VARIANTS} (default crar)")] = None,
    scene: Annotated[str | None, typer.Option(help="training scene or world family (default: the profile's)")] = None,
    episodes: Annotated[int | None, typer.Option(min=1, help=f"training episodes in total (default {_T.episodes})")] = None,
    seed: Annotated[int | None, typer.Option(help=f"run seed: networks and training episodes (default {_T.seed})")] = None,
    run_dir: Annotated[Path | None, typer.Option(help="default runs/<variant>-s<seed>")] = None,
    resume: Annotated[bool, typer.Option(help="continue from the newest valid checkpoint in run-dir")] = False,
    force: Annotated[bool, typer.Option(help="delete a previous run in run-dir and start afresh")] = False,
    save_replay: Annotated[bool, typer.Option(help="store the replay in checkpoints (exact resume)")] = False,
    utd: Annotated[float | None, typer.Option(help=f"learner updates per env step (default: the profile's, {CONFIG_PROFILES['general']['train']['utd']} "
             f"in general, {_T.utd} in paper)")] = None,
    eval_every: Annotated[int | None, typer.Option(
        help=f"episodes between validations (0: never; default: the profile's, {_T.eval_every} in paper)")] = None,
    checkpoint_every: Annotated[int | None, typer.Option(help=f"episodes (default {_T.checkpoint_every})")] = None,
    torch_threads: Annotated[int | None, typer.Option(help=f"torch CPU threads (default {_T.torch_threads})")] = None,
    device: Annotated[str | None, typer.Option(
        help="the learner's device: cpu, cuda or cuda:N (default $CRAR_DEVICE, else cpu); acting stays on the CPU")] = None,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="no progress bar")] = False,
) -> None:
    """Train a policy. --local runs env, acting function and learners in this process. The config
    comes from the settings tree: defaults < --config file < CRAR_ variables < these flags
    (`crar config show` prints what they resolve to)."""
    # lazy: crar_common.training (torch, pybullet), adds 1.8 s to crar --help (measured)
    from crar_common.training.learner import resolve_device
    from crar_common.training.local import LocalTrainer, RunExistsError

    if not local:
        raise typer.BadParameter("the distributed mode runs as `crar cluster` / `crar actor` + `crar learner`",
                                 param_hint="--distributed")
    logging.basicConfig(level=logging.INFO, format=_LOG_FORMAT)
    train = {k: v for k, v in (("episodes", episodes), ("eval_every", eval_every),
                               ("checkpoint_every", checkpoint_every), ("torch_threads", torch_threads)) if v is not None}
    flags = {"config_file": config, "profile": profile, "variant": variant, "seed": seed, "scene": scene, "utd": utd,
             **({"train": train} if train else {})}
    cfg = settings_config(SettingsBase, flags)
    variant, seed = cfg.variant.name, cfg.train.seed
    try:
        device = str(resolve_device(device))
    except ValueError as e:
        fail(f"--device: {e}")
    run_dir = run_dir or Path("runs") / f"{variant}-s{seed}"
    try:
        trainer = LocalTrainer(cfg, run_dir, resume=resume, save_replay=save_replay, progress=not no_progress,
                               force=force, device=device)
    except (DirLockedError, ValueError, RunExistsError) as e:  # run-dir in use or holding another run
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    try:
        with logging_redirect_tqdm():  # log lines go through the bar's writer, never through a bar line
            summary = trainer.run()
    except KeyboardInterrupt:
        typer.echo(f"stopped; resume with: crar train --local --variant {variant} --run-dir {run_dir} --resume")
        raise typer.Exit(130) from None
    finally:
        trainer.close()
    typer.echo(json.dumps(summary, default=float))
    bench = "unseen --episodes 240" if cfg.train.scene == "generated" else "test1"  # the held-out benchmark
    typer.echo(f"checkpoints in {run_dir / 'checkpoints'}; evaluate with: crar eval --policy {run_dir} --scene {bench}")


def reproduce_cmd(
    profile: Annotated[str, typer.Option(help="paper (1,000 episodes x 3 seeds) | full | quick | tiny")] = "full",
    quick: Annotated[bool, typer.Option("--quick", help="same as --profile quick: the whole pipeline, tiny budget")] = False,
    out: Annotated[Path | None, typer.Option(help="runs and evaluations; default runs/repro/<profile>")] = None,
    report: Annotated[Path | None, typer.Option(help="default docs/results.md (full) or <out>/results.md")] = None,
    stage: Annotated[list[str] | None, typer.Option(help="train | eval | overhead | report (repeatable; default all)")] = None,
    remeasure: Annotated[bool, typer.Option(help="measure Table II again even if stored")] = False,
    export: Annotated[Path | None, typer.Option(help="also write each method's shown seed here, with its model card "
                                                "(models/paper: the shipped paper-profile models)")] = None,
    archive_to: Annotated[Path | None, typer.Option("--archive", help="archive here (logs, evaluations, weights-only "
                                                    "checkpoints for the paper profile): finished runs found there are "
                                                    "imported, and each run is archived as it finishes")] = None,
    commit: Annotated[bool, typer.Option("--commit", help="with --archive: git-commit the archive as each run "
                                         "finishes (only the archive's files)")] = False,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="no progress bar")] = False,
    snapshot: Annotated[bool, typer.Option("--snapshot", help="with --archive: copy the unfinished runs' newest "
                                           "checkpoints (no replay) into the archive, for a later run to "
                                           "continue, and stop")] = False,
    done_only: Annotated[bool, typer.Option("--done-only", help="evaluate, report, export and archive only the "
                                            "finished runs (a reproduction still under way); no training")] = False,
    workers: Annotated[int | None, typer.Option(min=1, help="training / evaluation processes side by side "
                                                "(default: the profile's, 2); the runs' configs do not change")] = None,
) -> None:
    """Train every method, evaluate on test env 1/2 and the density sweep, write Tables II-V and Figs. 4, 6-8."""
    # lazy: crar_common.reproduce (torch, pybullet, matplotlib), adds 3.9 s to crar --help (measured)
    from crar_common.reproduce import pipeline
    from crar_common.reproduce.evaluate import evaluated_profile
    from crar_common.reproduce.train import finished_profile

    name = "quick" if quick else profile
    if name not in PROFILES:
        raise typer.BadParameter(f"unknown profile {name!r}; choose from {', '.join(PROFILES)}", param_hint="--profile")
    stages = tuple(stage) if stage else pipeline.STAGES
    bad = [s for s in stages if s not in pipeline.STAGES]
    if bad:
        raise typer.BadParameter(f"unknown stage {bad[0]!r}; choose from {', '.join(pipeline.STAGES)}",
                                 param_hint="--stage")
    logging.basicConfig(level=logging.INFO, format=_LOG_FORMAT)
    prof = PROFILES[name]
    if workers is not None:
        prof = replace(prof, workers=workers)
    out = out or Path("runs/repro") / name
    report = report or (Path("docs/results.md") if name == "full" else out / "results.md")
    if snapshot:
        if archive_to is None:
            raise typer.BadParameter("--snapshot needs --archive DIR", param_hint="--snapshot")
        written = pipeline.snapshot_unfinished(prof, out, archive_to)
        typer.echo("\n".join(f"snapshot {w}" for w in written) or "no unfinished run with a checkpoint")
        if commit and written:
            pipeline.commit_archive(archive_to, f"reproduce ({prof.name}): snapshot of {len(written)} unfinished runs")
        return
    try:
        if done_only:
            if archive_to is not None and archive_to.resolve() != out.resolve():
                pipeline.import_archive(prof, archive_to, out)
            prof = finished_profile(prof, out)
            stages = tuple(s for s in stages if s != "train")
            if "eval" not in stages:  # a report of what is evaluated; finished runs still to evaluate are named
                prof, left = evaluated_profile(prof, out)
                if left:
                    typer.echo(f"finished but not evaluated yet, left out of the report: {', '.join(left)} "
                               "(add --stage eval)", err=True)
        path = pipeline.reproduce(prof, out, report, stages, progress=not no_progress, remeasure=remeasure,
                                  archive_to=archive_to, commit=commit)
    except KeyboardInterrupt:
        typer.echo(f"stopped; run the same command again to continue from {out}")
        raise typer.Exit(130) from None
    except (FileNotFoundError, RuntimeError) as e:  # a missing run, or the out dir locked by another reproduce
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None
    if export is not None:
        for p in pipeline.export_models(prof, out, export, tuple(m for m in ALL_METHODS if m in prof.seeds)):
            typer.echo(f"exported {p}")
    if archive_to is not None and archive_to.resolve() != out.resolve():
        typer.echo(f"archived the report's inputs in {pipeline.archive(prof, out, archive_to)}")
        if commit:
            pipeline.commit_archive(archive_to, f"reproduce ({prof.name}): the archive after {', '.join(stages)}")
    if path is not None:
        typer.echo(f"wrote {path}")
