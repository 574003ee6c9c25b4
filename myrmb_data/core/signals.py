"""How the ``myrmb`` process handles a Ctrl-C or SIGTERM: where it may raise, where it must wait, and
the one line and exit status a stopped command ends with.

The command line's handler (``cli._on_signal``) raises ``KeyboardInterrupt`` or ``errors.Terminated``,
except where an exception would do harm; there it sends the signal again a moment later. Two places:
inside an import (an exception raised in a module's initialisation, where C++ calls Python through
pybind11, cannot unwind, and the process aborts), and inside a ``held()`` block (making a worker pool,
whose started workers would be left running after the command exits; the probe of an output's folder,
which would be left behind)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType

# how a command stops on each signal: the word of its one line, and its exit status
STOPPED = {signal.SIGINT: ("interrupted", 130), signal.SIGTERM: ("terminated", 143)}

_held = 0


def stopped(signum: int) -> int:
    """Print the one line of a command that ``signum`` stopped; return its exit status."""
    word, status = STOPPED[signum]
    print(f"myrmb: {word}", file=sys.stderr)
    return status


@contextlib.contextmanager
def handling(handler: Callable) -> Iterator[None]:
    """``handler`` for SIGINT and SIGTERM inside the block, the previous handlers after it. A signal the
    caller ignores (nohup, a background job) stays ignored."""
    previous = {s: signal.signal(s, handler) for s in STOPPED if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


def send_again(signum: int) -> None:
    """Send ``signum`` to this process again 50 ms from now, from a timer thread."""
    timer = threading.Timer(0.05, os.kill, (os.getpid(), signum))
    timer.daemon = True
    timer.start()


@contextlib.contextmanager
def held() -> Iterator[None]:
    """A block a signal does not interrupt: one that arrives inside it raises just after it."""
    global _held
    _held += 1
    try:
        yield
    finally:
        _held -= 1


def importing(frame: FrameType | None) -> bool:
    """Whether Python is inside an import (``importlib``'s frozen bootstrap is on the stack)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def must_wait(frame: FrameType | None) -> bool:
    """Whether a signal arriving at ``frame`` must wait (inside an import or a ``held()`` block)."""
    return _held > 0 or importing(frame)
