"""Per-step overhead of CRAR's modules on this CPU, in the layout of the paper's Table II.

    python bench/bench_overhead.py --steps 2000

The measurement lives in `crar_common.overhead` (also used by `crar reproduce`). Medians; also
prints RC+RP+RMC per control step (budget 0.3 ms) and DT+PNT (budget 15 ms).
"""

from __future__ import annotations

import argparse
import os

from crar_common.overhead import TABLE_II_COLUMNS, measure_overhead


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    med = measure_overhead(args.steps, args.updates, args.threads)
    total = sum(med.values())
    print(f"CPU: {os.cpu_count()} cores, torch threads {args.threads}; medians over {args.steps} steps / "
          f"{args.updates} updates")
    print(f"{'CRAR':<8}" + "".join(f"{k:>9}" for k in TABLE_II_COLUMNS))
    print(f"{'Time/ms':<8}" + "".join(f"{med[k]:>9.3f}" for k in TABLE_II_COLUMNS))
    print(f"{'Rate/%':<8}" + "".join(f"{100 * med[k] / total:>9.2f}" for k in TABLE_II_COLUMNS))
    print(f"risk modules per control step (RC + RP + RMC): {med['RC'] + med['RP'] + med['RMC']:.3f} ms "
          f"(budget 0.3 ms; paper 3.6 ms on an i7-13620H)")
    print(f"learner update (DT + PNT): {med['DT'] + med['PNT']:.2f} ms (budget 15 ms; paper 96.6 ms with an "
          f"RTX 4060 laptop GPU)")


if __name__ == "__main__":
    main()
