"""Options and argument types shared by the commands, each declared once.

Choices come from their owners (tasks, splits, presets, compressions, methods, export formats), so
``--help`` lists them and a typo is refused before any work. The few whose owners import torch
(precision, executor, IQA model, variant) are spelled here, so that ``--help`` stays fast, and
``tests/test_structure.py`` checks them against the owners.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import typer

from myrmb_data.core.devices import DEVICE_HELP, resolve_device
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import require_file, require_folder
from myrmb_data.exports import FORMATS
from myrmb_data.iqa.base import FITS, NORMALISATIONS, VIEW_POOLS
from myrmb_data.iqa.builtins import LPIPS_NETS
from myrmb_data.iqa.registry import METHODS
from myrmb_data.store import COMPRESSIONS, SPLITS
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import BUILD_PRESETS, IQA_PRESETS, PRESETS, samples

Task = Literal[tuple(TASKS)]  # type: ignore[valid-type]
TaskOrBoth = Literal[(*TASKS, "both")]  # type: ignore[valid-type]
Split = Literal[(*SPLITS, "all")]  # type: ignore[valid-type]
BuildPreset = Literal[BUILD_PRESETS]  # type: ignore[valid-type]
TrainPreset = Literal[IQA_PRESETS]  # type: ignore[valid-type]
BUILD_PRESET_HELP = "; ".join(f"{p}: {samples(PRESETS[p]):,} samples" for p in BUILD_PRESETS)
Compression = Literal[tuple(COMPRESSIONS)]  # type: ignore[valid-type]
ExportFormat = Literal[FORMATS]  # type: ignore[valid-type]
Precision = Literal["auto", "fp32", "bf16"]  # devices.PRECISIONS
Normalisation = Literal[NORMALISATIONS]  # type: ignore[valid-type]
ViewPool = Literal[VIEW_POOLS]  # type: ignore[valid-type]
Fit = Literal[FITS]  # type: ignore[valid-type]
Net = Literal[tuple(LPIPS_NETS)]  # type: ignore[valid-type]
Executor = Literal["local", "dask"]  # execution.EXECUTORS
IQAModel = Literal["mviqa", "clipiqa+"]  # iqa.learned.MODELS
Variant = Literal["baseline", "quality", "confidence"]  # confidence.VARIANTS

TaskOpt = typer.Option(
    next(iter(TASKS)), "--task", help=" or ".join(f"{t} ({spec.description})" for t, spec in TASKS.items())
)
JudgesOpt = typer.Option(
    None,
    "--judges",
    min=1,
    help="judges per task, of seeds SEED..SEED+K-1 (default: the preset's, paper 3, tiny 1); with K > 1 "
    "the label is the panel's (each judge's ED over its spread, averaged) and every judge's ED is stored",
    show_default=False,
)
TrainJudgesOpt = typer.Option(
    False,
    "--train-judges",
    help="train the judges (or take them from the cache) even where the shipped judges were trained for "
    "this build (myrmb weights status lists them)",
)
PolicyOpt = typer.Option(
    None,
    "--policy",
    help="TASK=CHECKPOINT, a task's reference policy (repeated: one per judge of a panel, and per task)",
)
PolicyHighOpt = typer.Option(None, "--policy-high", help="alias of --policy high=CHECKPOINT (kept for 0.2)")
PolicyLowOpt = typer.Option(None, "--policy-low", help="alias of --policy low=CHECKPOINT (kept for 0.2)")
SeedOpt = typer.Option(0, "--seed", min=0, help="dataset seed")
SourceOpt = typer.Option(
    "synthetic",
    "--source",
    help="synthetic (synthetic:v6: another world version), luo-raw:PATH, rlds:PATH, or high=SPEC,low=SPEC",
)
TrustOpt = typer.Option(
    False, "--trust-pickle", help="allow pickled source files (luo-raw): they can run code"
)
ForceOpt = typer.Option(False, "--force", help="replace an existing output (kept until the new one is whole)")
WorkersOpt = typer.Option(None, "--workers", min=1, help="processes (default: up to 2)")
# Inputs and the device are checked while the command line is parsed, so that a missing file or GPU is
# refused before a command imports torch (seconds); the readers check them again, with the same words.
DatasetOpt = typer.Option(
    Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file", callback=lambda p: require_file(p)
)
FileArg = typer.Argument(..., help="a MyRMB dataset file", callback=lambda p: require_file(p))
DeviceOpt = typer.Option("auto", "--device", help=DEVICE_HELP, callback=resolve_device)
JsonOpt = typer.Option(False, "--json", help="print JSON")


def _weights_folder(value: Path | None) -> Path | None:
    """A --weights-dir the user names must be a folder, whether or not the method reads it."""
    return None if value is None else require_folder(value, "--weights-dir")


WeightsDirOpt = typer.Option(
    None, "--weights-dir", help="extra folder to look for weight files in", callback=_weights_folder
)
ClipWeightsDirOpt = typer.Option(
    None, "--weights-dir", help="where the CLIP weights are (clipiqa+)", callback=_weights_folder
)
SplitOpt = typer.Option("test", "--split", help="the split to score")
IncludeRefsOpt = typer.Option(False, "--include-references", help="score the references too")
BoardOpt = typer.Option(Path("leaderboard"), "--board", help="the leaderboard folder")
# eval-iqa's scoring choices
NetOpt = typer.Option("alex", "--net", help="LPIPS backbone")
ViewPoolOpt = typer.Option("mean", "--view-pool", help="pool the views' scores")
FitOpt = typer.Option("none", "--fit", help="the fit before PLCC and RMSE")
NormaliseOpt = typer.Option(
    "paper",
    "--normalise",
    help="scores onto the labels' scale for RMSE: paper (min-max only where a method's scores are not "
    "already in [0, 1], higher better) or minmax (every method)",
)
BootstrapOpt = typer.Option(
    1000, "--bootstrap", min=0, max=100_000, help="bootstrap resamples over references (0: none)"
)
LabelsOpt = typer.Option(
    None, "--labels", help="score against these labels (task,sample_id,q; `myrmb judge-agreement --out`)"
)
SCORES_OUT_HELP = (
    "write the per-sample scores here, CSV sample_id,score, as submit takes them (both tasks: STEM-high.csv "
    "and STEM-low.csv)"
)
METHOD_HELP = (
    f"an IQA method: a built-in ({', '.join(m for m in METHODS if m != 'learned')}), learned (with "
    "--checkpoint) or pyiqa:NAME (any pyiqa metric); `myrmb methods --ready` lists what runs here"
)


def policies(
    specs: list[str] | None, high: list[Path] | None, low: list[Path] | None
) -> dict[str, list[Path]]:
    """``--policy TASK=PATH`` (repeated) and the older ``--policy-high`` / ``--policy-low``, as task ->
    checkpoints in the order given; a task the registry does not know is one line."""
    from myrmb_data.tasks import TASKS

    out: dict[str, list[Path]] = {}
    for spec in specs or []:
        task, sep, path = spec.partition("=")
        if not sep or not path:
            raise MyRMBError(f"--policy {spec!r}: expected TASK=CHECKPOINT, e.g. low=judge.pt")
        if task not in TASKS:
            raise MyRMBError(f"--policy {spec!r}: unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
        out.setdefault(task, []).append(Path(path))
    for task, paths in (("high", high), ("low", low)):
        out.setdefault(task, []).extend(paths or [])
    return {t: p for t, p in out.items() if p}


def workers(n: int | None) -> int:
    """``--workers``, or up to 2 processes by default."""
    return n if n is not None else min(2, os.cpu_count() or 1)


def split_or_all(split: str) -> str | None:
    return None if split == "all" else split


@contextlib.contextmanager
def training_run(device: str) -> Iterator[tuple[str, object, bool]]:
    """(device, stage timer, is rank 0) of a training command on its resolved ``--device``, inside
    torchrun's process group when launched by it; only rank 0 shows progress."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.core.training import is_main, process_group

    with process_group(device) as dev:
        main = is_main()
        yield dev, StageTimer(quiet=not main), main
