"""`crar reproduce`: the whole pipeline on the tiny profile (real training, evaluation, figures),
its resumability, and the seed statistics of the tables checked by hand."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from crar_common.checkpoint import read_meta
from crar_common.evaluation import CheckpointPolicy
from crar_common.reproduce.evaluate import ORCA, policy_id, policy_ref, result_path, run_checkpoint
from crar_common.reproduce.paper import PAPER
from crar_common.reproduce.pipeline import archive, export_models, reproduce
from crar_common.reproduce.profiles import FULL, PROFILES, TINY
from crar_common.reproduce.report import seed_stats, table_md
from crar_common.reproduce.train import run_config, run_dir, train_all
from services.cli import app


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    report = out / "docs" / "results.md"
    reproduce(TINY, out, report, progress=False)
    return out, report


def test_paper_tables_transcribed():
    # spot checks against the paper's text: Table III(a) CRAR, Table IV(b) CRAR-D, Table V(c) ORCA
    assert PAPER[("III", "test1")]["crar"] == [0.95, 0.05, 0.0, 50.32, 47.30, 1.23, 0.60]
    assert PAPER[("IV", "test2")]["crar-d"] == [0.78, 0.22, 0.0, 72.88, 69.27, 0.88, 0.48]
    assert PAPER[("V", "density10")]["orca"] == [0.32, 0.64, 0.04, 71.67, 49.17, 0.67, 0.71]
    assert all(abs(sum(r[:3]) - 1.0) < 0.011 for t in PAPER.values() for r in t.values())  # SR+CR+TR = 1


def test_full_profile_is_identical_across_methods():
    cfgs = {m: run_config(FULL, m, 0) for m in FULL.methods}
    trains = {c.train for c in cfgs.values()}
    assert len(trains) == 1 and next(iter(trains)).episodes == 300
    assert {c.env for c in cfgs.values()} == {cfgs["crar"].env}
    # TD3-based methods share every TD3 value; DDPG differs only by TD3's three changes
    assert cfgs["td3"].td3 == cfgs["crar"].td3 == cfgs["sesn"].td3
    assert cfgs["ddpg"].td3.batch_size == cfgs["crar"].td3.batch_size and cfgs["ddpg"].td3.hidden == (256, 256)
    assert {m for m, s in FULL.seeds.items() if len(s) >= 3} == {"crar", "td3", "ddpg"}


def test_seed_stats_by_hand():
    prof = replace(TINY, seeds={"crar": (0, 1)}, eval_scenes=("test1",))
    agg = lambda sr, t: {"SR": sr, "CR": 1 - sr, "TR": 0.0, "rho_T": t, "rho_L": 10.0, "rho_D": 0.5,  # noqa: E731
                         "rho_C": 0.2}
    results = {("crar-s0", "test1"): {"aggregate": agg(0.5, 20.0)},
               ("crar-s1", "test1"): {"aggregate": agg(0.7, float("nan"))},
               (ORCA, "test1"): {"aggregate": agg(0.9, 30.0)}}
    st = seed_stats(results, prof, "crar", "test1")
    assert st["SR"][0] == pytest.approx(0.6) and st["SR"][1] == pytest.approx(math.sqrt(0.02)) and st["SR"][2] == 2
    assert st["rho_T"][0] == 20.0 and math.isnan(st["rho_T"][1])  # a NaN seed (no success) is left out
    md = table_md(results, prof, "III", "test1")
    assert "| CRAR | 2 | 0.60 ± 0.14 (0.95) |" in md
    assert "| ORCA | - | 0.90 (0.63) |" in md


def test_evaluation_names_its_checkpoint_relative_to_the_working_dir(tmp_path, monkeypatch):
    """An evaluation JSON's `policy`: an absolute path under the working dir becomes relative to
    it; a relative path, a built-in name and a path elsewhere stay as given."""
    repo = tmp_path / "repo"
    repo.mkdir()
    monkeypatch.chdir(repo)
    assert policy_ref(f"{repo}/runs/repro/paper/train/crar-s0/checkpoints/best") == \
        "runs/repro/paper/train/crar-s0/checkpoints/best"
    assert policy_ref("runs/repro/full/train/td3-s1/checkpoints/ckpt-000300") == \
        "runs/repro/full/train/td3-s1/checkpoints/ckpt-000300"
    assert policy_ref("orca") == "orca"
    assert policy_ref(f"{tmp_path}/elsewhere/ckpt-000010") == f"{tmp_path}/elsewhere/ckpt-000010"
    assert policy_ref(f"{repo}-other/ckpt-000010") == f"{repo}-other/ckpt-000010"  # a prefix is not a parent


def test_tiny_pipeline_writes_tables_figures_and_evaluations(tiny_run):
    out, report = tiny_run
    text = report.read_text()
    for heading in ("## Budget", "## Table II", "## Table III", "## Table IV", "## Table V", "## Figures"):
        assert heading in text
    assert "| CRAR | 2 |" in text and "(0.95)" in text  # our CRAR row beside the paper's SR
    for fig in ("fig4_risk_map", "fig6_training_reward", "fig7_trajectories", "fig8_curvature_safety"):
        f = report.parent / "figures" / "repro-tiny" / f"{fig}.png"
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
        assert f"figures/repro-tiny/{fig}.png" in text
    for m, s in TINY.jobs():
        done = json.loads((run_dir(out, m, s) / "done.json").read_text())
        assert done["episodes"] == TINY.episodes and done["config_hash"] == run_config(TINY, m, s).hash
        for scene in TINY.eval_scenes:
            d = json.loads(result_path(out, f"{m}-s{s}", scene).read_text())
            assert len(d["episodes"]) == TINY.eval_episodes and d["seed"] == TINY.eval_seed
            assert d["policy_id"] == policy_id(run_checkpoint(out, TINY, m, s))
    overhead = json.loads((out / "overhead.json").read_text())
    assert set(overhead["ms"]) == {"RC", "RP", "RMC", "AE", "DT", "PNT"} and all(v > 0 for v in overhead["ms"].values())


def test_rerun_skips_done_work_and_resumes_an_unfinished_run(tiny_run):
    out, report = tiny_run
    evals = sorted((out / "eval").rglob("*.json"))
    before = {p: p.stat().st_mtime_ns for p in evals}
    (run_dir(out, "td3", 0) / "done.json").unlink()  # as if the process had stopped before it was written
    train_all(TINY, out, progress=False)
    done = json.loads((run_dir(out, "td3", 0) / "done.json").read_text())
    assert done["resumed_from_episode"] == TINY.episodes and done["episodes"] == TINY.episodes
    reproduce(TINY, out, report, stages=("eval",), progress=False)
    assert {p: p.stat().st_mtime_ns for p in evals} == before  # same checkpoints: nothing re-evaluated


def test_export_and_archive_rebuild_the_report_without_checkpoints(tiny_run, tmp_path):
    out, report = tiny_run
    paths = export_models(TINY, out, tmp_path / "models", ("crar", "td3"))
    assert [p.name for p in paths] == ["crar-s0", "td3-s0"]
    for p in paths:
        assert set(read_meta(p)["files"]) == {"weights.safetensors"}
        pol = CheckpointPolicy(p)
        assert pol.cfg.hash == run_config(TINY, p.name.split("-s")[0], 0).hash
    arch = archive(TINY, out, tmp_path / "archive")
    assert not list(arch.rglob("*.safetensors")) and not list(arch.rglob("replay.npz"))
    rebuilt = reproduce(TINY, arch, tmp_path / "rebuilt" / "results.md", stages=("report",), progress=False,
                        models=tmp_path / "models")
    # the tables and figure links are the same as those made from the full run directory
    tables = lambda t: t.split("## Table III")[1]  # noqa: E731
    assert tables(rebuilt.read_text()) == tables(report.read_text())
    assert "| CRAR | never, never |" in rebuilt.read_text()
    with pytest.raises(FileNotFoundError):  # without the exported policies the figures cannot be driven
        reproduce(TINY, arch, tmp_path / "r3" / "results.md", stages=("report",), progress=False,
                  models=tmp_path / "nowhere")


def test_cli_rejects_unknown_profile_and_stage(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--profile", "huge", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown profile 'huge'" in r.output
    r = CliRunner().invoke(app, ["reproduce", "--profile", "tiny", "--stage", "plot", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown stage 'plot'" in r.output
    r = CliRunner().invoke(app, ["reproduce", "--profile", "tiny", "--stage", "eval", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "train crar seed 0 first" in r.output
    assert set(PROFILES) == {"paper", "full", "quick", "tiny"} and Path(tmp_path).exists()


def test_cli_workers_sets_the_processes_side_by_side_only(tmp_path, monkeypatch):
    """--workers changes how many runs train side by side, not the runs (their config hashes)."""
    import crar_common.reproduce.pipeline as pipeline

    seen = []
    monkeypatch.setattr(pipeline, "reproduce", lambda prof, *a, **k: seen.append(prof))
    r = CliRunner().invoke(app, ["reproduce", "--profile", "tiny", "--workers", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert seen[0].workers == 1 and TINY.workers == 2
    assert run_config(seen[0], "crar", 0).hash == run_config(TINY, "crar", 0).hash
    r = CliRunner().invoke(app, ["reproduce", "--profile", "tiny", "--workers", "0", "--out", str(tmp_path)])
    assert r.exit_code == 2 and len(seen) == 1


def test_killing_reproduce_stops_its_runs_with_a_checkpoint(tmp_path):
    """kill -9 of the reproduce process: its training workers notice, stop after the current step
    and write a checkpoint, so the next `crar reproduce` continues from there."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = (
        "from dataclasses import replace\n"
        "from pathlib import Path\n"
        "from crar_common.reproduce.profiles import TINY\n"
        "from crar_common.reproduce.train import train_all\n"
        "p = replace(TINY, episodes=500, seeds={'td3': (0,)}, workers=1,\n"
        "            train_overrides={**TINY.train_overrides, 'checkpoint_every': 1000})\n"
        f"train_all(p, Path({str(tmp_path)!r}), progress=False)\n")
    parent = subprocess.Popen([sys.executable, "-c", script])
    metrics = run_dir(tmp_path, "td3", 0) / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not metrics.exists() or metrics.read_text().count('"episode"') < 2):
        time.sleep(0.5)
    assert metrics.exists(), "the run never started"
    children = [int(x) for x in subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True,
                                                text=True).stdout.split()]
    assert children
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and any(Path(f"/proc/{c}").exists() and
                                              "zombie" not in Path(f"/proc/{c}/status").read_text()
                                              for c in children):
        time.sleep(0.5)
    alive = [c for c in children if Path(f"/proc/{c}").exists()
             and "zombie" not in Path(f"/proc/{c}/status").read_text()]
    for c in alive:
        os.kill(c, signal.SIGKILL)
    assert not alive, "training workers outlived the reproduce process"
    ckpts = sorted((run_dir(tmp_path, "td3", 0) / "checkpoints").glob("ckpt-*"))
    assert ckpts and read_meta(ckpts[-1])["episode"] >= 2  # written on the way out, not periodically


