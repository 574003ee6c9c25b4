"""``myrmb references``: a source's clean samples of one task, written to a references file.

Apart from ``build`` because it needs no reference policy, so it runs without starting torch."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from myrmb_data.core.devices import physical_memory
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import check_writable
from myrmb_data.core.progress import StageTimer
from myrmb_data.sources.base import ReferenceSource
from myrmb_data.store import write_references
from myrmb_data.tasks import task_spec


def write_reference_file(
    source: ReferenceSource,
    task: str,
    count: int,
    out: Path,
    *,
    seed: int = 0,
    workers: int = 1,
    force: bool = False,
    timer: StageTimer | None = None,
) -> None:
    """``myrmb references``: ``count`` clean references of ``task`` into an HDF5 references file
    (rendered in memory, then written: a count whose samples exceed this machine's memory is refused
    before any work)."""
    spec = task_spec(task)
    need = count * sum(np.dtype(f.dtype).itemsize * math.prod(f.shape) for f in spec.all_features)
    have = physical_memory()
    if have is not None and need > have:
        raise MyRMBError(
            f"{setting('count', count)}: {count:,} {task}-level references take {need / 2**30:,.1f} GiB in "
            "memory, "
            f"more than this machine's {have / 2**30:.1f} GiB; ask for fewer"
        )
    check_writable(out, force)
    timer = timer or StageTimer(show=False)
    with timer.stage(f"render {task}", count) as step:
        batch = source.references(spec.name, range(count), seed, workers=workers, progress=step)
    with timer.stage("write"):
        attrs = {"source": source.describe(), "seed": seed, "count": count}
        write_references(out, batch, attrs, force=force)
