"""Where a Ctrl-C or SIGTERM may raise in the ``myrmb`` process, and where it must wait.

The command line's handler (``cli._on_signal``) raises ``KeyboardInterrupt`` or ``errors.Terminated``,
except where an exception would do harm; there it sends the signal again a moment later. Two places:
inside an import (an exception raised in a module's initialisation, where C++ calls Python through
pybind11, cannot unwind, and the process aborts), and inside a ``held()`` block (making a worker pool:
interrupted half-way, its started workers would be left running after the command exits)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from types import FrameType

_held = 0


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
