"""Where a build runs: here (the whole build, or one shard of it by hand), or as shards on Dask
that are then merged. ``run_build`` is what ``myrmb build-dataset`` calls; ``build`` and ``distributed``
each own one way, and neither imports the other."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from myrmb_data.build import BuildConfig, build_dataset
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.progress import StageTimer

EXECUTORS = ("local", "dask")


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N), 1 <= I <= N."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise MyRMBError(f"{setting('shard')} must be I/N (e.g. 1/4), got {text!r}") from None
    if n < 1 or not 1 <= i <= n:
        raise MyRMBError(f"{setting('shard', text)}: need 1 <= I <= N")
    return i, n


@dataclass(frozen=True)
class Execution:
    """Where a build runs: here (all of it, or one ``shard`` "I/N"), or as ``shards`` Dask tasks."""

    executor: str = "local"
    shard: str | None = None
    shards: int | None = None
    workers: int = 1
    scheduler: str | None = None
    shard_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise MyRMBError(f"unknown executor {self.executor!r}; valid: {', '.join(EXECUTORS)}")
        if self.executor == "dask" and self.shard is not None:
            raise MyRMBError(
                f"{setting('shard')} builds one shard by hand; {setting('executor', 'dask')} builds them all"
            )


def run_build(
    out: Path,
    cfg: BuildConfig,
    run: Execution,
    *,
    policies: dict[str, Path | None] | None = None,
    force: bool = False,
    timer: StageTimer | None = None,
    log=print,
) -> dict:
    """``myrmb build-dataset``: the build (or one shard of it) here, or its shards on Dask, then merged.
    Both paths refuse an existing ``out`` before any work."""
    if run.executor == "dask":
        from myrmb_data.build.distributed import build_with_dask

        return build_with_dask(
            out,
            cfg,
            policies,
            shards=run.shards,
            workers=run.workers,
            scheduler=run.scheduler,
            shard_dir=run.shard_dir,
            force=force,
            timer=timer,
            log=log,
        )
    shard = parse_shard(run.shard) if run.shard else None
    return build_dataset(
        out, cfg, policies, force=force, workers=run.workers, timer=timer, log=log, shard=shard
    )
