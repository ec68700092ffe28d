"""The shipped models and their names: `models/crar` and `models/td3` are the general profile's
(generated worlds), the paper profile's models are under `models/paper/`; `crar models` lists both
with the profile of each; a run of `crar train` becomes a shipped model with its card
(`pipeline.export_run`, tools/publish_model.py), its numbers read from the run and its
evaluations. Expected values are worked out by hand from the archived run
(docs/results-data/budget-2026-12-21-epyc/crar-s1: validations at episodes 100-1000 with SR 0.09,
0.61, 0.69, 0.75, 0.76, 0.81, 0.77, 0.75, 0.80, 0.78, so best 0.81 and mean 6.81 / 10 = 0.681)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from crar_common.checkpoint import read_meta
from crar_common.models import find_model, seeded_copy
from crar_common.reproduce.pipeline import card_md, export_run
from crar_common.run_config import profile_of
from services.cli import app

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
BUDGET = ROOT / "docs" / "results-data" / "budget-2026-12-21-epyc"
ABLATIONS = ROOT / "docs" / "results-data" / "ablations-2026-12-21-epyc"


def test_profile_of_is_the_training_worlds():
    assert profile_of({}) == "paper"  # the defaults: the fixed training hall
    assert profile_of({"train": {"scene": "train", "utd": 0.25}}) == "paper"
    assert profile_of({"train": {"scene": "generated", "utd": 1.0}}) == "general"
    assert profile_of({"train": {"scene": "maze"}}) is None


def test_plain_names_are_the_general_models_and_paper_names_the_paper_ones(monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("CRAR_MODELS_DIR", raising=False)
    for name, method, seed in (("crar", "crar", 3), ("td3", "td3", 3)):
        found = find_model(name)
        assert found is not None and found.resolve() == MODELS / name
        meta = read_meta(found)
        assert profile_of(meta["config"]) == "general" and meta["config"]["train"]["scene"] == "generated"
        assert (meta["card"]["method"], meta["card"]["seed"], meta["card"]["profile"]) == (method, seed, "general")
    for name in ("paper/crar", "paper/td3", "paper/crar-s0", "paper/crar-rc"):
        found = find_model(name)
        assert found is not None and found.resolve() == MODELS / name
        assert profile_of(read_meta(found)["config"]) == "paper"
    assert read_meta(find_model("paper/crar"))["card"]["seed"] == 2  # the paper budget's validation-best seed
    assert find_model("crar-s0") is None  # the seeded copies moved with the paper models
    # from another working directory: the checkout's models/ folder
    monkeypatch.chdir(ROOT / "docs")
    assert find_model("paper/crar").resolve() == MODELS / "paper" / "crar"
    assert find_model("crar").resolve() == MODELS / "crar"


def test_shipped_general_models_are_the_archived_checkpoints():
    """Byte for byte the archived runs' validation-best weights, their cards' numbers the run's."""
    for name, run, best, episodes, evaluations, at in (("crar", ABLATIONS / "crar-min-s3", 0.87, 600, 6, 600),
                                                      ("td3", ABLATIONS / "td3-min-s3", 0.81, 600, 6, 500)):
        meta, src = read_meta(MODELS / name), read_meta(run / "checkpoints" / "best")
        assert meta["files"]["weights.safetensors"] == src["files"]["weights.safetensors"]
        assert set(meta["files"]) == {"weights.safetensors"}  # inference only: no trainer state
        card = meta["card"]
        assert card["checkpoint"] == "best" and card["checkpoint_episode"] == at
        assert card["episodes"] == episodes and card["validation"]["best_sr"] == best
        assert card["validation"]["evaluations"] == evaluations and card["validation"]["scene"] == "validation"
        unseen = json.loads((run / "eval" / "best_unseen.json").read_text())["aggregate"]
        assert card["test"]["episodes"]["unseen"] == 240 and card["test"]["rows"]["unseen"]["SR"] == unseen["SR"]
        assert f"models/{name} --scene" in (MODELS / name / "MODEL.md").read_text()
    # the general profile's LiDAR sectors (their minimum): seed 3 (0.87) over seeds 1 (0.81) and 2 (0.77);
    # validations 0.34, 0.62, 0.73, 0.80, 0.81, 0.87 at episodes 100-600: mean 4.17 / 6
    crar = read_meta(MODELS / "crar")
    assert crar["card"]["seeds_trained"] == [1, 2, 3] and crar["config"]["env"]["robot"]["sector_pool"] == "min"
    assert crar["card"]["validation"]["mean_sr"] == pytest.approx(4.17 / 6)
    # TD3 with the same sectors: seed 3 (0.81) over seeds 1 (0.70) and 2 (0.61)
    td3_meta = read_meta(MODELS / "td3")
    td3 = td3_meta["card"]
    assert td3["seeds_trained"] == [1, 2, 3] and td3["chosen_by"] == "validation"
    assert td3_meta["config"]["env"]["robot"]["sector_pool"] == "min"
    # validations 0.22, 0.43, 0.70, 0.78, 0.81, 0.73 at episodes 100-600: mean 3.67 / 6
    assert td3["validation"]["mean_sr"] == pytest.approx(3.67 / 6)
    for d in (MODELS / "paper").iterdir():  # the paper models' cards point at their new place
        assert f"--policy models/paper/{d.name} " in (d / "MODEL.md").read_text()


