"""The shipped judges: frozen reference policies this project trained once, as the paper's judge is.

A build labels with them, without training, wherever its configuration is the one they were trained for
(``training_description``: task, source, seed, training, network). They ship as the data package
``myrmb_judges`` (``judges/`` in the repository, installed by ``./setup.sh``), as spaCy ships its models.
Each file is a reference-policy checkpoint whose large weight tensors are stored in fp16 (``freeze``);
the stored weights *are* the judge, loaded into an fp32 network, so labels are computed in fp32. Their
SHA-256 are pinned here: a missing, altered or foreign file is one line, never a silent retrain.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from myrmb_data.core import checkpoints
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import check_writable, file_sha256, require_file
from myrmb_data.judges.reference import CHECKPOINT_FORMAT, description_key, training_description
from myrmb_data.tasks.presets import PRESETS

PACKAGE = "myrmb_judges"  # the import name; the distribution is myrmb-judges
FOLDER_VARIABLE = "MYRMB_JUDGES"  # a folder that holds the files instead of the installed package
PANEL_VERSION = "1"  # a new panel is a new version, never an edit of this one
FP16_MIN_VALUES = 1024  # tensors this large are stored in fp16 (99.8% of a judge); the rest stay fp32
INSTALL_HINT = (
    "./setup.sh installs them (pip install ./judges from a MyRMB checkout); or train your own judges "
    "(build-dataset --train-judges)"
)


@dataclass(frozen=True)
class FrozenJudge:
    task: str
    seed: int
    key: str  # ``description_key`` of the training description it was trained from
    sha256: str  # of the stored file
    fp32_sha256: str  # of the checkpoint ``myrmb train-reference-policy`` wrote, before ``freeze``

    @property
    def filename(self) -> str:
        return f"{self.task}-{self.seed}.pt"


# The shipped panel: the paper preset's judges (``tasks.presets``, each task's ``shipped``), version 1.
PANEL: tuple[FrozenJudge, ...] = tuple(
    FrozenJudge(task, j.seed, j.key, j.sha256, j.fp32_sha256)
    for task, row in PRESETS["paper"].tasks.items()
    for j in row.shipped
)


def shipped_for(task: str, source, seed: int, train, *, device: str = "cpu") -> FrozenJudge | None:
    """The shipped judge trained from exactly this configuration, if there is one."""
    key = description_key(training_description(task, source, seed, train, device=device))
    return next((j for j in PANEL if j.task == task and j.seed == seed and j.key == key), None)


def package_dir() -> Path | None:
    """Where the shipped judges lie: ``$MYRMB_JUDGES``, else the installed ``myrmb_judges`` package
    (None: neither)."""
    if os.environ.get(FOLDER_VARIABLE):
        return Path(os.environ[FOLDER_VARIABLE])
    spec = importlib.util.find_spec(PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def locate(judge: FrozenJudge) -> Path:
    """The installed file of ``judge``, verified against its pinned SHA-256."""
    root = package_dir()
    if root is None:
        raise MyRMBError(
            f"the shipped {judge.task}-level judge {judge.seed} is needed, but the package {PACKAGE} "
            f"(the shipped judges) is not installed: {INSTALL_HINT}"
        )
    path = require_file(root / judge.filename, "shipped judge")
    check(path, judge)
    return path


def check(path: Path, judge: FrozenJudge, sha256: str | None = None) -> None:
    """Refuse ``path`` unless its SHA-256 (``sha256``, where already computed) is ``judge``'s pinned one."""
    found = sha256 or file_sha256(path)
    if found != judge.sha256:
        raise MyRMBError(
            f"{path}: sha256 {found[:16]}..., but the shipped {judge.task}-level judge {judge.seed} is "
            f"{judge.sha256[:16]}... (the file was altered or replaced); reinstall the judges: {INSTALL_HINT}"
        )


def status() -> list[dict]:
    """Each shipped judge: its file, pinned SHA-256 and state (ok, missing, altered)."""
    root = package_dir()
    rows = []
    for j in PANEL:
        path = root / j.filename if root else None
        if path is None or not path.is_file():
            state = "missing"
        else:
            state = "ok" if file_sha256(path) == j.sha256 else "altered"
        rows.append(
            {
                "task": j.task,
                "seed": j.seed,
                "file": j.filename,
                "sha256": j.sha256,
                "state": state,
                "path": str(path) if path else f"({PACKAGE} not installed)",
            }
        )
    return rows


def freeze(src: Path, out: Path, *, force: bool = False) -> tuple[str, dict]:
    """Write ``src`` (a reference-policy checkpoint) as a shippable judge: every floating tensor of at
    least ``FP16_MIN_VALUES`` values rounded to fp16, the rest as they are; returns (SHA-256, info).

    fp16 halves the file; rounding moves the labels far less than another training does (measured on
    this project's judges: Spearman 0.999999 against the fp32 weights, median relative ED difference
    5e-4), and from then on the rounded weights are the judge."""
    check_writable(out, force, [src])
    info, payload = checkpoints.read(src, CHECKPOINT_FORMAT, "reference-policy", ("state_dict",))
    state = {}
    for name, t in payload["state_dict"].items():
        big = t.is_floating_point() and t.numel() >= FP16_MIN_VALUES
        if big and not torch.isfinite(t).all():
            raise MyRMBError(f"{src}: {name} has non-finite weights")
        if big and t.abs().max() > torch.finfo(torch.float16).max:
            raise MyRMBError(f"{src}: {name} has weights beyond fp16's range")
        state[name] = t.to(torch.float16) if big else t
    info = {
        **info,
        "stored": {
            "fp16_min_values": FP16_MIN_VALUES,
            "dtype": "float16 for tensors of at least that many values, the rest as trained",
            "from_sha256": file_sha256(src),
        },
    }
    return checkpoints.save(out, info, {"state_dict": state}, force=force), info
