"""Methods against a reference method on the same evaluation episodes, each difference with a
95 % interval over seeds and episodes.

Each method is given as ``NAME=EVAL.json[,EVAL.json...]``: one `crar eval --out` JSON per
training seed, all over the same scene and test seed (so episode i is the same world for every
method). The first method is the reference. For each other method the table gives SR, CR and TR,
their difference to the reference and a two-level paired bootstrap interval:

- the episodes (worlds) are resampled with replacement, the same draw for every method, since
  they share the worlds (a paired comparison: the world-to-world spread, which is large, cancels);
- within each method its seeds are resampled with replacement, so the seed-to-seed spread widens
  the interval. With one seed a method's interval is over episodes only; the table says so.

A difference "decides" when its interval leaves out 0.

    python tools/ablation_table.py "CRAR=a/s0.json,a/s1.json" "CRAR-RC=b/s0.json" --out table.json
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

OUTCOMES = {"SR": "success", "CR": "collision", "TR": "timeout"}


@dataclass
class Method:
    name: str
    files: list[str]
    outcomes: np.ndarray  # [seeds, episodes] of outcome strings
    key: tuple  # (scene, test seed, episode indices): what must match across methods

    def rate(self, key: str) -> np.ndarray:
        """[seeds, episodes] of 0/1 for the outcome behind SR, CR or TR."""
        return (self.outcomes == OUTCOMES[key]).astype(np.float64)


def load_method(spec: str) -> Method:
    if "=" not in spec:
        raise ValueError(f"{spec!r}: expected NAME=EVAL.json[,EVAL.json...]")
    name, _, files = spec.partition("=")
    paths = [f for f in files.split(",") if f]
    if not name or not paths:
        raise ValueError(f"{spec!r}: expected NAME=EVAL.json[,EVAL.json...]")
    rows, keys = [], None
    for p in paths:
        d = json.loads(Path(p).read_text())
        eps = sorted(d["episodes"], key=lambda e: e["index"])
        k = (d.get("scene"), d.get("seed"), tuple(e["index"] for e in eps))
        if keys is not None and k != keys:
            raise ValueError(f"{p}: not the same scene, test seed and episodes as {paths[0]}")
        keys = k
        rows.append([e["outcome"] for e in eps])
    return Method(name, paths, np.array(rows, dtype=object), keys)


def compare(methods: list[Method], n_boot: int = 4000, seed: int = 0) -> dict:
    """Point estimates and paired two-level bootstrap intervals of each method minus the first."""
    ref = methods[0]
    for m in methods[1:]:
        if m.key != ref.key:
            raise ValueError(f"{m.name}: its evaluations are not over the same scene, test seed "
                             f"and episodes as {ref.name}'s")
    n = ref.outcomes.shape[1]
    rng = np.random.default_rng(seed)
    # world resampling, shared by every method: counts[b, i] = how often episode i is drawn
    counts = np.stack([np.bincount(rng.integers(0, n, n), minlength=n) for _ in range(n_boot)])
    seed_draws = {m.name: rng.integers(0, m.outcomes.shape[0], (n_boot, m.outcomes.shape[0]))
                  for m in methods}

    def boot(m: Method, key: str) -> np.ndarray:
        per_seed = m.rate(key) @ counts.T / n  # [seeds, n_boot]
        draw = seed_draws[m.name]  # [n_boot, seeds]
        return per_seed[draw, np.arange(n_boot)[:, None]].mean(axis=1)

    out = {"scene": ref.key[0], "test_seed": ref.key[1], "episodes": n,
           "bootstrap": n_boot, "reference": ref.name, "methods": []}
    ref_boot = {k: boot(ref, k) for k in OUTCOMES}
    for m in methods:
        row = {"name": m.name, "seeds": int(m.outcomes.shape[0]), "files": m.files}
        for k in OUTCOMES:
            row[k] = float(m.rate(k).mean())
            seeds = m.rate(k).mean(axis=1)
            row[f"{k}_seeds"] = [float(s) for s in seeds]
            if m is not ref:
                d = boot(m, k) - ref_boot[k]
                row[f"d{k}"] = row[k] - float(ref.rate(k).mean())
                lo, hi = np.percentile(d, [2.5, 97.5])
                row[f"d{k}_ci"] = [float(lo), float(hi)]
        if m is not ref:
            lo, hi = row["dSR_ci"]
            row["decides"] = bool(lo > 0 or hi < 0)
        out["methods"].append(row)
    return out


def markdown(t: dict) -> str:
    lines = [f"Scene `{t['scene']}`, test seed {t['test_seed']}, {t['episodes']} episodes per seed; "
             f"differences to {t['reference']} with 95 % paired bootstrap intervals over seeds and "
             f"episodes ({t['bootstrap']} draws).", "",
             "| method | seeds | SR (per seed) | CR | TR | SR - ref [95 %] | CR - ref [95 %] | decides |",
             "|---|---|---|---|---|---|---|---|"]
    for r in t["methods"]:
        per = " / ".join(f"{s:.2f}" for s in r["SR_seeds"])
        if "dSR" in r:
            dsr = f"{r['dSR']:+.3f} [{r['dSR_ci'][0]:+.3f}, {r['dSR_ci'][1]:+.3f}]"
            dcr = f"{r['dCR']:+.3f} [{r['dCR_ci'][0]:+.3f}, {r['dCR_ci'][1]:+.3f}]"
            dec = ("yes" if r["decides"] else "no") + (" (episodes only: 1 seed)" if r["seeds"] == 1 else "")
        else:
            dsr = dcr = dec = "reference"
        lines.append(f"| {r['name']} | {r['seeds']} | {r['SR']:.3f} ({per}) | {r['CR']:.3f} | "
                     f"{r['TR']:.3f} | {dsr} | {dcr} | {dec} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("methods", nargs="+", help="NAME=EVAL.json[,EVAL.json...]; the first is the reference")
    ap.add_argument("--bootstrap", type=int, default=4000, help="bootstrap draws (default 4000)")
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's random seed")
    ap.add_argument("--out", help="write the table as JSON here, and as Markdown beside it (.md)")
    a = ap.parse_args(argv)
    if len(a.methods) < 2:
        ap.error("give a reference method and at least one to compare with it")
    try:
        t = compare([load_method(s) for s in a.methods], a.bootstrap, a.seed)
    except (OSError, ValueError, KeyError) as e:
        print(f"ablation_table: {e}", file=sys.stderr)
        return 2
    md = markdown(t)
    print(md, end="")
    if a.out:
        Path(a.out).write_text(json.dumps(t, indent=1) + "\n")
        Path(a.out).with_suffix(".md").write_text(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
