"""``myrmb gradient-maps``: where a learned IQA model looks (the paper's gradient-map figure).

For one reference and each distortion type (at one level), the saliency of a view is the absolute
gradient of the predicted score with respect to that view's input pixels, maximised over the colour
channels, smoothed lightly and scaled to its 99th percentile; it is drawn over the view in a jet colour map.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import atomic_target, check_folder
from myrmb_data.iqa.learned import IQAConfig, load_iqa
from myrmb_data.store import DatasetFile


def saliency(model: torch.nn.Module, cfg: IQAConfig, sample: dict[str, np.ndarray]) -> tuple[float, dict]:
    """(predicted score, {view: (H, W) saliency in [0, 1]}) of one sample."""
    device = next(model.parameters()).device
    batch = {}
    for k, v in sample.items():
        t = torch.from_numpy(np.array(v))[None].to(device)  # np.array keeps a scalar 0-d
        if k.startswith("images/"):
            t = t.float().requires_grad_(True)
        batch[k] = t
    model.eval()
    score, _ = model(batch)
    score.sum().backward()
    maps = {}
    for v in cfg.views:
        g = batch[f"images/{v}"].grad[0].abs().amax(-1).cpu().numpy()
        g = cv2.GaussianBlur(g, (0, 0), 1.0)
        top = np.percentile(g, 99)
        maps[v] = np.clip(g / top, 0, 1) if top > 0 else np.zeros_like(g)
    return float(score.detach()[0]), maps


def overlay(image: np.ndarray, sal: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    heat = cv2.applyColorMap((sal * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
    return (image * (1 - alpha) + heat * alpha).astype(np.uint8)


def gradient_maps(
    checkpoint: Path,
    dataset: Path,
    out_dir: Path,
    ref_id: int | None = None,
    level: int = 3,
    split: str = "test",
    weights_dir: Path | None = None,
    *,
    device: str = "cpu",
    force: bool = False,
) -> list[Path]:
    """Write one PNG per distortion type (and the reference) plus ``overview.png``; returns the paths.

    Existing files of the same names are refused without ``force``, before any work."""
    if not 1 <= level <= 5:
        raise MyRMBError(f"{setting('level')} must be 1..5, got {level}")
    model, info, _ = load_iqa(checkpoint, weights_dir=weights_dir)
    model = model.to(device)
    cfg = IQAConfig(**info["config"])
    ref_id, samples = _samples(dataset, cfg, ref_id, level, split)
    out_dir = Path(out_dir)

    def png(name: str) -> str:
        return f"{cfg.task}-{ref_id:05d}-{name}-{0 if name == 'none' else level}.png"

    check_folder(out_dir, [png(n) for n, _, _ in samples] + ["overview.png"], force, [checkpoint, dataset])
    written, grid = [], []
    for name, q, sample in samples:
        score, maps = saliency(model, cfg, sample)
        tiles = [overlay(sample[f"images/{v}"], maps[v]) for v in cfg.views]
        grid.append((name, q, score, [sample[f"images/{v}"] for v in cfg.views], tiles))
        path = out_dir / png(name)
        with atomic_target(path, force) as tmp:
            tmp.write_bytes(cv2.imencode(".png", np.concatenate(tiles, 1)[..., ::-1])[1].tobytes())
        written.append(path)
    overview = out_dir / "overview.png"
    _overview(grid, cfg, ref_id, level, overview, force)
    return written + [overview]


def _samples(dataset: Path, cfg, ref_id: int | None, level: int, split: str) -> tuple[int, list]:
    """(the reference, [(distortion, q, sample)] of it clean and at ``level``); the first reference of
    ``split`` when ``ref_id`` is None."""
    with DatasetFile(dataset) as f:
        idx = f.index(cfg.task)
        refs, lv = idx["ref_id"].to_numpy(), idx["level"].to_numpy()
        if ref_id is None:
            candidates = refs[(idx["split"].to_numpy() == split) & (lv == 0)]
            if not len(candidates):
                raise MyRMBError(f"{dataset}: no {cfg.task}-level reference in split {split!r}")
            ref_id = int(candidates[0])
        rows = np.flatnonzero((refs == ref_id) & ((lv == 0) | (lv == level)))
        if not len(rows):
            raise MyRMBError(f"{dataset}: no {cfg.task}-level reference {ref_id}")
        q = f.column(cfg.task, "q", rows)
        samples = [
            (str(idx["distortion"].iat[r]), float(qr), f.sample(cfg.task, cfg.input_keys, int(r)))
            for r, qr in zip(rows, q)
        ]
    return ref_id, samples


def _overview(grid: list, cfg, ref_id: int, level: int, path: Path, force: bool) -> None:
    """The grid of every sample's views and saliency maps, as one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    nv = len(cfg.views)
    fig, axes = plt.subplots(len(grid), 2 * nv, figsize=(2 * 2 * nv, 2 * len(grid)), squeeze=False)
    for r, (name, q, score, images, tiles) in enumerate(grid):
        for c in range(nv):
            axes[r, 2 * c].imshow(images[c])
            axes[r, 2 * c + 1].imshow(tiles[c])
            if r == 0:
                axes[r, 2 * c].set_title(cfg.views[c], fontsize=8)
                axes[r, 2 * c + 1].set_title(f"{cfg.views[c]} saliency", fontsize=8)
        axes[r, 0].set_ylabel(f"{name}\nq {q:.2f} pred {score:.2f}", fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{cfg.task}-level reference {ref_id}, level {level}: input-gradient saliency", fontsize=9)
    fig.tight_layout()
    with atomic_target(path, force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
