"""pyiqa (IQA-PyTorch) metrics by name: ``eval-iqa --method pyiqa:NAME`` (extra ``pyiqa``).

``pyiqa.create_metric(NAME)`` on the chosen device; a full-reference metric is called on (distorted,
reference) CHW float tensors in [0, 1], a no-reference one on the distorted view; the direction is the
metric's own ``lower_better``; views are pooled like the built-in methods. pyiqa downloads the weights a
metric needs on first use: where there is no network that fails, and the metric stops with one line
naming it and pyiqa's cache folder, as the built-in methods do (no fallback, no random weights).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from myrmb_data.core.errors import MyRMBError, require_extra, setting
from myrmb_data.core.images import to_unit

PREFIX = "pyiqa:"
BATCH = 32
# pyiqa 0.1.16's metrics that load no weight file: each was created with every download refused
# (``no_downloads``), as ``tests/test_iqa_external.py`` does again for each; the other metrics need a
# file that pyiqa or torchvision downloads on first use.
WEIGHT_FREE = frozenset(
    {"ssim", "ssimc", "psnr", "psnry", "fsim", "ms_ssim", "vif", "gmsd", "nlpd", "vsi", "cw_ssim", "mad"}
    | {"piqe", "entropy"}
)


# the smallest view side a weight-free metric scores (pyiqa 0.1.16's ms_ssim: four halvings under an
# 11 px window; 160 px fails, 161 px scores); ``tests/test_defects.py`` measures each against 128 px
MIN_SIDE = {"ms_ssim": 161}


def pyiqa_caches() -> tuple[str, str]:
    """The folders pyiqa's weight files go in: its own cache and torch hub's checkpoints."""
    import torch.hub
    from pyiqa.utils.download_util import DEFAULT_CACHE_DIR

    return str(DEFAULT_CACHE_DIR), str(Path(torch.hub.get_dir()) / "checkpoints")


class DownloadRefused(Exception):
    """A weight file pyiqa (or torchvision inside it) would have downloaded: ``url`` into ``path``."""

    def __init__(self, url: str, path: str) -> None:
        super().__init__(url)
        self.url, self.path = url, Path(path)


@contextlib.contextmanager
def no_downloads() -> Iterator[None]:
    """Refuse every download torch.hub and pyiqa would start while the block runs (the toolkit downloads
    no weights), so that a missing file is named exactly, wherever its library keeps it."""
    import torch.hub
    from pyiqa.utils import download_util

    def refuse(url, dst, *args, **kwargs):
        raise DownloadRefused(url, dst)

    saved = torch.hub.download_url_to_file, download_util.download_url_to_file
    torch.hub.download_url_to_file = download_util.download_url_to_file = refuse
    try:
        yield
    finally:
        torch.hub.download_url_to_file, download_util.download_url_to_file = saved


def _pyiqa():
    return require_extra("pyiqa", "pyiqa", setting("method", "pyiqa:NAME"))


def configs() -> dict[str, dict]:
    """pyiqa's metric table: name -> {metric_mode, lower_better, ...}."""
    _pyiqa()
    from pyiqa.default_model_configs import DEFAULT_CONFIGS

    return DEFAULT_CONFIGS


def make_method(name: str):
    """The registry's ``Method`` for ``pyiqa:NAME``."""
    from myrmb_data.iqa.base import Method

    metric = name[len(PREFIX) :]
    table = configs()
    if metric not in table:
        raise MyRMBError(
            f"unknown pyiqa metric {metric!r}; pyiqa {_pyiqa().__version__} has {len(table)}, "
            "listed by `myrmb methods`"
        )
    conf = table[metric]
    return Method(
        name,
        "fr" if conf.get("metric_mode") == "FR" else "nr",
        higher_is_better=not conf.get("lower_better", False),
        make=lambda o: PyiqaScorer(metric, o.device),
        description=f"pyiqa.create_metric({metric!r})",
        requires=("pyiqa", "pyiqa"),
    )


class PyiqaScorer:
    """One pyiqa metric; ``score_group`` (full-reference) or ``score`` (no-reference)."""

    def __init__(self, metric: str, device: str = "cpu") -> None:
        pyiqa = _pyiqa()
        from pyiqa.utils.download_util import DEFAULT_CACHE_DIR

        try:  # pyiqa prints its "Downloading: ..." before the download it is refused: not the user's
            with no_downloads(), contextlib.redirect_stdout(io.StringIO()):
                self.metric = pyiqa.create_metric(metric, device=torch.device(device))
        except DownloadRefused as exc:
            raise MyRMBError(
                f"pyiqa metric {metric!r} needs {exc.path.name} in {exc.path.parent} (published at "
                f"{exc.url}); the toolkit downloads no weights: fetch it where you have a network and put "
                "it there"
            ) from None
        except Exception as exc:  # another hub's refused download, a missing module or file
            msg = " ".join(str(exc).split())[:200]
            raise MyRMBError(
                f"pyiqa metric {metric!r} could not be created ({type(exc).__name__}: {msg}); a metric's "
                f"weights are fetched by pyiqa on first use, into {DEFAULT_CACHE_DIR} or "
                "$TORCH_HOME/hub/checkpoints: fetch them where you have a network"
            ) from None
        self.name = metric
        self.lower_better = bool(self.metric.lower_better)
        self.device = device

    @torch.inference_mode()
    def _run(self, *images: torch.Tensor) -> np.ndarray:
        try:
            return self.metric(*images).detach().reshape(-1).double().cpu().numpy()
        except (RuntimeError, ValueError, IndexError) as exc:  # e.g. ms_ssim's five scales on 128 px
            h, w = images[0].shape[-2:]
            msg = " ".join(str(exc).split())[:160]
            raise MyRMBError(
                f"pyiqa metric {self.name!r} cannot score {h}x{w} views ({type(exc).__name__}: {msg})"
            ) from None

    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        out = []
        for a in range(0, len(dist), BATCH):
            d = to_unit(dist[a : a + BATCH], self.device)
            out.append(self._run(d, to_unit(ref[None], self.device).expand_as(d)))
        return np.concatenate(out)

    def score(self, images: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [self._run(to_unit(images[a : a + BATCH], self.device)) for a in range(0, len(images), BATCH)]
        )
