"""tools/ablation_table.py: differences to a reference method with paired bootstrap intervals,
checked against cases whose answer is known by hand."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from ablation_table import compare, load_method, main  # noqa: E402


def write_eval(path: Path, outcomes: list[str], scene: str = "unseen", seed: int = 0) -> str:
    eps = [{"index": i, "outcome": o} for i, o in enumerate(outcomes)]
    path.write_text(json.dumps({"method": "x", "scene": scene, "seed": seed, "episodes": eps}))
    return str(path)


def test_identical_methods_differ_by_exactly_zero(tmp_path):
    outs = ["success", "collision", "timeout", "success"] * 25
    a = write_eval(tmp_path / "a.json", outs)
    b = write_eval(tmp_path / "b.json", outs)
    t = compare([load_method(f"A={a}"), load_method(f"B={b}")], n_boot=500)
    row = t["methods"][1]
    # paired resampling: the same worlds are drawn for both, so every draw differs by 0
    assert row["dSR"] == 0.0 and row["dSR_ci"] == [0.0, 0.0]
    assert row["dCR_ci"] == [0.0, 0.0] and not row["decides"]
    assert row["SR"] == pytest.approx(0.5) and row["CR"] == pytest.approx(0.25)


def test_half_the_worlds_lost_is_a_decided_difference(tmp_path):
    n = 200
    ref = write_eval(tmp_path / "ref.json", ["success"] * n)
    other = write_eval(tmp_path / "o.json", ["success", "collision"] * (n // 2))
    t = compare([load_method(f"R={ref}"), load_method(f"O={other}")], n_boot=4000)
    row = t["methods"][1]
    assert row["dSR"] == pytest.approx(-0.5) and row["dCR"] == pytest.approx(0.5)
    # over episodes only: the standard error of a 0.5 rate over 200 worlds is sqrt(.25/200) = 0.035,
    # so the 95 % interval is about -0.5 +- 0.07
    lo, hi = row["dSR_ci"]
    assert -0.58 < lo < -0.55 and -0.45 < hi < -0.42
    assert row["decides"]


def test_seed_spread_widens_the_interval(tmp_path):
    # two seeds of a method: one wins every world, one loses every world. Resampling the 2 seeds
    # gives SR 1, 0.5 or 0 (probabilities 1/4, 1/2, 1/4), so against a reference at SR 1 the
    # difference is 0, -0.5 or -1: the 95 % interval is [-1, 0], and it does not decide.
    n = 50
    ref = write_eval(tmp_path / "ref.json", ["success"] * n)
    s0 = write_eval(tmp_path / "s0.json", ["success"] * n)
    s1 = write_eval(tmp_path / "s1.json", ["timeout"] * n)
    t = compare([load_method(f"R={ref}"), load_method(f"M={s0},{s1}")], n_boot=2000)
    row = t["methods"][1]
    assert row["seeds"] == 2 and row["SR_seeds"] == [1.0, 0.0]
    assert row["dSR"] == pytest.approx(-0.5)
    assert row["dSR_ci"] == [-1.0, 0.0] and not row["decides"]
    assert row["TR"] == pytest.approx(0.5)


def test_different_episodes_are_refused(tmp_path):
    a = write_eval(tmp_path / "a.json", ["success"] * 10)
    b = write_eval(tmp_path / "b.json", ["success"] * 10, scene="test1")
    with pytest.raises(ValueError, match="same scene"):
        compare([load_method(f"A={a}"), load_method(f"B={b}")])
    with pytest.raises(ValueError, match="not the same scene"):
        load_method(f"A={a},{b}")
    assert main([f"A={a}", f"B={b}"]) == 2
    with pytest.raises(ValueError, match="NAME="):
        load_method(a)


def test_the_command_writes_json_and_markdown(tmp_path, capsys):
    a = write_eval(tmp_path / "a.json", ["success"] * 20)
    b = write_eval(tmp_path / "b.json", ["collision"] * 20)
    out = tmp_path / "t.json"
    assert main([f"CRAR={a}", f"CRAR-RC={b}", "--bootstrap", "200", "--out", str(out)]) == 0
    t = json.loads(out.read_text())
    assert t["reference"] == "CRAR" and t["methods"][1]["dSR"] == -1.0
    md = out.with_suffix(".md").read_text()
    assert "| CRAR-RC | 1 | 0.000 (0.00) |" in md and "yes (episodes only: 1 seed)" in md
    assert md in capsys.readouterr().out