def test_paper_profile_is_the_papers_budget_with_the_headline_runs_first():
    from crar_common.reproduce.profiles import ALL_METHODS

    p = PROFILES["paper"]
    assert p.episodes == 1000 and all(p.seeds[m] == (0, 1, 2) for m in ALL_METHODS)
    jobs = p.jobs()
    assert len(jobs) == 27 and len(set(jobs)) == 27
    # CRAR and TD3 with all three seeds come first, then DDPG, then the rest seed by seed
    assert jobs[:6] == [("crar", 0), ("td3", 0), ("crar", 1), ("td3", 1), ("crar", 2), ("td3", 2)]
    assert jobs[6:9] == [("ddpg", 0), ("ddpg", 1), ("ddpg", 2)]
    assert jobs[9] == ("sesn", 0) and jobs[-1] == ("crar-d", 2)
    assert p.checkpoint == "best" and p.also_checkpoint == "last"


# the paper profile's rules on the tiny budget: best checkpoint in the tables and last beside,
# a seed chosen on validation, weights-only checkpoints in the archive
TINY_PAPER = replace(TINY, checkpoint="best", also_checkpoint="last", shown="validation", archive_checkpoints=True,
                     order="headline-first",
                     train_overrides={**TINY.train_overrides, "eval_every": 1, "eval_episodes": 1})


