"""Options and argument types shared by the commands, each declared once.

A setting of a config dataclass (``BuildConfig``, ``EvalConfig``, ``MethodOptions``, ...) is its own
option (``cli.configs``); the ones here are those of the command line alone (outputs, ``--force``,
``--json``), and a config's settings that other commands take alone (``--seed``, ``--device``).
Choices come from their owners, so ``--help`` lists them and a typo is refused before any work. Every
owner the command line reads is free of torch, so that ``--help`` stays fast.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import typer

from myrmb_data.build.config import BuildConfig
from myrmb_data.cli.configs import option_of
from myrmb_data.core.config import check_folder
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import require_file
from myrmb_data.core.workers import default_workers
from myrmb_data.exports import FORMATS
from myrmb_data.iqa.base import MethodOptions
from myrmb_data.iqa.config import ALL_SPLITS, EvalConfig, IQAConfig
from myrmb_data.store import SPLITS
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import BUILD_PRESETS, IQA_PRESETS

Task = Literal[tuple(TASKS)]  # type: ignore[valid-type]
TaskOrBoth = Literal[(*TASKS, "both")]  # type: ignore[valid-type]
Split = Literal[(*SPLITS, ALL_SPLITS)]  # type: ignore[valid-type]
BuildPreset = Literal[BUILD_PRESETS]  # type: ignore[valid-type]
TrainPreset = Literal[IQA_PRESETS]  # type: ignore[valid-type]
ExportFormat = Literal[FORMATS]  # type: ignore[valid-type]

TaskOpt = option_of(IQAConfig, "task")
PolicyOpt = typer.Option(
    None,
    "--policy",
    help="TASK=CHECKPOINT, a task's reference policy (repeated: one per judge of a panel, and per task)",
)
PolicyHighOpt = typer.Option(None, "--policy-high", help="alias of --policy high=CHECKPOINT (kept for 0.2)")
PolicyLowOpt = typer.Option(None, "--policy-low", help="alias of --policy low=CHECKPOINT (kept for 0.2)")
ForceOpt = typer.Option(False, "--force", help="replace an existing output (kept until the new one is whole)")
SeedOpt = option_of(BuildConfig, "seed")
SourceOpt = option_of(BuildConfig, "source")
TrustOpt = option_of(BuildConfig, "trust_pickle")
DeviceOpt = option_of(BuildConfig, "device")
WorkersOpt = typer.Option(None, "--workers", min=1, help="processes (default: up to 2)")
# Inputs and the device are checked while the command line is parsed, so that a missing file or GPU is
# refused before a command imports torch (seconds); the readers check them again, with the same words.
DatasetOpt = typer.Option(
    Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file", callback=lambda p: require_file(p)
)
FileArg = typer.Argument(..., help="a MyRMB dataset file", callback=lambda p: require_file(p))
JsonOpt = typer.Option(False, "--json", help="print JSON")
WeightsDirOpt = option_of(MethodOptions, "weights_dir")
ClipWeightsDirOpt = typer.Option(
    None,
    "--weights-dir",
    help="where the CLIP weights are (clipiqa+)",
    callback=lambda p: p if p is None else check_folder(p, "--weights-dir"),
)
SplitOpt = option_of(EvalConfig, "split")
IncludeRefsOpt = option_of(EvalConfig, "include_references")
BoardOpt = typer.Option(Path("leaderboard"), "--board", help="the leaderboard folder")
SCORES_OUT_HELP = (
    "write the per-sample scores here, CSV sample_id,score, as submit takes them (both tasks: STEM-high.csv "
    "and STEM-low.csv)"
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
    return n if n is not None else default_workers()


def split_or_all(split: str) -> str | None:
    return None if split == ALL_SPLITS else split


@contextlib.contextmanager
def training_run(device: str) -> Iterator[tuple[str, object, bool]]:
    """(device, stage timer, is rank 0) of a training command on its resolved ``--device``, inside
    torchrun's process group when launched by it; only rank 0 shows progress."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.core.training import is_main, process_group

    with process_group(device) as dev:
        main = is_main()
        yield dev, StageTimer(quiet=not main), main