def test_crar_models_lists_both_profiles():
    r = CliRunner().invoke(app, ["models", str(MODELS)])
    assert r.exit_code == 0, r.output
    rows = {line.split()[0]: line.split() for line in r.output.splitlines()[1:]}
    assert len(rows) == 2 + 18  # crar, td3; 9 paper-budget models and 9 seed-0 copies
    # model, method, seed, episodes, env steps, train h, val SR, unseen SR, test1 SR, test2 SR, profile
    assert rows["crar"][1:3] == ["crar", "3"] and rows["crar"][3] == "600" and rows["crar"][6:8] == ["0.87", "0.83"]
    assert rows["crar"][10:] == ["general"]
    assert rows["td3"][1:4] == ["td3", "3", "600"] and rows["td3"][6:8] == ["0.81", "0.71"]
    assert rows["td3"][10:] == ["general"]
    assert rows["paper/crar"][1:3] == ["crar", "2"] and rows["paper/crar"][6:10] == ["0.90", "-", "0.85", "0.93"]
    assert rows["paper/crar"][10:] == ["paper"]
    assert rows["paper/crar-s0"][10:] == ["paper", "(full", "budget)"]
    assert list(rows)[:2] == ["crar", "td3"]  # the general models first, then models/paper/


def _evals(tmp_path: Path) -> dict[str, Path]:
    """Two made-up evaluation files in `crar eval`'s layout (what the card reads)."""
    out = {}
    for sc, n, sr in (("unseen", 240, 0.75), ("test1", 100, 0.5)):
        agg = {"episodes": n, "SR": sr, "CR": 1 - sr, "TR": 0.0, "rho_T": 10.0, "rho_L": 20.0, "rho_D": 0.5,
               "rho_C": 0.25}
        f = tmp_path / f"{sc}.json"
        f.write_text(json.dumps({"method": "crar@best", "scene": sc, "seed": 0, "aggregate": agg}))
        out[sc] = f
    return out


