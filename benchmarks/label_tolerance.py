"""How far labels move when only the order of the judges' sums changes: the shipped judges relabel the
first references of each task of the default build with another torch thread count and in other chunk
sizes (another batch composition), and each judge's ED is compared with the published labels, as a
share of that judge's largest published ED (the measure ``validate --expect`` holds to
``published.LABEL_TOLERANCE``). Run it on each CPU kind (and with ``--device cuda``) to see whether the
tolerance holds there.

    python benchmarks/label_tolerance.py [--references 16] [--device cpu] [--judges 3]

``--judges 1`` relabels with judge 0 of each task alone, for a machine that can hold one judge a task.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import myrmb_data  # noqa: F401  (pins the kernels before torch starts)

# isort: split
import numpy as np
import pandas as pd

from myrmb_data.build import BuildConfig, assign_splits, label_chunk, resolve_panel
from myrmb_data.core import kernels
from myrmb_data.core.progress import StageTimer
from myrmb_data.sources import get_source
from myrmb_data.store import JUDGE_PREFIX, published
from myrmb_data.tasks.presets import get_preset


def deviation(task: str, cfg: BuildConfig, record: dict, refs: int, chunk: int) -> float:
    """The largest deviation of any judge's ED from the published one over the first ``refs`` references
    labelled in chunks of ``chunk`` references."""
    source = get_source(cfg.source)
    panel = [p.policy for p in resolve_panel(task, cfg, source, None, StageTimer(), 2, log=print)]
    splits = assign_splits(cfg.preset.count(task), cfg.seed, task, cfg.preset.split)
    pub = pd.read_csv(f"{record['_dir']}/{record['labels'][task]['file']}")
    worst = 0.0
    for a in range(0, refs, chunk):
        rows = label_chunk(task, np.arange(a, min(refs, a + chunk)), cfg, source, panel, splits)
        at = pub.set_index("sample_id").loc[rows["sample_id"].astype(str)]
        for j in range(cfg.panel):
            col = f"{JUDGE_PREFIX}{j}"
            ours = rows[col] if cfg.panel > 1 else rows["ed"]  # a one-judge build's ED is judge 0's
            scale = float(pub[col].abs().max())
            worst = max(worst, float(np.max(np.abs(ours - at[col].to_numpy()))) / scale)
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--references", type=int, default=16, help="per task (the build labels 16 at a time)")
    ap.add_argument("--device", default="cpu")
    paper = get_preset("paper")
    ap.add_argument(
        "--judges",
        type=int,
        choices=range(1, paper.judges + 1),  # more would train a judge that was never shipped
        default=paper.judges,
        help="the first N shipped judges (default: all)",
    )
    args = ap.parse_args()
    (record,) = (r for r in published.records().values() if r["description"].startswith("the default"))
    base = BuildConfig("synthetic", paper, device=args.device, judges=args.judges)
    print(f"cpu {kernels.cpu_model()}; flags {' '.join(kernels.cpu_flags())}; kernels {kernels.tag()}")
    for task in ("high", "low"):
        for what, cfg, chunk in (
            ("as the build (2 threads, chunks of 16)", base, 16),
            ("1 thread", replace(base, label_threads=1), 16),
            ("3 threads", replace(base, label_threads=3), 16),
            ("chunks of 5 references", base, 5),
        ):
            dev = deviation(task, cfg, record, args.references, chunk)
            print(
                f"label {task}  {what:40s} largest deviation {dev:.2e} of the largest ED "
                f"(tolerance {record['label_tolerance']:g})"
            )


if __name__ == "__main__":
    main()
