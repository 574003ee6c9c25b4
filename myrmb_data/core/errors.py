"""The one exception type for a user's mistakes, and the signal that ends a run."""

from __future__ import annotations

import importlib
from types import ModuleType


class MyRMBError(Exception):
    """A bad argument, a bad or missing file, missing weights: something the user can fix.

    The CLI prints the message as one line on stderr and exits with status 2. Any other
    exception is a bug and keeps its traceback.
    """


class MyRMBValueError(MyRMBError, ValueError):
    """A bad value handed to the Python API (an empty image, a level out of range): a ``ValueError`` to
    Python callers, one line to the CLI."""


class MyRMBTypeError(MyRMBError, TypeError):
    """An argument of the wrong type handed to the Python API (a float level, an int64 image)."""


def user_message(exc: MyRMBError) -> str:
    """The one line the user reads. A MyRMBError raised in a DataLoader worker comes back re-raised
    with the worker's traceback in its text ("Caught MyRMBError in DataLoader worker process 0 ...");
    its last line is the original message."""
    text = str(exc)
    if text.startswith("Caught MyRMBError") and "Original Traceback" in text:
        last = text.strip().splitlines()[-1]
        head = f"{MyRMBError.__module__}.{MyRMBError.__qualname__}: "
        text = last[len(head) :] if last.startswith(head) else last
    return text


class Terminated(BaseException):
    """SIGTERM arrived. A ``BaseException`` like ``KeyboardInterrupt``: it unwinds every ``with`` (partial
    files removed, worker pools ended) and no ``except Exception`` swallows it."""


# pyiqa's own requirements would replace opencv-python-headless (pyproject.toml's pyiqa extra says why)
_INSTALL = {"pyiqa": "pip install 'myrmb[pyiqa]' && pip install --no-deps 'pyiqa>=0.1.13,<0.2'"}


def install_hint(extra: str) -> str:
    """The command that installs an extra of the package."""
    return _INSTALL.get(extra, f"pip install 'myrmb[{extra}]'")


def require_extra(module: str, extra: str, what: str) -> ModuleType:
    """Import an optional dependency, or say which extra of the package installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MyRMBError(f"{what} needs the optional package {module!r}: {install_hint(extra)}") from None
