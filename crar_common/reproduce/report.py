"""Stage 4 of a reproduction: docs/results.md, every number taken from the saved runs and evaluations."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from crar_common.metrics import TABLE_COLUMNS
from crar_common.overhead import PAPER_TABLE_II, TABLE_II_COLUMNS
from crar_common.reproduce.evaluate import ORCA, also_label
from crar_common.reproduce.figures import LABELS
from crar_common.reproduce.paper import PAPER
from crar_common.reproduce.profiles import ALL_METHODS, PROFILES, Profile
from crar_common.reproduce.train import run_config, run_dir, validations

TABLES = {  # table -> (scenes, methods in the paper's row order)
    "III": (("test1", "test2"), (ORCA, "ddpg", "td3", "sesn", "o-td3", "crar")),
    "IV": (("test1", "test2"), ("ddpg", "td3", "crar-rc", "crar-rs", "crar-sc", "crar-d", "crar")),
    "V": (("density0", "density5", "density10"), (ORCA, "ddpg", "td3", "sesn", "o-td3", "crar")),
}
SCENE_TITLES = {"test1": "Test Environment 1 (5 pedestrians and 10 obstacles)",
                "test2": "Test Environment 2 (10 pedestrians and 20 obstacles)",
                "density0": "0 pedestrians and 20 obstacles", "density5": "5 pedestrians and 20 obstacles",
                "density10": "10 pedestrians and 20 obstacles"}


def seed_stats(results: dict, profile: Profile, method: str, scene: str) -> dict[str, tuple[float, float, int]]:
    """Metric -> (mean over seeds, sample std over seeds (nan for one seed), number of seeds)."""
    labels = [ORCA] if method == ORCA else [f"{method}-s{s}" for s in profile.seeds[method]]
    out = {}
    for c in TABLE_COLUMNS:
        vals = np.array([results[(lb, scene)]["aggregate"][c] for lb in labels], dtype=float)
        vals = vals[~np.isnan(vals)]
        mean = float(vals.mean()) if len(vals) else math.nan
        std = float(vals.std(ddof=1)) if len(vals) > 1 else math.nan
        out[c] = (mean, std, len(labels))
    return out


def _cell(mean: float, std: float, paper: float | None) -> str:
    s = "n/a" if math.isnan(mean) else f"{mean:.2f}"
    if not math.isnan(std):
        s += f" ± {std:.2f}"
    if paper is not None:
        s += f" ({paper:.2f})"
    return s


def table_md(results: dict, profile: Profile, table: str, scene: str) -> str:
    _, methods = TABLES[table]
    paper = PAPER.get((table, scene), {})
    head = "| method | seeds | " + " | ".join(c.replace("rho_", "ρ") for c in TABLE_COLUMNS) + " |"
    rows = [head, "|" + "---|" * (len(TABLE_COLUMNS) + 2)]
    for m in methods:
        if m != ORCA and m not in profile.seeds:
            continue
        st = seed_stats(results, profile, m, scene)
        p = paper.get(m)
        cells = [_cell(*st[c][:2], p[i] if p else None) for i, c in enumerate(TABLE_COLUMNS)]
        n = "-" if m == ORCA else str(st["SR"][2])
        rows.append(f"| {LABELS[m]} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def per_seed_sr(results: dict, profile: Profile, scenes: tuple[str, ...]) -> str:
    rows = ["| method | " + " | ".join(scenes) + " |", "|---|" + "---|" * len(scenes)]
    for m in profile.methods:
        cells = [", ".join(f"{results[(f'{m}-s{s}', sc)]['aggregate']['SR']:.2f}" for s in profile.seeds[m])
                 if sc in profile.scenes_for(m) else "not evaluated" for sc in scenes]
        rows.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def hit_kind(name: str | None) -> str:
    """What a collision hit, from the entity name the env reports (`World.clearance`)."""
    name = name or ""
    if name.startswith("pedestrian"):
        return "pedestrian"
    if name.startswith("mover"):
        return "moving obstacle"
    if name.startswith("wall"):
        return "wall"
    return "static obstacle"


HIT_KINDS = ("pedestrian", "moving obstacle", "static obstacle", "wall")


def collisions_md(results: dict, profile: Profile, scenes: tuple[str, ...]) -> str:
    """Collisions by what was hit, all seeds of a method pooled: where the crashes come from."""
    rows = ["| method | scene | collisions | " + " | ".join(HIT_KINDS) + " |", "|---|---|---|" + "---|" * len(HIT_KINDS)]
    for m in (ORCA, *profile.methods):
        labels = [ORCA] if m == ORCA else [f"{m}-s{s}" for s in profile.seeds[m]]
        for sc in scenes:
            hits = [hit_kind(e.get("hit")) for lb in labels for e in results[(lb, sc)]["episodes"]
                    if e["outcome"] == "collision"]
            n = len(labels) * profile.eval_episodes
            rows.append(f"| {LABELS[m]} | {sc} | {len(hits)} of {n} | "
                        + " | ".join(str(hits.count(k)) for k in HIT_KINDS) + " |")
    return "\n".join(rows)


def training_episodes(out: Path, method: str, seed: int) -> list[dict]:
    """A run's training-episode records in episode order (the last record of an episode logged
    twice, as after a resume; no refill or validation records)."""
    eps = {}
    for line in (run_dir(out, method, seed) / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        if "success_rate_20" in r and "episode" in r:
            eps[r["episode"]] = r
    return [eps[e] for e in sorted(eps)]


def first_episode_at(out: Path, method: str, seed: int, level: float = 0.9) -> int | None:
    """First episode (>= 20) at which the 20-episode training success rate reaches `level`."""
    return next((r["episode"] for r in training_episodes(out, method, seed)
                 if r["episode"] >= 20 and r["success_rate_20"] >= level), None)


def convergence(out: Path, profile: Profile, level: float = 0.9) -> str:
    """First episode at which the 20-episode training success rate reaches `level`, per seed."""
    rows = [f"| method | episode where 20-episode training SR first >= {level:.1f}, per seed | final 20-episode "
            "training SR | risk correction at the end (k_eta gate) |", "|---|---|---|---|"]
    for m in profile.methods:
        firsts, finals, corr = [], [], []
        for s in profile.seeds[m]:
            ordered = training_episodes(out, m, s)
            hit = first_episode_at(out, m, s, level)
            firsts.append("never" if hit is None else str(hit))
            finals.append(f"{ordered[-1]['success_rate_20']:.2f}" if ordered else "-")
            corr.append("on" if ordered and ordered[-1]["correction_on"] else "off")
        rows.append(f"| {LABELS[m]} | {', '.join(firsts)} | {', '.join(finals)} | {', '.join(corr)} |")
    return "\n".join(rows)


def switch_off_episode(out: Path, method: str, seed: int) -> int | None:
    """The first training episode after which the k_eta gate kept the correction off to the end of
    the run (None: still on at the end, or a variant without correction)."""
    on: dict[int, bool] = {}
    for line in (run_dir(out, method, seed) / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        if "episode" in r and "correction_on" in r and not r.get("refill"):
            on[r["episode"]] = r["correction_on"]
    eps = sorted(on)
    if not eps or on[eps[-1]]:
        return None
    last_on = max((e for e in eps if on[e]), default=0)
    return last_on + 1


def k_eta_md(out: Path, profile: Profile) -> str:
    rows = ["| run | episode at which the k_eta gate switched the correction off (paper: about 100) |", "|---|---|"]
    for m in profile.methods:
        if not run_config(profile, m, 0).variant.correction:
            continue
        for s in profile.seeds[m]:
            e = switch_off_episode(out, m, s)
            rows.append(f"| {LABELS[m]} seed {s} | {'still on at the end' if e is None else e} |")
    return "\n".join(rows)


def convergence_summary(out: Path, profile: Profile, level: float = 0.9) -> str:
    """Mean and spread over seeds of the first episode at `level` (seeds that never reach it counted apart)."""
    rows = [f"| method | first episode at training SR >= {level:.1f}: mean ± std (min-max) | seeds that reached it |",
            "|---|---|---|"]
    for m in profile.methods:
        hits = [first_episode_at(out, m, s, level) for s in profile.seeds[m]]
        got = np.array([h for h in hits if h is not None], dtype=float)
        if len(got):
            spread = f" ± {got.std(ddof=1):.0f}" if len(got) > 1 else ""
            cell = f"{got.mean():.0f}{spread} ({got.min():.0f}-{got.max():.0f})"
        else:
            cell = "never"
        rows.append(f"| {LABELS[m]} | {cell} | {len(got)} of {len(hits)} |")
    return "\n".join(rows)


def train_vs_validation(out: Path, method: str, seed: int, after: int) -> tuple[float, float] | None:
    """(training-scene SR, validation SR) of one run over its episodes after `after`: the share
    of training episodes that succeeded and the mean SR of the validations made in that span."""
    tr = [r["outcome"] == "success" for r in training_episodes(out, method, seed) if r["episode"] > after]
    va = [v["SR"] for v in validations(out, method, seed) if v["episode"] > after]
    return (float(np.mean(tr)), float(np.mean(va))) if tr and va else None


def generalisation_md(out: Path, profile: Profile) -> str:
    """The training hall against the validation scene (test1, seeds 1000+) after the first quarter
    of training: how much of what a policy does in the hall carries over to a test scene."""
    after = profile.episodes // 4
    rows = [f"| method | training-scene SR, episodes {after + 1}-{profile.episodes}, per seed | validation SR (test1), "
            "same episodes, per seed | gap, mean over seeds |", "|---|---|---|---|"]
    for m in profile.methods:
        got = [train_vs_validation(out, m, s, after) for s in profile.seeds[m]]
        got = [g for g in got if g is not None]
        if not got:
            continue
        gap = np.mean([t - v for t, v in got])
        rows.append(f"| {LABELS[m]} | {', '.join(f'{t:.2f}' for t, _ in got)} | "
                    f"{', '.join(f'{v:.2f}' for _, v in got)} | {gap:+.2f} |")
    return "\n".join(rows)


def checkpoints_md(results: dict, profile: Profile) -> str:
    """SR of each run's tables checkpoint beside its other checkpoint, per scene."""

    a, b = profile.checkpoint, profile.also_checkpoint
    rows = ["| run | " + " | ".join(f"{sc} {a} / {b}" for sc in profile.eval_scenes) + " |",
            "|---|" + "---|" * len(profile.eval_scenes)]
    for m, s in sorted(profile.jobs(), key=lambda j: (ALL_METHODS.index(j[0]), j[1])):
        cells = []
        for sc in profile.eval_scenes:
            if sc not in profile.scenes_for(m):
                cells.append("-")
                continue
            x = results[(f"{m}-s{s}", sc)]["aggregate"]["SR"]
            y = results[(also_label(m, s, profile), sc)]["aggregate"]["SR"]
            cells.append(f"{x:.2f} / {y:.2f}")
        rows.append(f"| {LABELS[m]} seed {s} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _mean_sr(results: dict, profile: Profile, method: str, scene: str) -> float | None:
    if method != ORCA and (method not in profile.seeds or scene not in profile.scenes_for(method)):
        return None
    if scene not in profile.eval_scenes:
        return None
    return seed_stats(results, profile, method, scene)["SR"][0]


def targets_md(results: dict, profile: Profile) -> str:
    """Each target set for the reproduction at the paper's budget (CRAR's SR against the paper's and
    our aim, the CRAR > TD3 > DDPG order, CRAR above ORCA), reached or missed, from the numbers
    above (the reasons for a miss are measured and written in the findings)."""
    def sr(m, sc):
        return _mean_sr(results, profile, m, sc)

    def mark(ok):
        return "n/a (not trained yet)" if ok is None else ("**reached**" if ok else "**missed**")

    def fmt(x):
        return "-" if x is None else f"{x:.2f}"

    lines = []
    for sc, paper, ours in (("test1", 0.95, 0.97), ("test2", 0.79, 0.90)):
        x = sr("crar", sc)
        lines.append(f"- CRAR SR on {sc} ≥ {paper:.2f} (paper): {fmt(x)}: {mark(None if x is None else x >= paper)}; "
                     f"our aim {ours:.2f}: {mark(None if x is None else x >= ours)}")
    for sc in ("test1", "test2"):
        c, t, d = sr("crar", sc), sr("td3", sc), sr("ddpg", sc)
        ok = None if None in (c, t, d) else (c > t > d)
        lines.append(f"- ordering CRAR > TD3 > DDPG on {sc}: {fmt(c)} / {fmt(t)} / {fmt(d)}: {mark(ok)}")
    for sc in ("test2", "density0", "density5", "density10"):
        c, o = sr("crar", sc), sr(ORCA, sc)
        ok = None if None in (c, o) else c > o
        lines.append(f"- CRAR above ORCA on {sc}: {fmt(c)} vs {fmt(o)}: {mark(ok)}")
    return "\n".join(lines)


def progress_md(out: Path, profile: Profile) -> str:
    """Which runs of the planned profile this report covers (all, or the finished ones so far)."""

    planned = PROFILES.get(profile.name, profile).jobs()
    have = set(profile.jobs())
    missing = [f"{m}-s{s}" for m, s in planned if (m, s) not in have]
    if not missing:
        return f"All {len(planned)} planned runs of the profile are finished and reported."
    return (f"**{len(have)} of the profile's {len(planned)} runs are finished; this report covers those.** "
            f"Not yet trained (they continue with the same command, in this order): {', '.join(missing)}. "
            "Tables list the number of seeds per method.")


def training_wall_s(out: Path, method: str, seed: int) -> float | None:
    """A finished run's training wall time over all its segments: the last episode record's
    ``wall_s`` (carried across resumes), else, for a run trained in one piece, its done.json's."""
    d = run_dir(out, method, seed)
    wall = [json.loads(line).get("wall_s") for line in (d / "metrics.jsonl").open()
            if line.startswith('{"episode"')]
    wall_s = next((w for w in reversed(wall) if w is not None), None)
    if wall_s is None:
        done = json.loads((d / "done.json").read_text())
        if not done.get("resumed_from_episode"):
            wall_s = done.get("wall_s")
    return wall_s


def budget_md(out: Path, profile: Profile) -> str:
    cfg = run_config(profile, *profile.jobs()[0])
    t, td3 = cfg.train, cfg.td3
    done = [json.loads((run_dir(out, m, s) / "done.json").read_text()) for m, s in profile.jobs()]
    totals = {(m, s): training_wall_s(out, m, s) for m, s in profile.jobs()}
    wall = sum(w if w is not None else d["wall_s"] for d, w in zip(done, totals.values(), strict=True))
    steps = sum(d["env_steps"] for d in done)
    lines = [
        f"- episodes per run **{t.episodes}** (paper: 1,000), update-to-data ratio **{t.utd}**, TD3 batch "
        f"**{td3.batch_size}**, predictor batch {cfg.predictor.batch_size}, hidden layers **{list(td3.hidden)}**, "
        f"replay {t.replay_capacity:,}, {t.warmup_steps} uniform-random warm-up steps, updates from "
        f"{t.learning_starts} transitions, exploration std {td3.explore_std}, {t.torch_threads} torch thread per run, "
        f"{profile.workers} runs side by side.",
        "- Identical for every method: only `VariantConfig` differs (`crar_common/run_config.py`).",
        (f"- Validation every {t.eval_every} episodes on {t.eval_episodes} episodes of {t.eval_scene} with seeds "
         f"{t.eval_seed}+ (never the test seeds) picks each run's `best` checkpoint. " if t.eval_every else "- ")
        + f"The tables evaluate the **{profile.checkpoint}** checkpoint of each run, on {profile.eval_episodes} "
          f"episodes per scene with test seed {profile.eval_seed}.",
        f"- Measured: {len(done)} runs, {steps:,} env steps, {wall / 3600:.2f} h of training time in all, "
        f"every segment of a resumed run counted (about {wall / 3600 / profile.workers:.2f} h of wall time at "
        f"{profile.workers} side by side). The last segment's columns cover the segment that finished a "
        "resumed run only.",
        "",
        "| run | episodes | env steps | learner updates | training wall s (all segments) | last segment: wall s "
        "| last segment: env steps/s | resumed from episode |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in done:
        w = totals[(d["method"], d["seed"])]
        lines.append(f"| {d['method']}-s{d['seed']} | {d['episodes']} | {d['env_steps']:,} | {d['updates']:,} | "
                     f"{'-' if w is None else format(w, '.0f')} | {d['wall_s']:.0f} | {d['steps_per_s']:.0f} | "
                     f"{d['resumed_from_episode'] or '-'} |")
    return "\n".join(lines)


def table2_md(overhead: dict) -> str:
    med = overhead["ms"]
    pc, pt = PAPER_TABLE_II["crar"], PAPER_TABLE_II["td3"]
    total = sum(med[c] for c in TABLE_II_COLUMNS)
    rows = ["| | " + " | ".join(TABLE_II_COLUMNS) + " |", "|---|" + "---|" * len(TABLE_II_COLUMNS),
            "| ours, ms | " + " | ".join(f"{med[c]:.3f}" for c in TABLE_II_COLUMNS) + " |",
            "| ours, % | " + " | ".join(f"{100 * med[c] / total:.2f}" for c in TABLE_II_COLUMNS) + " |",
            "| paper CRAR, ms | " + " | ".join(f"{pc[c]:.2f}" for c in TABLE_II_COLUMNS) + " |",
            "| paper TD3, ms | " + " | ".join(f"{pt[c]:.2f}" if c in pt else "—" for c in TABLE_II_COLUMNS) + " |"]
    return "\n".join(rows) + (
        f"\n\nRisk modules per control step (RC + RP + RMC): **{med['RC'] + med['RP'] + med['RMC']:.3f} ms**; "
        f"one learner update (DT + PNT): **{med['DT'] + med['PNT']:.2f} ms**. Measured with "
        f"{overhead['threads']} torch threads on {overhead['cpu']}, medians over {overhead['steps']} control steps "
        f"and {overhead['updates']} updates, by the overhead stage after training and evaluation (1-minute load "
        f"average just before: {overhead.get('load_before', float('nan')):.2f}). A TD3 run has the same AE and DT "
        f"and none of RC, RP, RMC, PNT.")


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_report(dest: Path, out: Path, profile: Profile, results: dict, overhead: dict,
                 figures: dict[str, Path]) -> Path:
    rel = {k: os.path.relpath(v, dest.parent) for k, v in figures.items()}
    approx = [m for m in ("sesn", "o-td3") if m in profile.seeds]
    parts = [
        f"# Reproduction results (profile `{profile.name}`)",
        "",
        f"Generated by `crar reproduce --profile {profile.name}` from the runs in `{out}` on "
        f"{_dt.date.today().isoformat()}, commit {_git_commit()}, {platform.machine()} with {os.cpu_count()} CPU "
        f"cores. Every number below is read from the saved runs and evaluations; `crar reproduce --stage report` "
        f"regenerates this file, the figures and the tables from them without retraining (on a fresh clone: "
        + (f"`crar reproduce --profile {profile.name} --out docs/results-data/{profile.name} --done-only --stage "
           f"report --report docs/results-{profile.name}.md`, from the archive alone, its weights-only checkpoints "
           f"included). " if profile.archive_checkpoints else
           "`crar reproduce --stage report --out docs/results-data`, the archived logs and evaluations plus the "
           "exported `models/paper/`). ")
        + "Cells are **mean ± sample std over "
        "training seeds (paper's value)**; methods with one seed have no spread. ρ metrics are over successful "
        "episodes (docs/METRICS.md)."
        + ("".join(f" {LABELS[m]} is a labelled approximation: {run_config(profile, m, 0).variant.approximation}."
                   for m in approx)),
        "",
        progress_md(out, profile),
        "",
        "## Targets",
        "",
        targets_md(results, profile),
        "",
        "## Budget",
        "",
        budget_md(out, profile),
        "",
        "## Convergence on the training scene",
        "",
        convergence(out, profile),
        "",
        convergence_summary(out, profile),
        "",
        "The training hall against the validation scene after the first quarter of training (training "
        "episodes run with exploration noise; validations are noise-free):",
        "",
        generalisation_md(out, profile),
        "",
        "## The k_eta gate",
        "",
        k_eta_md(out, profile),
        "",
        "## Table II: per-step overhead",
        "",
        table2_md(overhead),
    ]
    for table, title in (("III", "navigation results with different policies"), ("IV", "ablation study"),
                         ("V", "results across crowd densities")):
        scenes, _ = TABLES[table]
        parts += ["", f"## Table {table}: {title}"]
        for i, sc in enumerate(scenes):
            if sc not in profile.eval_scenes:
                continue
            parts += ["", f"### ({'abc'[i]}) {SCENE_TITLES.get(sc, sc)}", "", table_md(results, profile, table, sc)]
    parts += ["", "## Success rate of every run", "",
              per_seed_sr(results, profile, profile.eval_scenes), "",
              *([f"## The {profile.checkpoint} and the {profile.also_checkpoint} checkpoint of every run", "",
                 f"SR of the checkpoint the tables use ({profile.checkpoint}) / the other ({profile.also_checkpoint}),"
                 f" same test episodes.", "", checkpoints_md(results, profile), ""]
                if profile.also_checkpoint else []),
              "ORCA: " + ", ".join(f"{sc} {results[(ORCA, sc)]['aggregate']['SR']:.2f}" for sc in profile.eval_scenes),
              "", "## Collisions by what was hit", "",
              collisions_md(results, profile, tuple(sc for sc in ("test1", "test2") if sc in profile.eval_scenes)),
              "", "## Figures", ""]
    captions = {"fig4": "Fig. 4: local top view and risk-score heatmap with the corrected path's cells (seed-0 CRAR "
                        "policy, test env 2, step 40)",
                "fig6": "Fig. 6: training reward per episode, mean over seeds, min-max band",
                "fig7": "Fig. 7: trajectories of every method in one episode of the 10-pedestrian / 20-obstacle scene",
                "fig8": "Fig. 8: path curvature and safety distance over successful test episodes",
                "walltime": "Test env 1 SR (validation episodes) against training wall time, CRAR and TD3"}
    for k in ("fig6", "fig7", "fig8", "fig4", "walltime"):
        if k in rel:
            parts += [f"![{captions[k]}]({rel[k]})", "", f"*{captions[k]}.*", ""]
    notes = dest.with_name(dest.stem + "_findings.md")  # hand-written reading of the numbers, kept on regeneration
    if notes.exists():
        parts[3:3] = ["", f"## Findings (hand-written, in `{notes.name}`)", "", notes.read_text().strip()]
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text("\n".join(parts).rstrip() + "\n")
    return dest
