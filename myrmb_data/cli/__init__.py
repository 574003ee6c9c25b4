"""The ``myrmb`` command line: one module per command group, each command parsing its options into a
keyword-only call of one package function and printing the result.

- ``data``: references, preview, show-distortions, source-report, build-dataset, merge, info, validate,
  export, stats, card
- ``iqa``: eval-iqa, train-iqa, predict-iqa, gradient-maps, report, methods
- ``learning``: train-reference-policy, train-policy, experiment decision
- ``leaderboard``: submit, leaderboard render / check / template
- ``weights``: weights status / import

``run`` maps every way a command can fail to an exit status (user errors and usage: one line, 2;
Ctrl-C: 130; SIGTERM: 143).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from types import FrameType

from myrmb_data.cli import data, iqa, leaderboard, learning, weights  # noqa: F401  (they register commands)
from myrmb_data.cli.app import app
from myrmb_data.core import signals
from myrmb_data.core.errors import MyRMBError, Terminated, user_message

__all__ = ["app", "main", "run"]


def _exception_types(name: str) -> tuple[type[BaseException], ...]:
    """``name`` from every Click the installed Typer may raise: its bundled copy (Typer >= 0.26), its own
    exceptions, and the separate ``click`` package (older Typer)."""
    found = []
    for module in ("typer.exceptions", "typer._click.exceptions", "click.exceptions"):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except ImportError:
            continue
        if isinstance(cls, type) and issubclass(cls, BaseException) and cls not in found:
            found.append(cls)
    return tuple(found)


_received: list[int] = []  # the signals that raised, for errors a C callback made of them
_COMMAND_PID = os.getpid()  # a forked child inherits the value, not its own pid


def _on_signal(signum: int, frame: FrameType | None) -> None:
    """SIGINT raises ``KeyboardInterrupt``, SIGTERM ``Terminated``, except where ``signals.must_wait``:
    inside an import (commands import torch and the IQA libraries when they need them; raised in a
    module's initialisation, the exception aborts the process with -6, "terminate called after throwing
    an instance of 'pybind11::error_already_set'") or while a worker pool is made. There the signal is
    sent again 50 ms later, until it lands where it may raise. A forked worker, which inherits this
    handler until its initialiser replaces it, raises at once, as Python's own handler would."""
    if os.getpid() == _COMMAND_PID and signals.must_wait(frame):
        signals.send_again(signum)
        return
    _received.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated()


# The exception each signal raises, and the signal to send again when Python swallowed it.
_SIGNAL_OF = {Terminated: signal.SIGTERM, KeyboardInterrupt: signal.SIGINT}


def _resend_swallowed_signals(previous_hook):
    """A ``sys.unraisablehook`` for signals that land where Python can only print an exception: a
    signal arriving while a weakref callback, a ``__del__`` or the garbage collector runs raises its
    ``Terminated`` / ``KeyboardInterrupt`` there, Python prints "Exception ignored in ..." and the run
    goes on as if nothing had come (a build would publish its file and exit 0). The hook sends the
    signal again a moment later, from a timer thread, so that it arrives once the callback is over;
    should that one land in a callback too, the hook sends it again. Anything else goes to
    ``previous_hook``."""

    def hook(unraisable) -> None:
        for exc_type, signum in _SIGNAL_OF.items():
            if issubclass(unraisable.exc_type, exc_type):
                signals.send_again(signum)
                return
        previous_hook(unraisable)

    return hook


def run(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status. User errors and bad usage are one line on stderr
    and status 2; Ctrl-C is status 130, SIGTERM 143, both after every partial file is removed."""
    try:
        rv = app(args=argv, prog_name="myrmb", standalone_mode=False)
    except MyRMBError as exc:
        return _fail(user_message(exc))
    except Terminated:
        return signals.stopped(signal.SIGTERM)
    except (KeyboardInterrupt, *_exception_types("Abort")):
        rv = 130
    except _exception_types("ClickException") as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `myrmb` or a bare command group
            text = exc.format_message().strip()  # rich help is printed by Typer itself, plain help is not
            if text:
                print(text, file=sys.stderr)
            return 2
        ctx = getattr(exc, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        return _fail(exc.format_message() + hint)
    except _exception_types("Exit") as exc:
        rv = exc.exit_code
    except Exception:
        # a signal raised inside a C callback (h5py's type conversion or its visit of a group's links)
        # comes back as that library's own error (a SystemError, say); every `with` has unwound all the
        # same, so it is still a clean stop
        if _received:
            return signals.stopped(_received[0])
        raise
    if rv == 130:  # Typer turns KeyboardInterrupt into Exit(130)
        return signals.stopped(signal.SIGINT)
    return rv if isinstance(rv, int) else 0


def _fail(message: str) -> int:
    print(f"myrmb: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``myrmb`` executable."""
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _resend_swallowed_signals(previous_hook)
    try:
        with signals.handling(_on_signal):
            code = run(argv)
    finally:
        sys.unraisablehook = previous_hook
    sys.exit(code)
