"""`crar reproduce`: train -> evaluate -> Table II -> figures -> results.md, each stage resumable.

    crar reproduce                      # the full profile (about 2 h here), report in docs/results.md
    crar reproduce --quick              # the whole pipeline on a toy budget (a few minutes)
    crar reproduce --stage report       # only regenerate figures and tables from saved runs

Training and evaluation skip what is already done (a run's done.json, an evaluation JSON with the
same checkpoint hash), and a stopped training run continues from its last checkpoint, so the
command can be stopped and started again across sessions.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

from crar_common.reproduce.evaluate import evaluate_all, load_results, run_checkpoint
from crar_common.reproduce.figures import figure4, figure6, figure7, figure8, figure_walltime
from crar_common.reproduce.profiles import Profile
from crar_common.reproduce.report import write_report
from crar_common.reproduce.train import run_config, train_all
from crar_common.training import checkpoint as ckpt
from crar_common.training.dirlock import DirLock

log = logging.getLogger(__name__)
STAGES = ("train", "eval", "overhead", "report")


def measure_table2(profile: Profile, out: Path, again: bool = False, threads: int = 2) -> dict:
    """Table II, measured once and stored in <out>/overhead.json (again=True measures anew)."""
    f = out / "overhead.json"
    if f.exists() and not again:
        return json.loads(f.read_text())
    import torch

    from crar_common.overhead import measure_overhead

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
    from crar_common.metrics import TABLE_COLUMNS
    from crar_common.reproduce.evaluate import result_path
    from crar_common.reproduce.report import _git_commit
    from crar_common.reproduce.train import run_dir, validation_score, validations

    done = json.loads((run_dir(out, method, seed) / "done.json").read_text())
    vals = validations(out, method, seed)
    best_sr, mean_sr = validation_score(out, method, seed)
    wall = [json.loads(line).get("wall_s") for line in (run_dir(out, method, seed) / "metrics.jsonl").open()
            if line.startswith('{"episode"')]
    test = {}
    for sc in profile.scenes_for(method):
        f = result_path(out, f"{method}-s{seed}", sc)
        if f.exists():
            agg = json.loads(f.read_text())["aggregate"]
            test[sc] = {c: agg[c] for c in TABLE_COLUMNS}
    return {"method": method, "seed": seed, "profile": profile.name, "checkpoint": profile.checkpoint,
            "source": str(source), "episodes": done["episodes"], "env_steps": done["env_steps"],
            "updates": done["updates"], "training_wall_s": next((w for w in reversed(wall) if w is not None), None),
            "validation": {"best_sr": best_sr if vals else None, "mean_sr": mean_sr if vals else None,
                           "evaluations": len(vals), "scene": run_config(profile, method, seed).train.eval_scene},
            "test": {"episodes": profile.eval_episodes, "seed": profile.eval_seed, "rows": test},
            "seeds_trained": list(profile.seeds[method]), "chosen_by": profile.shown, "commit": _git_commit()}


def card_md(card: dict) -> str:
    from crar_common.metrics import TABLE_COLUMNS

    v, t = card["validation"], card["test"]
    lines = [f"# Model `{card['method']}` (seed {card['seed']})", "",
             f"- method **{card['method']}**, training seed {card['seed']} of {card['seeds_trained']} "
             f"(chosen by {'the best validation score' if card['chosen_by'] == 'validation' else 'its first seed'}; "
             "never on the test seeds)",
             f"- {card['episodes']} training episodes, {card['env_steps']:,} env steps, {card['updates']:,} learner "
             f"updates, {(card['training_wall_s'] or 0) / 3600:.2f} h of training wall time",
             f"- checkpoint: `{card['checkpoint']}` of the run ({card['source']}), profile `{card['profile']}`",
             "- validation: " + (f"best SR {v['best_sr']:.2f}, mean SR {v['mean_sr']:.2f} over {v['evaluations']} "
                                 f"validations on {v['scene']}" if v["evaluations"] else "none"),
             f"- commit {card['commit']}", "",
             f"Test rows ({t['episodes']} episodes per scene, test seed {t['seed']}):", "",
             "| scene | " + " | ".join(TABLE_COLUMNS) + " |", "|---|" + "---|" * len(TABLE_COLUMNS)]
    for sc, row in t["rows"].items():
        lines.append(f"| {sc} | " + " | ".join(f"{row[c]:.2f}" for c in TABLE_COLUMNS) + " |")
    lines += ["", f"Use: `crar eval --policy models/{card['name']} --scene test1`, or serve it with the API "
                  f"(`CRAR_POLICY=models/{card['name']}`)."]
    return "\n".join(lines) + "\n"


def export_models(profile: Profile, out: Path, dest: Path, methods: tuple[str, ...]) -> list[Path]:
    """Inference-only copies (weights + metadata, no optimiser state) of each method's shown seed
    (`train.shown_seed`), for `crar eval`, `crar render` and the API out of the box, each with its
    model card (meta.json's `card`, and MODEL.md). Named `<method>` where the profile picks the seed
    on validation, `<method>-s<seed>` otherwise."""
    from crar_common.reproduce.train import shown_seed

    written = []
    for m in methods:
        seed = shown_seed(out, profile, m)
        src = run_checkpoint(out, profile, m, seed)
        name = m if profile.shown == "validation" else f"{m}-s{seed}"
        meta = ckpt.read_meta(src)
        meta = {k: v for k, v in meta.items() if k not in ("files", "schema", "written_at")}
        meta["exported_from"] = f"{src} ({profile.name} profile, {profile.checkpoint} checkpoint)"
        meta["card"] = {**model_card(profile, out, m, seed, src), "name": name}
        path = ckpt.write_checkpoint(dest, name, ckpt.load_weights(src), meta)
        (path / "MODEL.md").write_text(card_md(meta["card"]))
        written.append(path)
    return written


def archive(profile: Profile, out: Path, dest: Path) -> Path:
    """Copy what the report is made from (training logs, run summaries, evaluation JSONs, Table II),
    without checkpoints or replay, so that `crar reproduce --stage report --out <dest>` rebuilds
    the tables and figures on a fresh clone (figures drive the exported `models/<method>-s0`)."""
    import shutil

    from crar_common.reproduce.evaluate import result_labels, result_path
    from crar_common.reproduce.train import run_dir

    for m, s in profile.jobs():
        for name in ("metrics.jsonl", "done.json", "config.json"):
            src = run_dir(out, m, s) / name
            (run_dir(dest, m, s)).mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, run_dir(dest, m, s) / name)
    for label, m in result_labels(profile):
        for sc in profile.scenes_for(m):
            target = result_path(dest, label, sc)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(result_path(out, label, sc), target)
    shutil.copy2(out / "overhead.json", dest / "overhead.json")
    return dest


def reproduce(profile: Profile, out: Path, report: Path, stages: tuple[str, ...] = STAGES, progress: bool = True,
              remeasure: bool = False, models: Path = Path("models")) -> Path | None:
    """Run the stages; `models` is where figures find exported policies when `out` is an archive."""
    with DirLock(out, "crar reproduce"):
        return _reproduce(profile, out, report, stages, progress, remeasure, models)


def _reproduce(profile: Profile, out: Path, report: Path, stages: tuple[str, ...], progress: bool, remeasure: bool,
               models: Path) -> Path | None:
    t0 = time.perf_counter()
    if "train" in stages:
        train_all(profile, out, progress)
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
