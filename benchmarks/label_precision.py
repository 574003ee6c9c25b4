"""Do bf16 label embeddings change a benchmark conclusion? Each method is scored once on the test split of
a fp32-labelled build and correlated with its labels and with those of the same build labelled in bf16
(the same references, judges and seed: `myrmb build-dataset --precision bf16 --policy-high ... --policy-low
...`). Prints one table of SRCC and PLCC under both precisions and the largest gap; issue 18 allows bf16
labels only if every gap stays within 0.005.

    python benchmarks/label_precision.py FP32.h5 BF16.h5 [--methods psnr,ssim,gmsd,haarpsi]
        [--checkpoint IQA_HIGH.pt --checkpoint IQA_LOW.pt]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from myrmb_data.iqa.criteria import criteria, minmax
from myrmb_data.iqa.evaluate import checkpoints_by_task, method_scores, select_rows
from myrmb_data.iqa.registry import MethodOptions, get_method
from myrmb_data.store import DatasetFile
from myrmb_data.tasks import TASKS

TOLERANCE = 0.005


def same_build(a: DatasetFile, b: DatasetFile) -> None:
    """Refuse two files that differ in anything but the label precision."""
    for key in ("seed", "source", "preset"):
        if a.attrs[key] != b.attrs[key]:
            sys.exit(f"{b.path}: its {key} differs from {a.path}'s")
    for t in TASKS:
        if a.attrs["policies"][t]["sha256"] != b.attrs["policies"][t]["sha256"]:
            sys.exit(f"{b.path}: labelled by another {t}-level judge than {a.path}")
        if not np.array_equal(a.index(t)["sample_id"], b.index(t)["sample_id"]):
            sys.exit(f"{b.path}: its {t}-level samples differ from {a.path}'s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("fp32")
    ap.add_argument("bf16")
    ap.add_argument("--methods", default="psnr,ssim,gmsd,haarpsi")
    ap.add_argument("--checkpoint", action="append", default=[], help="a learned IQA model (per task)")
    args = ap.parse_args()
    learned = checkpoints_by_task(args.checkpoint)
    worst = 0.0
    print(f"{args.fp32} (fp32 labels) against {args.bf16} (bf16 labels), test split\n")
    print("| task | method | SRCC fp32 | SRCC bf16 | PLCC fp32 | PLCC bf16 | largest gap |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with DatasetFile(args.fp32, complete=True) as f32, DatasetFile(args.bf16, complete=True) as f16:
        same_build(f32, f16)
        for f, want in ((f32, "fp32"), (f16, "bf16")):
            if f.attrs["precision"] != want:
                sys.exit(f"{f.path}: its labels are {f.attrs['precision']}, not {want}")
        for task in TASKS:
            rows = select_rows(f32, task, "test", False)
            q16 = f16.column(task, "q", rows.index).astype(np.float64)
            runs = [(m, MethodOptions()) for m in args.methods.split(",")]
            if task in learned:
                runs.append(("learned", MethodOptions(checkpoint=learned[task])))
            for name, opts in runs:
                raw = method_scores(f32, task, rows, name, opts)
                pred = minmax(raw, get_method(name).higher_is_better)
                a, b = criteria(pred, rows.q), criteria(pred, q16)
                gap = max(abs(a["srcc"] - b["srcc"]), abs(a["plcc"] - b["plcc"]))
                worst = max(worst, gap)
                print(
                    f"| {task} | {name} | {a['srcc']:.4f} | {b['srcc']:.4f} | {a['plcc']:.4f} | "
                    f"{b['plcc']:.4f} | {gap:.4f} |",
                    flush=True,
                )
    verdict = "within" if worst <= TOLERANCE else "OVER"
    print(f"\nlargest gap {worst:.4f}: {verdict} the {TOLERANCE} tolerance")


if __name__ == "__main__":
    main()