def _git(repo: Path, *args: str) -> str:
    import subprocess

    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout


def test_runs_are_archived_and_committed_as_they_finish_and_a_fresh_clone_imports_them(tmp_path, monkeypatch):
    for k in ("GIT_AUTHOR_NAME", "GIT_COMMITTER_NAME", "GIT_AUTHOR_EMAIL", "GIT_COMMITTER_EMAIL"):
        monkeypatch.setenv(k, "t@t" if "EMAIL" in k else "t")
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "commit", "-q", "--allow-empty", "-m", "root")
    (repo / "other.txt").write_text("staged elsewhere")
    _git(repo, "add", "other.txt")  # someone else's staged work: the archive commits must not take it
    arch = repo / "archive"
    out = tmp_path / "machine1"
    part = replace(TINY_PAPER, seeds={"crar": (0,), "td3": (0,)})  # 2 of the 3 planned runs on the first machine
    reproduce(part, out, tmp_path / "r.md", stages=("train",), progress=False, archive_to=arch, commit=True)
    log = _git(repo, "log", "--format=%s")
    assert log.count("trained, evaluated, archived") == 2  # one commit per finished run
    committed = _git(repo, "show", "--name-only", "--format=", "HEAD~1", "HEAD").split()
    assert "other.txt" not in committed and "other.txt" in _git(repo, "diff", "--cached", "--name-only")
    for m in ("crar", "td3"):
        rd = run_dir(arch, m, 0)
        assert (rd / "done.json").exists() and (rd / "metrics.jsonl").exists()
        for which in ("best", "ckpt-000002"):
            meta = read_meta(rd / "checkpoints" / which)  # verified: weights-only, checksums intact
            assert set(meta["files"]) == {"weights.safetensors"}
        # the archived weights are the evaluated ones, byte for byte
        for label, which in ((f"{m}-s0", "best"), (f"{m}-s0-last", "ckpt-000002")):
            res = json.loads(result_path(arch, label, "test1").read_text())
            assert res["policy_id"] == policy_id(rd / "checkpoints" / which)
    assert result_path(arch, ORCA, "test1").exists()

    # the first machine goes away with crar-s1 half done: its newest checkpoint goes to the archive, no replay
    from crar_common.reproduce.pipeline import import_archive, snapshot_unfinished
    from crar_common.reproduce.train import finished_profile
    from crar_common.training.local import LocalTrainer

    t = LocalTrainer(run_config(TINY_PAPER, "crar", 1), run_dir(out, "crar", 1), resume=True, save_replay=True,
                     progress=False, tensorboard=False)
    try:
        t.run(episodes=1)
    finally:
        t.close()
    assert snapshot_unfinished(TINY_PAPER, out, arch) == ["crar-s1/ckpt-000001"]
    snap = read_meta(run_dir(arch, "crar", 1) / "checkpoints" / "ckpt-000001")
    assert set(snap["files"]) == {"weights.safetensors", "trainer.pt"} and not (run_dir(arch, "crar", 1) / "done.json").exists()

    # another machine: a fresh out dir, the archive from git; finished runs are imported, not
    # retrained, and the unfinished one continues from its snapshot
    out2 = tmp_path / "machine2"
    assert sorted(import_archive(TINY_PAPER, arch, out2)) == [("crar", 0), ("crar", 1), ("td3", 0)]
    rest = train_all(replace(TINY_PAPER, seeds={"crar": (1,)}), out2, progress=False)
    assert rest[0]["episodes"] == 2 and rest[0]["resumed_from_episode"] == 1
    from crar_common.reproduce.pipeline import archive_run

    # that machine goes away before its evaluation: the snapshot archives it as finished, weights-only
    assert snapshot_unfinished(TINY_PAPER, out2, arch) == ["crar-s1 (finished, not evaluated yet)"]
    assert (run_dir(arch, "crar", 1) / "done.json").exists()
    assert sorted(p.name for p in (run_dir(arch, "crar", 1) / "checkpoints").iterdir()) == ["best", "ckpt-000002"]
    assert set(read_meta(run_dir(arch, "crar", 1) / "checkpoints" / "ckpt-000002")["files"]) == {"weights.safetensors"}
    archive_run(TINY_PAPER, out2, arch, "crar", 1)  # again, as after its evaluation: the same files
    assert sorted(p.name for p in (run_dir(arch, "crar", 1) / "checkpoints").iterdir()) == ["best", "ckpt-000002"]
    import shutil

    shutil.rmtree(run_dir(out2, "crar", 1))  # this part of the test reports the two first runs
    done = finished_profile(TINY_PAPER, out2)
    assert done.seeds == {"crar": (0,), "td3": (0,)}
    before = {p: p.stat().st_mtime_ns for p in (out2 / "eval").rglob("*.json")}
    report = tmp_path / "r2" / "results.md"
    reproduce(done, out2, report, stages=("eval", "report"), progress=False)
    assert {p: p.stat().st_mtime_ns for p in (out2 / "eval").rglob("*.json")} == before  # nothing re-evaluated
    text = report.read_text()
    assert "2 of the profile's 3 runs are finished" in text and "crar-s1" in text
    assert "## Targets" in text and "| test1 best / last |" in text
    assert "switched the correction off" in text and (report.parent / "figures" / "repro-tiny" / "walltime_sr.png").exists()

    # the shipped models: the validation-picked seed, a model card, `crar models`, --policy models/crar
    models = tmp_path / "models"
    written = export_models(done, out2, models, ("crar", "td3"))
    assert [p.name for p in written] == ["crar", "td3"]
    card = read_meta(models / "crar")["card"]
    assert card["method"] == "crar" and card["seed"] == 0 and card["episodes"] == 2
    assert set(card["test"]["rows"]) == {"test1"} and card["validation"]["evaluations"] == 2
    assert "# Model `crar` (seed 0)" in (models / "crar" / "MODEL.md").read_text()
    assert f"--policy {models / 'crar'} --scene" in (models / "crar" / "MODEL.md").read_text()  # where it is
    r = CliRunner().invoke(app, ["models", str(models)])
    assert r.exit_code == 0 and "crar" in r.output and "td3" in r.output, r.output
    from crar_common.evaluation import make_policy

    assert make_policy(str(models / "crar")).cfg.variant.name == "crar"


