"""Enter the baseline methods (and learned IQA checkpoints) into the leaderboard through `submit`,
the same path as anyone's submission.

    python baselines/submit.py myrmb.h5 [--methods psnr ssim ...] [--learned CKPT ...] [--board DIR]

For each method and task it writes the per-sample test scores and a metadata file to a temporary folder,
then calls ``myrmb_data.leaderboard.submit`` (with ``replace``), which keeps its own copy of both.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import pandas as pd

from myrmb_data.iqa.evaluate import per_sample_scores, select_rows
from myrmb_data.iqa.learned import IQAConfig, load_iqa, predict_rows
from myrmb_data.iqa.registry import get_method
from myrmb_data.leaderboard import submit
from myrmb_data.store import DatasetFile, dataset_digest
from myrmb_data.tasks import task_spec

HERE = Path(__file__).parent
# who made each method, its paper, venue, architecture and code: the registry's (``Method.cite``)


def non_image(task: str) -> str:
    """What a multi-modal model reads besides the views (the task inputs): "z", "z and skill history"."""
    names = {"z": "z", "history": "skill history"}
    return " and ".join(names[k] for k in task_spec(task).input_names)


def enter(preds: Path, meta: dict, dataset: Path, board: Path) -> None:
    meta_path = preds.with_suffix(".meta.json")
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    stored = submit(preds, meta_path, dataset, board, replace=True)
    rec = json.loads(stored.read_text())
    print(f"{stored.name}: SRCC {rec['result']['criteria']['srcc']:.4f}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--methods", nargs="*", default=["psnr", "ssim", "gmsd", "haarpsi"])
    ap.add_argument("--learned", nargs="*", type=Path, default=[], help="IQA checkpoints (train-iqa)")
    ap.add_argument("--board", type=Path, default=HERE.parent / "leaderboard")
    a = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory()
    out = Path(tmp.name)
    digest = dataset_digest(a.dataset)
    for m in a.methods:
        spec = get_method(m)
        cite = spec.cite
        for task in ("high", "low"):
            preds = out / f"{m}-{task}.csv"
            per_sample_scores(a.dataset, task, m).to_csv(preds, index=False, float_format="%.10g")
            meta = {
                "method": cite.title,
                "authors": list(cite.authors),
                "paper": cite.paper,
                "code": cite.code,
                "task": task,
                "reference": "full" if spec.kind == "fr" else "no",
                "higher_is_better": spec.higher_is_better,
                "dataset_digest": digest,
                "training_data": "none",
                "architecture": cite.architecture,
                "venue": cite.venue,
                "notes": "baseline, scored by the toolkit",
            }
            enter(preds, meta, a.dataset, a.board)
    for ckpt in a.learned:
        model, info, sha = load_iqa(ckpt)
        cfg = IQAConfig(**info["config"])
        with DatasetFile(a.dataset) as f:
            rows = select_rows(f, cfg.task, "test", False)
        scores = predict_rows(model, cfg, a.dataset, rows.index)
        cite = get_method("learned").cite
        label = (
            cite.title
            + (" (multi-modal)" if cfg.multimodal else "")
            + f", {info['training']['preset']} preset"
        )
        preds = out / f"learned-{'mm-' if cfg.multimodal else ''}{cfg.task}.csv"
        pd.DataFrame({"sample_id": rows.sample_id, "score": scores}).to_csv(
            preds, index=False, float_format="%.10g"
        )
        meta = {
            "method": label,
            "authors": list(cite.authors),
            "paper": cite.paper,
            "code": cite.code,
            "task": cfg.task,
            "reference": "no",
            "higher_is_better": True,
            "dataset_digest": digest,
            "training_data": "myrmb-train",
            "architecture": cite.architecture + (f" (+ {non_image(cfg.task)})" if cfg.multimodal else ""),
            "venue": "",
            "notes": f"checkpoint sha256 {sha[:16]}, best val loss {info['best_val_loss']:.5f}",
        }
        enter(preds, meta, a.dataset, a.board)


if __name__ == "__main__":
    main()
