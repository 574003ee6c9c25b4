"""The one exception type for a user's mistakes, and the signal that ends a run."""

from __future__ import annotations

import importlib
import re
from types import ModuleType

_SETTING = re.compile(r"\x00(\w+)\x01(.*?)\x00")
# A setting whose command-line flag is not ``--its-name`` (``n_boot`` is ``--bootstrap``): filled in by
# the command line as it generates its options (``cli.configs``), read when a message names the setting.
FLAGS: dict[str, str] = {}


def setting(name: str, value: object = None) -> str:
    """A setting named in an error's message, as the reader calls it: the parameter ``name`` (and
    ``name=value``) to a Python caller, the flag ``--name`` (and ``--name value``) on the command line
    (``user_message``). ``value=True`` names a switch (``force=True``, ``--force``)."""
    return f"\x00{name}\x01{'' if value is None else value}\x00"


def render(text: str, flags: bool = False) -> str:
    """``text`` with its settings (``setting``) written as parameters, or as flags."""

    def one(m: re.Match) -> str:
        name, value = m.group(1), m.group(2)
        if flags:
            flag = FLAGS.get(name, "--" + name.replace("_", "-"))
            return flag if value in ("", "True") else f"{flag} {value}"
        return name if value == "" else f"{name}={value}"

    return _SETTING.sub(one, text)


class MyRMBError(Exception):
    """A bad argument, a bad or missing file, missing weights: something the user can fix.

    The CLI prints the message as one line on stderr and exits with status 2. Any other
    exception is a bug and keeps its traceback. The message speaks of values and files; a setting it
    names (``setting``) reads as a parameter from Python and as its flag on the command line.
    """

    def __str__(self) -> str:
        return render(super().__str__())

    def __format__(self, spec: str) -> str:
        # f"{exc}; ..." builds a new message from this one: its settings stay settings
        return super().__str__() if not spec else format(str(self), spec)


class MyRMBValueError(MyRMBError, ValueError):
    """A bad value handed to the Python API (an empty image, a level out of range): a ``ValueError`` to
    Python callers, one line to the CLI."""


class MyRMBTypeError(MyRMBError, TypeError):
    """An argument of the wrong type handed to the Python API (a float level, an int64 image)."""


def user_message(exc: MyRMBError) -> str:
    """The one line the user reads. A MyRMBError raised in a DataLoader worker comes back re-raised
    with the worker's traceback in its text ("Caught MyRMBError in DataLoader worker process 0 ...");
    its last line is the original message."""
    text = render(str(exc.args[0]) if len(exc.args) == 1 else str(exc), flags=True)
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
