"""Where a build runs: here (the whole build, or one shard of it by hand), or as shards on Dask
that are then merged. ``run_build`` is what ``myrmb build-dataset`` calls; ``build`` and ``distributed``
each own one way, and neither imports the other."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from myrmb_data.build.config import BuildConfig
from myrmb_data.core.config import check_settings, option
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.progress import StageTimer
from myrmb_data.core.workers import default_workers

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

    workers: int | None = option(None, "processes (default: up to 2); Dask workers", minimum=1)
    shard: str | None = option(None, "build only shard I/N (1-based) into --out")
    executor: str = option("local", "dask: shards as Dask tasks", choices=EXECUTORS)
    shards: int | None = option(None, "with --executor dask: shard count (2 per worker)")
    scheduler: str | None = option(None, "with --executor dask: a scheduler address")
    shard_dir: Path | None = option(None, "shared folder for shards (<out>.shards)")

    def __post_init__(self) -> None:
        if self.workers is None:
            object.__setattr__(self, "workers", default_workers())
        check_settings(self)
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
    from myrmb_data.build.dataset import build_dataset  # torch: not for the command line's --help

    shard = parse_shard(run.shard) if run.shard else None
    return build_dataset(
        out, cfg, policies, force=force, workers=run.workers, timer=timer, log=log, shard=shard
    )
