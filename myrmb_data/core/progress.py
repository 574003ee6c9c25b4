"""Rich progress bars for long stages, with their timings collected for a summary."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True)
QUIET_SECONDS = 2.0  # without a terminal, a stage quicker than this prints no progress lines


@contextlib.contextmanager
def no_stage(name: str, total: float | None = None) -> Iterator[Callable[[float], None]]:
    """A ``StageTimer.stage`` stand-in for a library caller who asked for no progress or timings."""
    yield lambda n=1: None


class StageTimer:
    """Collects (stage, seconds) pairs; ``stage()`` shows a progress bar for one stage."""

    def __init__(self, show: bool | None = None, quiet: bool = False) -> None:
        """``show``: a bar (default: where stderr is a terminal; else a line every tenth of a long
        stage); ``quiet``: neither, only the timings (a library caller who asked for silence)."""
        self.times: list[tuple[str, float]] = []
        self.show = sys.stderr.isatty() if show is None else show
        self.quiet = quiet

    @contextlib.contextmanager
    def stage(self, name: str, total: int | None = None) -> Iterator[Callable[[float], None]]:
        start = time.perf_counter()
        if self.quiet:
            yield lambda n=1: None
        elif self.show and total:
            with Progress(
                TextColumn("{task.description:<24}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console,
                transient=False,
            ) as bar:
                task = bar.add_task(name, total=total)
                yield lambda n=1: bar.advance(task, n)
        elif total:  # not a terminal (a log file, CI): a line at every tenth of a stage that takes a while
            done = [0, 0]

            def advance(n: float = 1) -> None:
                done[0] += n
                tenth = done[0] * 10 // total
                if tenth > done[1]:
                    done[1] = tenth
                    if time.perf_counter() - start < QUIET_SECONDS:
                        return
                    print(
                        f"{name}: {done[0]:.0f}/{total} ({time.perf_counter() - start:.0f} s)",
                        file=sys.stderr,
                        flush=True,
                    )

            yield advance
        else:
            yield lambda n=1: None
        self.times.append((name, time.perf_counter() - start))

    def summary(self) -> str:
        width = max((len(n) for n, _ in self.times), default=5)
        lines = [f"  {n:<{width}}  {t:8.1f} s" for n, t in self.times]
        lines.append(f"  {'total':<{width}}  {sum(t for _, t in self.times):8.1f} s")
        return "\n".join(lines)