def test_shown_seed_is_the_best_validation_score(tmp_path):
    from crar_common.reproduce.train import shown_seed

    for s, srs in ((0, [0.2, 0.6]), (1, [0.6, 0.9]), (2, [0.9, 0.3])):
        rd = run_dir(tmp_path, "crar", s)
        rd.mkdir(parents=True)
        rd.joinpath("metrics.jsonl").write_text("".join(
            json.dumps({"eval": {"episode": 25 * (i + 1), "SR": sr}}) + "\n" for i, sr in enumerate(srs)))
    prof = replace(TINY_PAPER, seeds={"crar": (0, 1, 2)})
    # seeds 1 and 2 both reach 0.9; seed 1's mean (0.75) beats seed 2's (0.6)
    assert shown_seed(tmp_path, prof, "crar") == 1
    assert shown_seed(tmp_path, replace(prof, shown="first"), "crar") == 0


def test_shipped_models_have_cards_and_resolve_without_a_seed_suffix(tmp_path):
    import shutil

    from crar_common.evaluation import make_policy
    from crar_common.models import seeded_copy
    from crar_common.reproduce.profiles import ALL_METHODS

    root = Path(__file__).resolve().parents[1] / "models" / "paper"  # what the reproductions exported
    r = CliRunner().invoke(app, ["models", str(root)])
    assert r.exit_code == 0 and "no model card" not in r.output
    for m in ALL_METHODS:  # every method ships, with its card
        name = m if (root / m).exists() else f"{m}-s0"
        card = read_meta(root / name)["card"]
        assert card["method"] == m and card["episodes"] >= 300 and "test1" in card["test"]["rows"]
    # models/crar without the suffix: the seeded copy whose card has the best validation score
    for s, best in ((0, 0.6), (1, 0.9), (2, 0.9)):
        d = tmp_path / f"crar-s{s}"
        shutil.copytree(root / "crar-s0" if (root / "crar-s0").exists() else root / "crar", d)
        meta = json.loads((d / "meta.json").read_text())
        meta["card"]["validation"]["best_sr"] = best
        (d / "meta.json").write_text(json.dumps(meta))
    assert seeded_copy(tmp_path / "crar") == tmp_path / "crar-s1"  # 0.9, then the lower seed
    assert make_policy(str(tmp_path / "crar")).path == tmp_path / "crar-s1"
    assert seeded_copy(tmp_path / "td3") is None
    r = CliRunner().invoke(app, ["models", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "no models" in r.output


def test_a_report_without_eval_covers_the_evaluated_runs(tmp_path):
    """A run that finished but is not evaluated yet (its machine went away during its evaluation) is left
    out of a report built without the eval stage, and named."""
    from crar_common.reproduce.evaluate import _run_labels, evaluated_profile

    prof = replace(TINY_PAPER, seeds={"crar": (0, 1), "td3": (0,)})
    for label, m, s, _ in _run_labels(prof):
        for sc in prof.scenes_for(m):
            if not (m == "crar" and s == 1 and sc == prof.scenes_for(m)[-1]):  # crar-s1 misses one scene
                result_path(tmp_path, label, sc).parent.mkdir(parents=True, exist_ok=True)
                result_path(tmp_path, label, sc).write_text("{}")
    got, left = evaluated_profile(prof, tmp_path)
    assert got.seeds == {"crar": (0,), "td3": (0,)} and left == ["crar-s1"]


def test_training_wall_time_counts_every_segment_of_a_resumed_run(tmp_path):
    """The budget table's and the model card's training time: a run resumed at episode 2 whose
    episode records carry wall_s 10, 20 (first segment) and 35 (second) took 35 s, though its
    done.json (the finishing segment) says 15; a run in one piece without wall_s in its records
    takes its done.json's 40; a resumed one without either has none."""
    from crar_common.reproduce.report import training_wall_s
    from crar_common.reproduce.train import run_dir

    def make(name, records, done):
        d = run_dir(tmp_path, name, 0)
        d.mkdir(parents=True)
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
        (d / "done.json").write_text(json.dumps(done))

    make("a", [{"episode": 1, "wall_s": 10.0}, {"episode": 2, "wall_s": 20.0}, {"eval": {"episode": 2}},
               {"episode": 3, "wall_s": 35.0}], {"wall_s": 15.0, "resumed_from_episode": 2})
    make("b", [{"episode": 1}, {"episode": 2}], {"wall_s": 40.0, "resumed_from_episode": None})
    make("c", [{"episode": 3}], {"wall_s": 5.0, "resumed_from_episode": 2})
    assert training_wall_s(tmp_path, "a", 0) == 35.0
    assert training_wall_s(tmp_path, "b", 0) == 40.0
    assert training_wall_s(tmp_path, "c", 0) is None


def test_training_hall_against_validation_after_the_first_quarter(tmp_path):
    """An 8-episode run (first quarter: episodes 1-2): training episodes 3-8 succeed 3 of 6 times
    (0.50); its validations after episode 2 are at episode 4 (logged twice, as after a resume: the
    later 0.2 counts) and 8 (0.4), mean 0.30; episode 2's 1.0 is left out. Gap +0.20. A TD3 run
    with no validation after the first quarter gets no row."""
    from crar_common.reproduce.report import generalisation_md, train_vs_validation

    def ep(e, outcome):
        return {"episode": e, "outcome": outcome, "success_rate_20": 0.0, "correction_on": False}

    recs = [ep(1, "collision"), ep(2, "success"), {"eval": {"episode": 2, "SR": 1.0}},
            ep(3, "success"), ep(4, "collision"), {"eval": {"episode": 4, "SR": 0.0}},
            ep(4, "success"), {"eval": {"episode": 4, "SR": 0.2}},  # episode 4 again after a resume
            ep(5, "timeout"), ep(6, "collision"), ep(7, "success"), ep(8, "collision"),
            {"eval": {"episode": 8, "SR": 0.4}}]
    # training episodes 3-8 (episode 4's later record, a success): 3, 4, 7 succeed -> 3 of 6
    for name, rows in (("crar", recs), ("td3", [ep(1, "success"), {"eval": {"episode": 1, "SR": 1.0}}])):
        d = run_dir(tmp_path, name, 0)
        d.mkdir(parents=True)
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    t, v = train_vs_validation(tmp_path, "crar", 0, after=2)
    assert t == pytest.approx(0.5) and v == pytest.approx(0.3)
    assert train_vs_validation(tmp_path, "td3", 0, after=2) is None
    prof = replace(TINY_PAPER, episodes=8, seeds={"crar": (0,), "td3": (0,)})
    md = generalisation_md(tmp_path, prof)
    assert "episodes 3-8" in md and "| CRAR | 0.50 | 0.30 | +0.20 |" in md and "| TD3 |" not in md


def test_commit_archive_with_nothing_new_and_work_elsewhere(tmp_path, monkeypatch, caplog):
    """An unchanged archive beside someone's unstaged edit is not a failure (git commit -- . alone
    would exit 1 there: "no changes added to commit"); a changed one is committed alone."""
    import logging

    from crar_common.reproduce.pipeline import commit_archive

    for k in ("GIT_AUTHOR_NAME", "GIT_COMMITTER_NAME", "GIT_AUTHOR_EMAIL", "GIT_COMMITTER_EMAIL"):
        monkeypatch.setenv(k, "t@t" if "EMAIL" in k else "t")
    repo = tmp_path / "repo"
    arch = repo / "archive"
    arch.mkdir(parents=True)
    _git(repo, "init", "-q")
    (arch / "a.json").write_text("1")
    (repo / "notes.md").write_text("draft")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "root")
    (repo / "notes.md").write_text("draft, edited")  # unstaged work outside the archive
    with caplog.at_level(logging.INFO, logger="crar_common.reproduce.pipeline"):
        assert commit_archive(arch, "nothing new") is True
    assert "unchanged: nothing to commit" in caplog.text and "failed" not in caplog.text
    assert _git(repo, "log", "--format=%s").split("\n")[0] == "root"
    (arch / "a.json").write_text("2")
    assert commit_archive(arch, "archive changed") is True
    assert _git(repo, "log", "--format=%s").split("\n")[0] == "archive changed"
    assert _git(repo, "show", "--name-only", "--format=", "HEAD").split() == ["archive/a.json"]
    assert "notes.md" in _git(repo, "diff", "--name-only")  # still unstaged, not taken
    outside = tmp_path / "not-a-repo"
    outside.mkdir()
    assert commit_archive(outside, "x") is False
