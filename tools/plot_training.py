"""Reward per training episode (moving average) and success rate for runs: tools/plot_training.py OUT RUN_DIR..."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(run: Path):
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    eps = [r for r in rows if "eval" not in r]
    evals = [r["eval"] for r in rows if "eval" in r]
    return eps, evals


def main() -> None:
    out, runs = Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    k = 20
    for run in runs:
        eps, evals = load(run)
        ret = np.array([e["return"] for e in eps])
        ok = np.array([e["outcome"] == "success" for e in eps], dtype=float)
        sm = np.convolve(ret, np.ones(k) / k, mode="valid")
        a1.plot(np.arange(k, len(ret) + 1), sm, label=run.name)
        a2.plot(np.arange(k, len(ok) + 1), np.convolve(ok, np.ones(k) / k, mode="valid"), label=f"{run.name} train")
        if evals:
            a2.plot([e["episode"] for e in evals], [e["SR"] for e in evals], "o--", label=f"{run.name} val (test1)")
    a1.set(xlabel="episode", ylabel=f"return ({k}-episode mean)", title="training reward")
    a2.set(xlabel="episode", ylabel="success rate", title=f"success ({k}-episode mean) and validation SR", ylim=(0, 1))
    a1.legend()
    a2.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
