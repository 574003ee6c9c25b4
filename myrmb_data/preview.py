"""Contact sheets: rows of samples, one column per view, each row labelled."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target, check_writable
from myrmb_data.heads import Categorical
from myrmb_data.sources.base import ReferenceBatch
from myrmb_data.tasks import SKILLS, task_spec

LABEL_H = 14


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    strip = np.full((LABEL_H, tile.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, text, (3, LABEL_H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([tile, strip])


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
    clean = _caption(_caption(clean, "clean reference"), "level 0")
    rows = []
    for name, spec in DISTORTIONS.items():
        tiles = [clean]  # the same clean tile opens every row, to compare each level against
        for level in range(1, len(spec.levels) + 1):
            res = distort(image[None], name, level, seed=seed, keys=[key])
            params = {k: float(v[0]) for k, v in res.params.items()}
            tile = cv2.resize(res.images[0], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            tile = _caption(tile, f"{name} L{level}")
            tiles.append(_caption(tile, _param_text(params)))
        rows.append(np.hstack(tiles))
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
        raise MyRMBError(f"--index must be >= 0, got {index}")
    check_writable(out, force)
    batch = source.references(spec.name, [index], seed)
    image = batch.arrays[f"images/{view}"][0]
    write_png(out, distortion_sheet(image, seed, (spec.name, index, view)), force)
