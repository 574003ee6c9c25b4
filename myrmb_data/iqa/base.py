"""What an IQA method is: its options, the scorer protocols its implementation meets, and the
``Method`` record the registry (``iqa.registry``) holds. Implementations import this module, never the
registry, so the registry can import them (when a method is made) without a cycle."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from myrmb_data.core.config import check_device, check_folder, check_settings, option
from myrmb_data.core.devices import DEVICE_HELP

# How an evaluation scores (``iqa.evaluate``, ``iqa.criteria``): the views' pooling, the fit before
# PLCC / RMSE and the normalisation of the scores; here, where the command line reads them without
# loading the scoring code.
VIEW_POOLS = ("mean", "min")
FITS = ("none", "logistic4")
NORMALISATIONS = ("paper", "minmax")


@dataclass(frozen=True)
class MethodOptions:
    """How a method runs: on which device, with which weight files, and LPIPS's backbone."""

    device: str = option("cpu", DEVICE_HELP, cli_default="auto", check=check_device)
    weights_dir: Path | None = option(None, "extra folder to look for weight files in", check=check_folder)
    net: str = option("alex", "LPIPS backbone", choices=lambda: tuple(LPIPS_NETS), label="LPIPS net")
    checkpoint: Path | None = option(None, "a learned method's checkpoint", cli=False)

    def __post_init__(self) -> None:
        check_settings(self)


class FRScorer(Protocol):
    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray: ...


class NRScorer(Protocol):
    def score(self, images: np.ndarray) -> np.ndarray: ...


class SampleScorer(Protocol):
    """Scores whole samples (all views, and z / history where the model takes them) at once."""

    def score_samples(self, dataset: Path, task: str, rows: np.ndarray, progress=None) -> np.ndarray: ...


@dataclass(frozen=True)
class Citation:
    """Who made a method, where it is described and what runs it: what its leaderboard entry shows."""

    title: str  # the method's name on the board
    authors: tuple[str, ...]
    paper: str = ""  # URL
    venue: str = ""
    architecture: str = ""
    code: str = ""  # URL of the implementation the toolkit runs (empty: this toolkit's own code)


@dataclass(frozen=True)
class WeightFile:
    """A pretrained weight file a method loads: its canonical name, the cache it lives in, where it is
    published and its checksum (``iqa.weights`` finds and checks it)."""

    key: str
    filename: str  # the canonical name
    cache: str  # "torch_hub", "pyiqa" or "clip"
    url: str
    sha256: str | None  # full digest, or the published prefix; None: the publisher gives none
    description: str
    # with no published checksum: the tensors (name, shape) the file must hold to be imported
    tensors: tuple[tuple[str, tuple[int, ...]], ...] = ()


# LPIPS's backbones by name, filled by its declaration (``iqa.builtins``); ``MethodOptions.net``'s choices
LPIPS_NETS: dict[str, WeightFile] = {}


@dataclass(frozen=True)
class Method:
    """An IQA method: one declaration of everything the toolkit knows about it (``iqa.builtins``)."""

    name: str
    kind: str  # "fr" or "nr"
    _: KW_ONLY
    higher_is_better: bool  # which way its raw score runs
    make: Callable[[MethodOptions], FRScorer | NRScorer | SampleScorer]
    weights: Callable[[MethodOptions], tuple[str, ...]] = lambda opts: ()
    description: str = ""
    scope: str = "view"  # "view": scored per view and pooled; "sample": a SampleScorer sees whole samples
    requires: tuple[str, str] | None = None  # (module, extra) of an optional dependency it imports
    # scores already on the labels' [0, 1] scale, higher = better: RMSE takes them as they are
    # (``criteria.normalise``; the paper's SSIM, CLIP-IQA+ and q-hat), where others are min-max normalised
    unit_scale: bool = False
    # the ``MethodOptions`` fields that change its scores: a result records them (LPIPS's backbone)
    options: tuple[str, ...] = ()
    # scores with a model trained per task, given by ``--checkpoint`` (``eval-iqa`` needs one per task)
    checkpoint: bool = False
    cite: Citation | None = None
    # weight files the method brings that the toolkit does not already know (``weights``' keys name them)
    weight_files: tuple[WeightFile, ...] = ()
