"""`crar reproduce`: train -> evaluate -> Table II -> figures -> results.md, each stage resumable.

    crar reproduce                      # the full profile (about 2 h here), report in docs/results.md
    crar reproduce --quick              # the whole pipeline on a toy budget (a few minutes)
    crar reproduce --stage report       # only regenerate figures and tables from saved runs

Training and evaluation skip what is already done (a run's done.json, an evaluation JSON with the
same checkpoint hash), and a stopped training run continues from its last checkpoint, so the
command can be stopped and started again, on the same machine or, from the committed archive,
on another one.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import torch

from crar_common import checkpoint as ckpt
from crar_common.metrics import TABLE_COLUMNS
from crar_common.overhead import measure_overhead
from crar_common.reproduce.evaluate import (
    ORCA,
    also_label,
    evaluate_all,
    load_results,
    result_labels,
    result_path,
    run_checkpoint,
)
from crar_common.reproduce.figures import figure4, figure6, figure7, figure8, figure_walltime
from crar_common.reproduce.profiles import PAPER_MODELS, Profile
from crar_common.reproduce.report import _git_commit, training_wall_s, write_report
from crar_common.reproduce.train import (
    is_done,
    run_config,
    run_dir,
    run_validations,
    score_of,
    shown_seed,
    train_all,
    validation_score,
    validations,
)
from crar_common.run_config import CRARConfig, profile_of
from crar_common.training.dirlock import DirLock

log = logging.getLogger(__name__)
STAGES = ("train", "eval", "overhead", "report")


def measure_table2(profile: Profile, out: Path, again: bool = False, threads: int = 2) -> dict:
    """Table II, measured once and stored in <out>/overhead.json (again=True measures anew)."""
    f = out / "overhead.json"
    if f.exists() and not again:
        return json.loads(f.read_text())


    old = torch.get_num_threads()
    load = os.getloadavg()[0]
    try:
        med = measure_overhead(profile.overhead_steps, profile.overhead_updates, threads)
    finally:
        torch.set_num_threads(old)
    res = {"ms": med, "threads": threads, "steps": profile.overhead_steps, "updates": profile.overhead_updates,
           "cpu": f"{os.cpu_count()} cores", "measured_at": time.time(),
           "load_before": load}
    out.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(res, indent=1))
    return res


def model_card(profile: Profile, out: Path, method: str, seed: int, source: Path) -> dict:
    """What a shipped model is: method, seed, budget, training wall time, validation score, its test
    rows (the tables' checkpoint on every evaluated scene) and the commit that wrote it."""

    done = json.loads((run_dir(out, method, seed) / "done.json").read_text())
    vals = validations(out, method, seed)
    best_sr, mean_sr = validation_score(out, method, seed)
    test = {}
    for sc in profile.scenes_for(method):
        f = result_path(out, f"{method}-s{seed}", sc)
        if f.exists():
            agg = json.loads(f.read_text())["aggregate"]
            test[sc] = {c: agg[c] for c in TABLE_COLUMNS}
    wall_s = training_wall_s(out, method, seed)
    return {"method": method, "seed": seed, "profile": profile.name, "checkpoint": profile.checkpoint,
            "source": str(source), "episodes": done["episodes"], "env_steps": done["env_steps"],
            "updates": done["updates"], "training_wall_s": wall_s,
            "validation": {"best_sr": best_sr if vals else None, "mean_sr": mean_sr if vals else None,
                           "evaluations": len(vals), "scene": run_config(profile, method, seed).train.eval_scene},
            "test": {"episodes": profile.eval_episodes, "seed": profile.eval_seed, "rows": test},
            "seeds_trained": list(profile.seeds[method]), "chosen_by": profile.shown, "commit": _git_commit()}


def card_md(card: dict, where: str | None = None) -> str:
    """A model card (`model_card`, `run_card`) as MODEL.md; `where` is the model's path for the
    "Use:" line (default `models/<name>`)."""
    v, t = card["validation"], card["test"]
    where = where or f"models/{card['name']}"
    chosen = {"validation": "chosen by the best validation score; never on the test seeds",
              "only": "the only seed trained"}.get(card["chosen_by"], "chosen by its first seed; never on the test seeds")
    n = t["episodes"]
    per_scene = isinstance(n, dict)  # test rows of different episode counts (a held-out family and the scenes)
    ckpt_at = f" (episode {card['checkpoint_episode']})" if card.get("checkpoint_episode") is not None else ""
    lines = [f"# Model `{card['method']}` (seed {card['seed']})", "",
             f"- method **{card['method']}**, training seed {card['seed']} of {card['seeds_trained']} "
             f"({chosen})",
             f"- {card['episodes']} training episodes"
             + (f" (stopped; {card['planned_episodes']} planned)" if card.get("planned_episodes") else "")
             + f", {card['env_steps']:,} env steps, {card['updates']:,} learner "
             "updates, " + (f"{card['training_wall_s'] / 3600:.2f} h of training wall time"
                            if card.get("training_wall_s") else "training wall time not recorded"),
             f"- checkpoint: `{card['checkpoint']}`{ckpt_at} of the run ({card['source']}), profile `{card['profile']}`",
             "- validation: " + (f"best SR {v['best_sr']:.2f}, mean SR {v['mean_sr']:.2f} over {v['evaluations']} "
                                 f"validations on {v['scene']}" if v["evaluations"] else "none")
             + (f" ({v['episodes']} episodes each)" if v.get("episodes") and v["evaluations"] else ""),
             f"- commit {card['commit']}", "",
             (f"Test rows (test seed {t['seed']}):" if per_scene else
              f"Test rows ({n} episodes per scene, test seed {t['seed']}):")
             + (f" {card['note']}" if card.get("note") else ""), "",
             "| scene | " + ("episodes | " if per_scene else "") + " | ".join(TABLE_COLUMNS) + " |",
             "|---|" + "---|" * (len(TABLE_COLUMNS) + per_scene)]
    for sc, row in t["rows"].items():
        lines.append(f"| {sc} | " + (f"{n[sc]} | " if per_scene else "")
                     + " | ".join(f"{row[c]:.2f}" for c in TABLE_COLUMNS) + " |")
    lines += ["", f"Use: `crar eval --policy {where} --scene test1`, or serve it with the API "
                  f"(`CRAR_CHECKPOINT={where}`)."]
    return "\n".join(lines) + "\n"


def _shown_path(path: Path) -> str:
    """`path` as a card shows it: relative to the working directory where it lies under it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _write_model(dest: Path, name: str, src: Path, meta: dict) -> Path:
    """`dest/name`: the weights of checkpoint `src` with `meta` (its card included) and MODEL.md.
    Refuses to replace a model of another profile (a paper-profile export over `models/crar`)."""
    old = dest / name / "meta.json"
    if old.exists():
        was = profile_of(json.loads(old.read_text()).get("config") or {})
        now = profile_of(meta.get("config") or {})
        if was != now:
            raise ValueError(f"{dest / name} holds a {was}-profile model; not replaced by a {now}-profile one "
                             f"(export it elsewhere{', e.g. models/paper' if now == 'paper' else ''})")
    path = ckpt.write_checkpoint(dest, name, ckpt.load_weights(src), meta)
    (path / "MODEL.md").write_text(card_md(meta["card"], _shown_path(path)))
    return path


def export_models(profile: Profile, out: Path, dest: Path, methods: tuple[str, ...]) -> list[Path]:
    """Inference-only copies (weights + metadata, no optimiser state) of each method's shown seed
    (`train.shown_seed`), for `crar eval`, `crar render` and the API out of the box, each with its
    model card (meta.json's `card`, and MODEL.md). Named `<method>` where the profile picks the seed
    on validation, `<method>-s<seed>` otherwise."""

    written = []
    for m in methods:
        seed = shown_seed(out, profile, m)
        src = run_checkpoint(out, profile, m, seed)
        name = m if profile.shown == "validation" else f"{m}-s{seed}"
        meta = ckpt.read_meta(src)
        meta = {k: v for k, v in meta.items() if k not in ("files", "schema", "written_at")}
        meta["exported_from"] = f"{src} ({profile.name} profile, {profile.checkpoint} checkpoint)"
        meta["card"] = {**model_card(profile, out, m, seed, src), "name": name}
        written.append(_write_model(dest, name, src, meta))
    return written


def run_card(run: Path, checkpoint: Path, evals: dict[str, Path], others: tuple[Path, ...] = (),
             note: str = "") -> dict:
    """`model_card` for one run of `crar train` (any run directory with config.json and
    metrics.jsonl, e.g. an archived one) and one of its checkpoints: method, seed and profile
    from the run's config; episodes, env steps, updates and wall time from its last episode
    record; its validations; test rows read from the `crar eval` JSONs in `evals` (scene -> file,
    each row with its own episode count). `others`: the other seeds' runs of the same method and
    profile; the run must have the best validation score among them (best SR, then mean SR, then
    the lowest seed), which is what picks a shipped seed."""
    cfg = json.loads((run / "config.json").read_text())
    method, seed = cfg["variant"]["name"], int(cfg["train"]["seed"])
    profile = profile_of(cfg)
    meta = ckpt.read_meta(checkpoint)
    if meta.get("config_hash") != CRARConfig.from_dict(cfg).hash:
        raise ValueError(f"{checkpoint} is not a checkpoint of the run in {run} (config hash)")
    candidates = {seed: run_validations(run)}
    for o in others:
        oc = json.loads((o / "config.json").read_text())
        if (oc["variant"]["name"], profile_of(oc)) != (method, profile):
            raise ValueError(f"{o} is a {oc['variant']['name']} run of the {profile_of(oc)} profile, "
                             f"not {method} of {profile}")
        if int(oc["train"]["seed"]) in candidates:
            raise ValueError(f"{o}: seed {oc['train']['seed']} twice")
        candidates[int(oc["train"]["seed"])] = run_validations(o)
    pick = max(candidates, key=lambda s: (*score_of(candidates[s]), -s))
    if pick != seed:
        raise ValueError(f"seed {pick} has the best validation score ({score_of(candidates[pick])[0]:.2f}), "
                         f"not seed {seed} ({score_of(candidates[seed])[0]:.2f})")
    vals = candidates[seed]
    best_sr, mean_sr = score_of(vals)
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    last = next(r for r in reversed(records) if "episode" in r and "env_steps" in r)
    rows, episodes, seeds = {}, {}, set()
    for sc, f in evals.items():
        doc = json.loads(Path(f).read_text())
        if doc["scene"] != sc:
            raise ValueError(f"{f} is an evaluation on {doc['scene']!r}, not {sc!r}")
        agg = doc["aggregate"]
        rows[sc] = {c: agg[c] for c in TABLE_COLUMNS}
        episodes[sc] = int(agg["episodes"])
        seeds.add(int(doc["seed"]))
    if len(seeds) > 1:
        raise ValueError(f"the evaluations use different test seeds: {sorted(seeds)}")
    planned = int(cfg["train"]["episodes"])
    return {"method": method, "seed": seed, "profile": profile, "checkpoint": checkpoint.name,
            "checkpoint_episode": meta.get("episode"), "source": _shown_path(checkpoint),
            "episodes": last["episode"], "planned_episodes": planned if last["episode"] < planned else None,
            "env_steps": last["env_steps"], "updates": last["updates"], "training_wall_s": last.get("wall_s"),
            "validation": {"best_sr": best_sr if vals else None, "mean_sr": mean_sr if vals else None,
                           "evaluations": len(vals), "scene": cfg["train"]["eval_scene"],
                           "episodes": cfg["train"]["eval_episodes"]},
            "test": {"episodes": episodes, "seed": seeds.pop() if seeds else 0, "rows": rows},
            "seeds_trained": sorted(candidates), "chosen_by": "validation" if len(candidates) > 1 else "only",
            "commit": _git_commit(), "note": note}


def export_run(run: Path, dest: Path, name: str, evals: dict[str, Path], checkpoint: str = "best",
               others: tuple[Path, ...] = (), note: str = "") -> Path:
    """A shipped model from one `crar train` run, as `export_models` makes them from a
    reproduction: the inference-only copy (weights and metadata, no optimiser state) of the run's
    `checkpoint` as `dest/name`, with its model card (`run_card`) in meta.json and MODEL.md."""
    src = run / "checkpoints" / checkpoint
    card = {**run_card(run, src, evals, others, note), "name": name}
    meta = ckpt.read_meta(src)
    meta = {k: v for k, v in meta.items() if k not in ("files", "schema", "written_at")}
    meta["exported_from"] = f"{card['source']} ({card['profile']} profile, {checkpoint} checkpoint)"
    meta["card"] = card
    return _write_model(dest, name, src, meta)


def archive_checkpoint(src: Path, dest: Path, keep: tuple[str, ...] = ("weights.safetensors",)) -> Path:
    """A copy of a checkpoint with only the files in `keep` (default weights-only: no optimiser
    state, no replay), byte for byte, so the weights' sha256, the evaluations' `policy_id`, stays
    the same."""

    meta = json.loads((src / "meta.json").read_text())
    meta["files"] = {k: v for k, v in meta["files"].items() if k in keep}
    meta["archived_from"] = str(src)
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in meta["files"]:
        shutil.copy2(src / name, tmp / name)
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    ckpt.read_meta(dest)  # verify
    return dest


def archive_run(profile: Profile, out: Path, dest: Path, method: str, seed: int) -> None:
    """One finished run into the archive: its logs and summary, weights-only copies of the
    checkpoints the report evaluates (where the run has them), and its evaluation JSONs."""


    src_dir, dst_dir = run_dir(out, method, seed), run_dir(dest, method, seed)
    dst_dir.mkdir(parents=True, exist_ok=True)
    for name in ("metrics.jsonl", "done.json", "config.json"):
        shutil.copy2(src_dir / name, dst_dir / name)
    if profile.archive_checkpoints:
        kept = set()
        for which in {profile.checkpoint, profile.also_checkpoint} - {""}:
            try:
                src = run_checkpoint(out, profile, method, seed, which)
            except FileNotFoundError:
                continue  # already an archive without it
            kept.add(src.name)
            if src.resolve() != (dst_dir / "checkpoints" / src.name).resolve():
                archive_checkpoint(src, dst_dir / "checkpoints" / src.name)
        for p in ckpt.list_checkpoints(dst_dir / "checkpoints") if kept else []:
            if p.name not in kept:  # an earlier snapshot of the then unfinished run
                shutil.rmtree(p)
    labels = [f"{method}-s{seed}"] + ([also_label(method, seed, profile)] if profile.also_checkpoint else [])
    for label in labels:
        for sc in profile.scenes_for(method):
            f = result_path(out, label, sc)
            if f.exists() and f.resolve() != result_path(dest, label, sc).resolve():
                result_path(dest, label, sc).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, result_path(dest, label, sc))


def archive(profile: Profile, out: Path, dest: Path) -> Path:
    """Copy what the report is made from (training logs, run summaries, evaluation JSONs, Table II;
    for a profile with `archive_checkpoints`, weights-only copies of the evaluated checkpoints),
    without optimiser state or replay, so that `crar reproduce --stage report --out <dest>`
    rebuilds the tables and figures on a fresh clone (without archived checkpoints, figures drive
    the exported `models/paper/`)."""


    for m, s in profile.jobs():
        archive_run(profile, out, dest, m, s)
    for sc in profile.eval_scenes:
        target = result_path(dest, ORCA, sc)
        target.parent.mkdir(parents=True, exist_ok=True)
        if result_path(out, ORCA, sc).resolve() != target.resolve():
            shutil.copy2(result_path(out, ORCA, sc), target)
    if (out / "overhead.json").exists() and (out / "overhead.json").resolve() != (dest / "overhead.json").resolve():
        shutil.copy2(out / "overhead.json", dest / "overhead.json")
    return dest


def snapshot_unfinished(profile: Profile, out: Path, dest: Path) -> list[str]:
    """Unfinished runs into the archive, so that a later invocation, on a fresh clone or another
    machine, continues them (a machine's processes and files may not outlast it): the newest checkpoint with its trainer state (networks,
    optimisers, counters, about 4 MB) but without the replay (hundreds of MB), the `best`
    checkpoint weights-only, the log and config. A run resumed from it refills its replay with
    the current policy first; those refill episodes are not counted (`LocalTrainer.refilling`).
    A run that finished training but is not in the archive yet (the machine went away during its
    evaluation) is archived as finished, without evaluations: the next invocation's `--done-only`
    evaluates it. Returns the checkpoints written."""


    written = []
    for m, s in profile.jobs():
        src_dir = run_dir(out, m, s)
        if is_done(out, profile, m, s):
            if not (run_dir(dest, m, s) / "done.json").exists():
                archive_run(profile, out, dest, m, s)
                written.append(f"{m}-s{s} (finished, not evaluated yet)")
            continue
        if not (src_dir / "checkpoints").is_dir():
            continue
        newest = ckpt.latest_valid(src_dir / "checkpoints")
        if newest is None:
            continue
        dst_dir = run_dir(dest, m, s)
        old = ckpt.list_checkpoints(dst_dir / "checkpoints") if (dst_dir / "checkpoints").is_dir() else []
        dst_dir.mkdir(parents=True, exist_ok=True)
        archive_checkpoint(newest, dst_dir / "checkpoints" / newest.name, ("weights.safetensors", "trainer.pt"))
        for p in old:  # only the newest state is kept
            if p.name not in (newest.name, "best"):
                shutil.rmtree(p)
        if (src_dir / "checkpoints" / "best" / "meta.json").exists():
            archive_checkpoint(src_dir / "checkpoints" / "best", dst_dir / "checkpoints" / "best")
        for name in ("metrics.jsonl", "config.json"):
            shutil.copy2(src_dir / name, dst_dir / name)
        written.append(f"{m}-s{s}/{newest.name}")
    return written


def import_archive(profile: Profile, archive_dir: Path, out: Path) -> list[tuple[str, int]]:
    """Runs in an archive (an earlier invocation's, committed) that `out` lacks or has less of,
    copied into `out`: finished ones, so that training skips them and evaluation keeps their
    results; unfinished ones (`snapshot_unfinished`), so that training continues them. Returns them."""


    def newest(d: Path) -> str:
        found = ckpt.list_checkpoints(d / "checkpoints") if (d / "checkpoints").is_dir() else []
        names = [p.name for p in found if p.name.startswith("ckpt-")]
        return max(names, default="")

    got = []
    for m, s in profile.jobs():
        src, dst = run_dir(archive_dir, m, s), run_dir(out, m, s)
        if is_done(out, profile, m, s) or not src.is_dir():
            continue
        if not is_done(archive_dir, profile, m, s) and (not newest(src) or newest(src) <= newest(dst)):
            continue  # nothing newer there than here
        shutil.rmtree(dst, ignore_errors=True)
        shutil.copytree(src, dst)
        got.append((m, s))
    for label, _ in result_labels(profile):
        src = archive_dir / "eval" / label
        if src.is_dir() and not (out / "eval" / label).exists():
            shutil.copytree(src, out / "eval" / label)
    return got


def commit_archive(dest: Path, message: str) -> bool:
    """`git add` + `git commit` of the archive directory alone (other staged work untouched);
    False (logged) where it is not in a git work tree or git fails."""

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(dest), *args], capture_output=True, text=True)

    if git("rev-parse", "--show-toplevel").returncode != 0:
        log.warning("archive %s is not in a git work tree: not committed", dest)
        return False

    def failed(args: tuple[str, ...], r: subprocess.CompletedProcess) -> bool:
        log.warning("git %s failed: %s", " ".join(args), (r.stderr or r.stdout).strip())
        return False

    add = ("add", "--", ".")
    if (r := git(*add)).returncode != 0:
        return failed(add, r)
    staged = ("diff", "--cached", "--quiet", "--", ".")  # 0: nothing staged under the archive, 1: something
    if (r := git(*staged)).returncode == 0:  # git commit would fail here whenever work elsewhere is unstaged
        log.info("archive %s unchanged: nothing to commit", dest)
        return True
    if r.returncode != 1:
        return failed(staged, r)
    commit = ("commit", "-q", "-m", message, "--", ".")
    if (r := git(*commit)).returncode != 0:
        return failed(commit, r)
    log.info("committed %s: %s", dest, message)
    return True


def reproduce(profile: Profile, out: Path, report: Path, stages: tuple[str, ...] = STAGES, progress: bool = True,
              remeasure: bool = False, models: Path = PAPER_MODELS, archive_to: Path | None = None,
              commit: bool = False) -> Path | None:
    """Run the stages; `models` is where figures find exported policies when `out` is an archive.
    With `archive_to`, runs finished there are imported first, and each run that finishes
    training is evaluated and archived at once (and committed with `commit`), so that an
    interruption loses no finished run."""
    with DirLock(out, "crar reproduce"):
        return _reproduce(profile, out, report, stages, progress, remeasure, models, archive_to, commit)


def _reproduce(profile: Profile, out: Path, report: Path, stages: tuple[str, ...], progress: bool, remeasure: bool,
               models: Path, archive_to: Path | None = None, commit: bool = False) -> Path | None:

    t0 = time.perf_counter()
    on_done = None
    if archive_to is not None and archive_to.resolve() != out.resolve():
        got = import_archive(profile, archive_to, out)
        if got:
            log.info("imported %d finished runs from %s: %s", len(got), archive_to,
                     ", ".join(f"{m}-s{s}" for m, s in got))

        def on_done(m: str, s: int) -> None:  # evaluate, archive and commit one finished run
            one = replace(profile, seeds={m: (s,)}, workers=1)
            evaluate_all(one, out, progress=False)
            archive_run(profile, out, archive_to, m, s)
            archive(replace(profile, seeds={}), out, archive_to)  # ORCA's evaluations (and Table II, if measured)
            if commit:
                commit_archive(archive_to, f"reproduce ({profile.name}): {m} seed {s} trained, evaluated, archived")
    if "train" in stages:
        train_all(profile, out, progress, on_done=on_done)
        log.info("train stage done after %.0f s", time.perf_counter() - t0)
    if "eval" in stages:
        evaluate_all(profile, out, progress)
        log.info("eval stage done after %.0f s", time.perf_counter() - t0)
    if "overhead" in stages or "report" in stages:
        overhead = measure_table2(profile, out, again=remeasure and "overhead" in stages)
    if "report" not in stages:
        return None
    results = load_results(out, profile)
    fig_dir = report.parent / "figures" / f"repro-{profile.name}"
    figs = {"fig6": figure6(out, profile, fig_dir / "fig6_training_reward.png"),
            "fig7": figure7(out, profile, fig_dir / "fig7_trajectories.png", models),
            "fig8": figure8(results, profile, fig_dir / "fig8_curvature_safety.png",
                            "test2" if "test2" in profile.eval_scenes else profile.eval_scenes[-1])}
    if "crar" in profile.seeds or "td3" in profile.seeds:
        figs["walltime"] = figure_walltime(out, profile, fig_dir / "walltime_sr.png")
    if "crar" in profile.seeds:
        figs["fig4"] = figure4(out, profile, fig_dir / "fig4_risk_map.png", models)
    path = write_report(report, out, profile, results, overhead, figs)
    log.info("wrote %s after %.0f s", path, time.perf_counter() - t0)
    return path
