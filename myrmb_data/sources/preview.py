"""Contact sheets: rows of samples, one column per view, each row labelled."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import atomic_target, check_writable
from myrmb_data.sources.base import ReferenceBatch
from myrmb_data.tasks import SKILLS, task_spec
from myrmb_data.tasks.heads import Categorical

LABEL_H = 20  # a caption line, in pixels
FONT_SCALE = 0.45  # OpenCV's Hershey simplex at this size: about 13 px capitals, readable at 100%


def _wrap(text: str, width: int) -> list[str]:
    """``text`` in lines that fit ``width`` pixels, broken at spaces."""
    lines: list[str] = []
    for word in text.split(" "):
        trial = f"{lines[-1]} {word}" if lines else word
        fits = cv2.getTextSize(trial, cv2.FONT_HERSHEY_SIMPLEX, FONT_SCALE, 1)[0][0] <= width - 6
        if lines and fits:
            lines[-1] = trial
        else:
            lines.append(word)
    return lines


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    """``tile`` with ``text`` under it, wrapped to the tile's width."""
    lines = _wrap(text, tile.shape[1])
    strip = np.full((LABEL_H * len(lines), tile.shape[1], 3), 255, np.uint8)
    for i, line in enumerate(lines):
        y = LABEL_H * (i + 1) - 6
        cv2.putText(strip, line, (3, y), cv2.FONT_HERSHEY_SIMPLEX, FONT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([tile, strip])


def _row(tiles: list[np.ndarray]) -> np.ndarray:
    """Tiles side by side, the shorter ones padded white below (their captions may wrap differently)."""
    height = max(t.shape[0] for t in tiles)
    return np.hstack(
        [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0)), constant_values=255) for t in tiles]
    )


def sample_label(batch: ReferenceBatch, i: int) -> str:
    a, spec = batch.arrays, batch.spec
    label = a[spec.label][i]
    if isinstance(spec.head, Categorical):
        text = f"#{i} {spec.head.classes[int(label)]} z={a['z'][i]:.3f}"
        return text + (f" after {history_text(a['history'][i])}" if "history" in a else "")
    act = " ".join(f"{v:+.2f}" for v in label)
    return f"#{i} z={a['z'][i]:.3f} a=[{act}]"


def history_text(history: np.ndarray) -> str:
    """The skill history as words, oldest first, padding left out: ``route > pickup``, or ``no skill yet``."""
    names = [SKILLS[int(t) - 1] for t in history if int(t) > 0]  # token k + 1 is skill k; 0 pads
    return " > ".join(names) if names else "no skill yet"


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


_SHORT = {
    "noise_sigma": "noise",
    "blur_sigma": "blur",
    "motion_length": "len",
    "motion_angle": "ang",
    "jpeg_quality": "q",
}


def _param_text(params: dict[str, float]) -> str:
    return " ".join(f"{_SHORT.get(k, k)}={v:.3g}" for k, v in params.items())


def distortion_sheet(image: np.ndarray, seed: int, key: tuple, scale: int = 2) -> np.ndarray:
    """Rows: distortion types; columns: the clean image, then levels 1..5, each tile captioned with the
    parameters it used."""
    from myrmb_data.distortions import DISTORTIONS, distort

    clean = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    rows = []
    for name, spec in DISTORTIONS.items():
        # the clean tile opens every row, to compare each level against, captioned with the row's type
        tiles = [_caption(clean, f"level 0 (clean); row: {name} = {spec.description}")]
        for level in range(1, len(spec.levels) + 1):
            res = distort(image[None], name, level, seed=seed, keys=[key])
            params = {k: float(v[0]) for k, v in res.params.items()}
            tile = cv2.resize(res.images[0], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            tiles.append(_caption(tile, f"{name} level {level}: {_param_text(params)}"))
        rows.append(_row(tiles))
    width = max(r.shape[1] for r in rows)
    return np.vstack(
        [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    )


def preview_sheet(
    source, task: str, out: Path, *, count: int = 8, seed: int = 0, force: bool = False
) -> None:
    """``myrmb preview``: a contact sheet of ``count`` samples of the source's preview stream."""
    spec = task_spec(task)
    check_writable(out, force)
    batch = source.references(spec.name, range(count), seed, stream="preview")
    write_png(out, contact_sheet(batch, list(range(count))), force)


def distortions_sheet(
    source,
    task: str,
    out: Path,
    *,
    view: str | None = None,
    index: int = 0,
    seed: int = 0,
    force: bool = False,
) -> None:
    """``myrmb show-distortions``: every type (rows) at every level (columns) on one reference view."""
    spec = task_spec(task)
    view = view or spec.views[0]
    if view not in spec.views:
        raise MyRMBError(f"task {task!r} has no view {view!r}; its views: {', '.join(spec.views)}")
    if index < 0:
        raise MyRMBError(f"{setting('index')} must be >= 0, got {index}")
    check_writable(out, force)
    batch = source.references(spec.name, [index], seed)
    image = batch.arrays[f"images/{view}"][0]
    write_png(out, distortion_sheet(image, seed, (spec.name, index, view)), force)
