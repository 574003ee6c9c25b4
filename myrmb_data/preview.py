"""Contact sheets: rows of samples, one column per view, each row labelled."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from myrmb_data.fileio import atomic_target
from myrmb_data.sources.base import ReferenceBatch
from myrmb_data.tasks import SKILLS

LABEL_H = 14


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    strip = np.full((LABEL_H, tile.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, text, (3, LABEL_H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([tile, strip])


def sample_label(batch: ReferenceBatch, i: int) -> str:
    a = batch.arrays
    if batch.task == "high":
        hist = "".join(str(int(t)) for t in a["history"][i])
        return f"#{i} {SKILLS[int(a['skill'][i])]} z={a['z'][i]:.3f} h={hist}"
    act = " ".join(f"{v:+.2f}" for v in a["action"][i])
    return f"#{i} z={a['z'][i]:.3f} a=[{act}]"


def contact_sheet(batch: ReferenceBatch, rows: list[int], scale: int = 2) -> np.ndarray:
    """An RGB image: one row per sample (its views side by side), with its label under it."""
    lines = []
    for i in rows:
        views = [batch.arrays[f"images/{v}"][i] for v in batch.spec.views]
        strip = np.hstack(views)
        strip = cv2.resize(strip, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        lines.append(_caption(strip, sample_label(batch, i) + "   views: " + ", ".join(batch.spec.views)))
    return np.vstack(lines)


def write_png(path: Path, rgb: np.ndarray, force: bool = True) -> None:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    with atomic_target(Path(path), force) as tmp:
        tmp.write_bytes(buf.tobytes())
