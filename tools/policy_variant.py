"""A checkpoint whose policy is another one than the learner's online actor, to evaluate with
`crar eval` like any checkpoint: TD3's target actor (the online actor's Polyak average, tau per actor
update), or the mean of several checkpoints' policies (checkpoint averaging, as stochastic weight
averaging does for one run's late checkpoints). The risk predictor, the config and the metadata
are the (last) source checkpoint's; no trainer state is written, so the result evaluates and serves
but does not resume.

    python tools/policy_variant.py target  --checkpoint RUN/checkpoints/ckpt-000900 --out DIR
    python tools/policy_variant.py average --checkpoint C1 --checkpoint C2 [...] --out DIR
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crar_common.checkpoint import load_trainer_state, load_weights, read_meta, write_checkpoint  # noqa: E402

PREFIX = "policy."


def _policy_keys(weights: dict[str, torch.Tensor]) -> list[str]:
    return [k for k in weights if k.startswith(PREFIX)]


def target_policy(checkpoint: Path) -> dict[str, torch.Tensor]:
    """The checkpoint's weights with the policy replaced by the trainer state's ``actor_target``."""
    weights = load_weights(checkpoint)
    if not (checkpoint / "trainer.pt").exists():
        raise ValueError(f"{checkpoint} has no trainer state (trainer.pt): it holds no target actor")
    target = load_trainer_state(checkpoint)["td3"]["actor_target"]
    for k in _policy_keys(weights):
        # a fresh tensor per key: the policy's output layer is stored under two names that share memory
        weights[k] = target[k[len(PREFIX):]].to(weights[k].dtype).clone()
    return weights


def averaged_policy(checkpoints: list[Path]) -> dict[str, torch.Tensor]:
    """The last checkpoint's weights with each policy tensor the mean (in float64) of the
    checkpoints' policies; they must be of one config."""
    if not checkpoints:
        raise ValueError("no checkpoint to average")
    hashes = {read_meta(c)["config_hash"] for c in checkpoints}
    if len(hashes) > 1:
        raise ValueError(f"checkpoints of different configs ({', '.join(sorted(hashes))}) do not average")
    all_weights = [load_weights(c) for c in checkpoints]
    out = dict(all_weights[-1])
    for k in _policy_keys(out):
        out[k] = (sum(w[k].double() for w in all_weights) / len(all_weights)).to(out[k].dtype)
    return out


def write_variant(weights: dict[str, torch.Tensor], source: Path, out: Path, how: str) -> Path:
    # write_checkpoint sets the file hashes, schema and time anew
    return write_checkpoint(out.parent, out.name, weights, {**read_meta(source), "policy_variant": how})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("how", choices=("target", "average"))
    ap.add_argument("--checkpoint", action="append", type=Path, required=True, metavar="DIR",
                    help="a checkpoint directory (repeat for average)")
    ap.add_argument("--out", type=Path, required=True, help="the checkpoint directory to write")
    a = ap.parse_args(argv)
    try:
        if a.how == "target":
            if len(a.checkpoint) != 1:
                raise ValueError("target takes one --checkpoint")
            weights = target_policy(a.checkpoint[0])
            how = f"target actor of {a.checkpoint[0]}"
        else:
            weights = averaged_policy(a.checkpoint)
            how = "mean policy of " + ", ".join(str(c) for c in a.checkpoint)
        path = write_variant(weights, a.checkpoint[-1], a.out, how)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}: {how}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
