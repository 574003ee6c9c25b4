"""``myrmb build-dataset --executor dask``: the shards of a build as Dask tasks, then one merge.

1. The reference policies are resolved once, here (loaded, taken from the cache, or trained), and copied
   into the shard folder, which every worker must be able to read and write (a shared file system).
2. Each shard is one task, ``build_shard``, that writes ``shard-i-of-N.h5`` through a temporary name and a
   rename; Dask retries a task whose worker died, and the retry starts the shard over.
3. Shards already complete in the folder (an earlier, interrupted run of the same configuration) are
   kept, not rebuilt.
4. When every task has finished, ``shards.merge`` writes the dataset.

The client is a ``LocalCluster`` of worker processes on loopback (``--workers K``), or any running
scheduler (``--scheduler tcp://host:8786``: one started by hand, by dask-jobqueue on SLURM, or by
dask-kubernetes). Dask is an optional extra: ``pip install 'myrmb[dask]'``.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

from myrmb_data.build.config import BuildConfig
from myrmb_data.build.dataset import build_attrs, build_dataset, checkpoint_list, resolve_panel
from myrmb_data.build.shards import config_of, merge, shard_matches
from myrmb_data.core.errors import MyRMBError, require_extra, setting
from myrmb_data.core.fileio import TEMP_SUFFIX, atomic_target, check_writable, make_folder
from myrmb_data.core.progress import StageTimer
from myrmb_data.sources import get_source
from myrmb_data.tasks import TASKS


def shard_path(folder: Path, index: int, count: int) -> Path:
    return Path(folder) / f"shard-{index}-of-{count}.h5"


def build_shard(out: str, cfg: BuildConfig, policies: dict[str, list[str]], index: int, count: int) -> str:
    """One Dask task: build shard ``index``/``count`` at ``out`` (starting over if a half file is there).

    The labels run on ``cfg.label_threads`` torch threads whatever the worker has, so they match the
    single-machine build bit for bit."""
    build_dataset(
        Path(out),
        cfg,
        {t: [Path(p) for p in paths] for t, paths in policies.items()},
        force=True,
        timer=StageTimer(quiet=True),
        log=lambda *_: None,
        shard=(index, count),
    )
    return out


def _client(workers: int, scheduler: str | None):
    distributed = require_extra("dask.distributed", "dask", setting("executor", "dask"))
    Client, LocalCluster = distributed.Client, distributed.LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as exc:
            raise MyRMBError(f"cannot reach the Dask scheduler at {scheduler} ({exc})") from None
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    return Client(cluster), cluster


def build_with_dask(
    out: Path,
    cfg: BuildConfig,
    policies: dict[str, Path | None] | None = None,
    shards: int | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    shard_dir: Path | None = None,
    force: bool = False,
    timer: StageTimer | None = None,
    log=print,
    client=None,
    retries: int = 3,
) -> dict:
    """Build ``out`` from ``shards`` Dask tasks (default: 2 per worker) and merge them."""
    as_completed = require_extra("dask.distributed", "dask", setting("executor", "dask")).as_completed

    out = Path(out)
    check_writable(out, force)
    timer = timer or StageTimer()
    shards = 2 * workers if shards is None else shards
    if shards < 1:
        raise MyRMBError(f"{setting('shards')} must be >= 1, got {shards}")
    folder = Path(shard_dir) if shard_dir else out.with_name(out.name + ".shards")
    make_folder(folder)
    _check_shard_folder(folder)
    source = get_source(cfg.source, cfg.trust_pickle)
    policies = policies or {}
    cfg = cfg.sized(len(checkpoint_list(v)) for v in policies.values())
    panel = {
        t: resolve_panel(t, cfg, source, policies.get(t), timer=timer, workers=workers, log=log)
        for t in TASKS
    }
    shipped = _ship_policies(panel, folder)
    config = config_of(build_attrs(cfg, source, panel))
    paths = [shard_path(folder, i, shards) for i in range(1, shards + 1)]
    todo = [i for i in range(1, shards + 1) if not shard_matches(paths[i - 1], config, i, shards)]
    if len(todo) < shards:
        log(f"{shards - len(todo)} of {shards} shards already complete in {folder}; building the rest")
    own = None
    if client is None:
        client, own = _client(workers, scheduler)
    try:
        _run_shards(client, todo, paths, cfg, shipped, shards, config, retries, timer, log, as_completed)
    finally:
        if own is not None:
            client.close()
            own.close()
    with timer.stage("merge"):
        summary = merge(paths, out, force=force, timer=timer)
    kept = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    log(
        f"the shards stay in {folder} ({kept / 1e6:.1f} MB): a rerun with the same settings only merges "
        "them; delete the folder once you no longer need that"
    )
    return {**summary, "shard_dir": str(folder)}


_SHARD_FILES = re.compile(r"shard-\d+-of-\d+\.h5|policy-.+-[0-9a-f]{16}\.pt|\..+" + re.escape(TEMP_SUFFIX))


def _check_shard_folder(folder: Path) -> None:
    """A shard folder holds only what builds write there (shards, judges, a dead writer's temporaries):
    a folder of other files is refused, never written into."""
    foreign = sorted(p.name for p in folder.iterdir() if not _SHARD_FILES.fullmatch(p.name))
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise MyRMBError(
            f"{folder}: holds files no build wrote ({shown}); give a new folder, or an earlier build's "
            "shard folder, as the shard folder"
        )


def _ship_policies(panel: dict, folder: Path) -> dict[str, list[str]]:
    """Copy each task's judges into the shared shard folder, where the workers read them."""
    shipped = {}
    for t, judges in panel.items():
        shipped[t] = []
        for p in judges:
            dest = folder / f"policy-{t}-{p.sha256[:16]}.pt"
            if not dest.exists():
                with atomic_target(dest, force=True) as tmp:
                    shutil.copyfile(p.path, tmp)
            shipped[t].append(str(dest))
    return shipped


def _run_shards(client, todo, paths, cfg, shipped, shards, config, retries, timer, log, as_completed) -> None:
    """Submit the shards still to build and wait for each; a shard that fails its retries is one line."""
    futures = {
        client.submit(
            build_shard,
            str(paths[i - 1]),
            cfg,
            shipped,
            i,
            shards,
            key=f"myrmb-shard-{i}-of-{shards}-{config_hash(config)}",
            retries=retries,
            pure=False,
        ): i
        for i in todo
    }
    with timer.stage(f"dask shards ({len(todo)})", len(todo)) as step:
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                fut.result()
            except Exception as exc:
                raise MyRMBError(f"shard {i}/{shards} failed after {retries} retries: {exc}") from None
            log(f"shard {i}/{shards} done")
            step(1)


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]
