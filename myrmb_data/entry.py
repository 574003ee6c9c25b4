"""The ``myrmb`` executable's entry point: the signals before and after the command's own work.

Loading the command line (torch, OpenCV) takes a second or more; a Ctrl-C or SIGTERM in that time ends
the run like one during the work, with one line and status 130 or 143, since nothing is written yet.
Once the command has returned, its outputs are complete and its status decided: a signal during the
interpreter's shutdown (which puts the default handlers back, so it would kill the process silently
with -2) is ignored."""

from __future__ import annotations

import signal
import sys


def _loading_stopped(signum: int, frame: object) -> None:
    raise KeyboardInterrupt if signum == signal.SIGINT else SystemExit(143)


def main() -> None:
    """Load the command line, then run it (``myrmb_data.cli.main``)."""
    previous = signal.signal(signal.SIGTERM, _loading_stopped)
    try:
        from myrmb_data.cli import main as run
    except KeyboardInterrupt:
        print("myrmb: interrupted", file=sys.stderr)
        sys.exit(130)
    except SystemExit as stop:
        if stop.code == 143:
            print("myrmb: terminated", file=sys.stderr)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    try:
        run()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