def test_export_run_writes_the_card_from_the_run_and_its_evaluations(tmp_path):
    evals = _evals(tmp_path)
    path = export_run(BUDGET / "crar-s1", tmp_path / "models", "crar", evals, others=(BUDGET / "utd0.25",))
    assert path == tmp_path / "models" / "crar"
    card = read_meta(path)["card"]
    assert (card["method"], card["seed"], card["profile"], card["name"]) == ("crar", 1, "general", "crar")
    assert (card["episodes"], card["env_steps"], card["updates"]) == (1000, 161779, 40194)  # the last episode record
    assert card["validation"]["best_sr"] == 0.81 and card["validation"]["mean_sr"] == pytest.approx(0.681)
    assert card["seeds_trained"] == [0, 1] and card["chosen_by"] == "validation"
    assert card["test"] == {"episodes": {"unseen": 240, "test1": 100}, "seed": 0,
                            "rows": {"unseen": {"SR": 0.75, "CR": 0.25, "TR": 0.0, "rho_T": 10.0, "rho_L": 20.0,
                                                "rho_D": 0.5, "rho_C": 0.25},
                                     "test1": {"SR": 0.5, "CR": 0.5, "TR": 0.0, "rho_T": 10.0, "rho_L": 20.0,
                                               "rho_D": 0.5, "rho_C": 0.25}}}
    text = (path / "MODEL.md").read_text()
    assert "training seed 1 of [0, 1] (chosen by the best validation score" in text
    assert "best SR 0.81, mean SR 0.68 over 10 validations on validation (100 episodes each)" in text
    assert "| unseen | 240 | 0.75 | 0.25 | 0.00 |" in text and "| test1 | 100 | 0.50 | 0.50 | 0.00 |" in text
    assert "`best` (episode 600) of the run" in text and f"--policy {path} --scene" in text
    # TD3 seed 0, its only seed, stopped before its 1,000 episodes
    td3 = read_meta(export_run(BUDGET / "td3-s0", tmp_path / "models", "td3", {}))["card"]
    assert td3["chosen_by"] == "only" and td3["seeds_trained"] == [0] and td3["episodes"] == 739
    assert td3["planned_episodes"] == 1000 and td3["note"] == "" and td3["test"]["rows"] == {}
    text = card_md(td3)
    assert "training seed 0 of [0] (the only seed trained)" in text
    assert "- 739 training episodes (stopped; 1000 planned), 265,297 env steps, 66,074 learner updates" in text
    assert card["planned_episodes"] is None  # CRAR seed 1 ran its 1,000


def test_export_run_refuses_what_the_card_would_misstate(tmp_path):
    evals = _evals(tmp_path)
    with pytest.raises(ValueError, match="seed 1 has the best validation score"):  # 0.80 < 0.81
        export_run(BUDGET / "utd0.25", tmp_path / "m", "crar", {}, others=(BUDGET / "crar-s1",))
    with pytest.raises(ValueError, match="not crar of general"):
        export_run(BUDGET / "crar-s1", tmp_path / "m", "crar", {}, others=(BUDGET / "td3-s0",))
    with pytest.raises(ValueError, match="not 'test2'"):
        export_run(BUDGET / "crar-s1", tmp_path / "m", "crar", {"test2": evals["test1"]})
    # a general-profile model is not written over a paper-profile one of the same name
    shutil.copytree(MODELS / "paper" / "crar", tmp_path / "m" / "crar")
    with pytest.raises(ValueError, match="holds a paper-profile model"):
        export_run(BUDGET / "crar-s1", tmp_path / "m", "crar", {})
    assert read_meta(tmp_path / "m" / "crar")["card"]["seed"] == 2  # untouched


def test_seeded_copies_under_paper(tmp_path):
    """A family of seeded copies in a models folder's subfolder resolves without the suffix."""
    for s, best in ((0, 0.6), (1, 0.9)):
        d = tmp_path / "paper" / f"crar-s{s}"
        shutil.copytree(MODELS / "paper" / "crar-s0", d)
        meta = json.loads((d / "meta.json").read_text())
        meta["card"]["validation"]["best_sr"] = best
        (d / "meta.json").write_text(json.dumps(meta))
    assert seeded_copy(tmp_path / "paper" / "crar") == tmp_path / "paper" / "crar-s1"
