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
PAPERS = {
    "psnr": ("PSNR", ["(classical)"], ""),
    "ssim": (
        "SSIM",
        ["Z. Wang", "A. C. Bovik", "H. R. Sheikh", "E. P. Simoncelli"],
        "https://doi.org/10.1109/TIP.2003.819861",
    ),
    "gmsd": (
        "GMSD (piq)",
        ["W. Xue", "L. Zhang", "X. Mou", "A. C. Bovik"],
        "https://doi.org/10.1109/TIP.2013.2293423",
    ),
    "haarpsi": (
        "HaarPSI (piq)",
        ["R. Reisenhofer", "S. Bosse", "G. Kutyniok", "T. Wiegand"],
        "https://doi.org/10.1016/j.image.2017.11.001",
    ),
    "vif": ("VIF (piq)", ["H. R. Sheikh", "A. C. Bovik"], "https://doi.org/10.1109/TIP.2005.859378"),
    "fsim": (
        "FSIM (piq)",
        ["L. Zhang", "L. Zhang", "X. Mou", "D. Zhang"],
        "https://doi.org/10.1109/TIP.2011.2109730",
    ),
    "lpips": (
        "LPIPS (alex)",
        ["R. Zhang", "P. Isola", "A. A. Efros", "E. Shechtman", "O. Wang"],
        "https://arxiv.org/abs/1801.03924",
    ),
    "dists": (
        "DISTS",
        ["K. Ding", "K. Ma", "S. Wang", "E. P. Simoncelli"],
        "https://arxiv.org/abs/2004.07728",
    ),
    "clipiqa+": ("CLIP-IQA+", ["J. Wang", "K. C. K. Chan", "C. C. Loy"], "https://arxiv.org/abs/2207.12396"),
}
# the code that computes each method's scores: piq's implementations where the toolkit calls piq, the
# reference implementations for the weighted metrics; empty where this toolkit's own code does (psnr, ssim)
PIQ = "https://github.com/photosynthesis-team/piq"
CODE = {
    "gmsd": PIQ,
    "haarpsi": PIQ,
    "vif": PIQ,
    "fsim": PIQ,
    "lpips": "https://github.com/richzhang/PerceptualSimilarity",
    "dists": PIQ,
    "clipiqa+": "https://github.com/IceClear/CLIP-IQA",
}
# (architecture, venue) for the board's RobustBench-style fields; none of these methods is trained on MyRMB
DESIGN = {
    "psnr": ("hand-crafted (pixel MSE)", ""),
    "ssim": ("hand-crafted (structural similarity)", "IEEE TIP 2004"),
    "gmsd": ("hand-crafted (gradient magnitude similarity deviation)", "IEEE TIP 2014"),
    "haarpsi": ("hand-crafted (Haar wavelet similarity)", "Signal Processing: Image Communication 2018"),
    "vif": ("hand-crafted (visual information fidelity)", "IEEE TIP 2006"),
    "fsim": ("hand-crafted (feature similarity)", "IEEE TIP 2011"),
    "lpips": ("AlexNet features + learned linear weights", "CVPR 2018"),
    "dists": ("VGG16 features + learned structure/texture weights", "IEEE TPAMI 2022"),
    "clipiqa+": ("CLIP ResNet-50 + learned prompts", "AAAI 2023"),
}
LEARNED_ARCHITECTURE = "ResNet-18 (GroupNorm) per view, features concatenated, MLP"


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
        name, authors, paper = PAPERS[m]
        spec = get_method(m)
        for task in ("high", "low"):
            preds = out / f"{m}-{task}.csv"
            per_sample_scores(a.dataset, task, m).to_csv(preds, index=False, float_format="%.10g")
            meta = {
                "method": name,
                "authors": authors,
                "paper": paper,
                "code": CODE.get(m, ""),
                "task": task,
                "reference": "full" if spec.kind == "fr" else "no",
                "higher_is_better": spec.higher_is_better,
                "dataset_digest": digest,
                "training_data": "none",
                "architecture": DESIGN[m][0],
                "venue": DESIGN[m][1],
                "notes": "baseline, scored by the toolkit",
            }
            enter(preds, meta, a.dataset, a.board)
    for ckpt in a.learned:
        model, info, sha = load_iqa(ckpt)
        cfg = IQAConfig(**info["config"])
        with DatasetFile(a.dataset) as f:
            rows = select_rows(f, cfg.task, "test", False)
        scores = predict_rows(model, cfg, a.dataset, rows.index)
        label = (
            "MyRMB multi-view IQA"
            + (" (multi-modal)" if cfg.multimodal else "")
            + f", {info['training']['preset']} preset"
        )
        preds = out / f"learned-{'mm-' if cfg.multimodal else ''}{cfg.task}.csv"
        pd.DataFrame({"sample_id": rows.sample_id, "score": scores}).to_csv(
            preds, index=False, float_format="%.10g"
        )
        meta = {
            "method": label,
            "authors": ["MyRMB toolkit"],
            "paper": "",
            "code": "",  # this toolkit: myrmb_data.iqa.learned
            "task": cfg.task,
            "reference": "no",
            "higher_is_better": True,
            "dataset_digest": digest,
            "training_data": "myrmb-train",
            "architecture": LEARNED_ARCHITECTURE + (f" (+ {non_image(cfg.task)})" if cfg.multimodal else ""),
            "venue": "",
            "notes": f"checkpoint sha256 {sha[:16]}, best val loss {info['best_val_loss']:.5f}",
        }
        enter(preds, meta, a.dataset, a.board)


if __name__ == "__main__":
    main()
