"""Rendering speed of the synthetic world: the default dataset's 1,192 + 1,000 references.

Goal (issue 2): under 60 s on a 2-core machine. Prints samples/s and images/s per task.

    python benchmarks/world.py [--workers 2] [--high 1192] [--low 1000]
"""

from __future__ import annotations

import argparse
import os
import time

from myrmb_data.sources import get_source


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--high", type=int, default=1192)
    ap.add_argument("--low", type=int, default=1000)
    args = ap.parse_args()
    src = get_source("synthetic")
    src.references("high", range(4), 0)  # warm-up: texture bank, imports
    total = 0.0
    for task, n in (("high", args.high), ("low", args.low)):
        t = time.perf_counter()
        batch = src.references(task, range(n), 0, workers=args.workers)
        dt = time.perf_counter() - t
        total += dt
        views = len(batch.spec.views)
        print(
            f"world {task:<4}  {n} samples  {dt:6.1f} s  {n / dt:7.1f} samples/s  "
            f"{n * views / dt:7.1f} images/s"
        )
    print(
        f"world total  {args.high + args.low} samples  {total:6.1f} s  (goal < 60 s)  workers={args.workers}"
    )


if __name__ == "__main__":
    main()
