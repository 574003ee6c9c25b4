"""Worker processes that end with the command: no orphans on SIGTERM, no worker tracebacks on Ctrl-C."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Iterator
from multiprocessing.pool import Pool

from myrmb_data.core.signals import held


def default_workers() -> int:
    """Processes a command uses unless told: up to 2."""
    return min(2, os.cpu_count() or 1)


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent handles it and ends the workers, so a worker
    # ignores it (no traceback per worker). SIGTERM keeps its default: the parent's terminate() kills.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def worker_pool(processes: int) -> Iterator[Pool]:
    """A ``multiprocessing`` pool that is closed after its work, and terminated (its workers killed and
    reaped) when the parent leaves by any exception: an error, Ctrl-C or SIGTERM (``errors.Terminated``)."""
    with held():  # a Ctrl-C inside Pool() would leave the workers it had started running
        pool = multiprocessing.Pool(processes, initializer=_worker_init)
    try:
        yield pool
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
