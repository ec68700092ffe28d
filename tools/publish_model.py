"""A shipped model from one `crar train` run: its checkpoint's weights and metadata (no optimiser
state) as `models/<name>`, with the model card (meta.json's `card` and MODEL.md) that `crar models`
lists, as `crar reproduce --export` writes them for a reproduction's runs.

    python tools/publish_model.py --run RUN_DIR --name crar --eval unseen=best_unseen.json \\
        --eval test1=best_test1.json [--other OTHER_SEED_RUN_DIR ...] [--checkpoint best] [--dest models]

The card's test rows are read from the `crar eval` JSONs given with --eval (scene=file), nothing
typed; --other names the other seeds' runs of the same method and profile, and the run must have
the best validation score among them (best SR, then mean SR, then the lowest seed). A run of the
paper profile is refused over a general-profile model of the same name and the other way round.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.reproduce.pipeline import export_run  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the run directory (config.json, metrics.jsonl, checkpoints/)")
    ap.add_argument("--name", required=True, help="the model's name: <dest>/<name>")
    ap.add_argument("--eval", action="append", default=[], metavar="SCENE=FILE",
                    help="a `crar eval` JSON of the checkpoint on SCENE (repeat)")
    ap.add_argument("--other", action="append", type=Path, default=[], metavar="RUN_DIR",
                    help="another seed's run of the same method and profile (repeat)")
    ap.add_argument("--checkpoint", default="best", help="which checkpoint of the run (default: best)")
    ap.add_argument("--dest", type=Path, default=Path("models"))
    ap.add_argument("--note", default="", help="a sentence for the card's test rows (how they were measured)")
    a = ap.parse_args(argv)
    evals = {}
    for item in a.eval:
        scene, sep, f = item.partition("=")
        if not sep or not scene or not f:
            ap.error(f"--eval {item!r}: expected SCENE=FILE")
        evals[scene] = Path(f)
    try:
        path = export_run(a.run, a.dest, a.name, evals, a.checkpoint, tuple(a.other), a.note)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
