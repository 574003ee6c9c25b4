"""``myrmb`` and ``python -m myrmb_data``: the executable's entry point, the signals before and after the
command's own work.

Loading the command line (torch, OpenCV) takes a second or more; a Ctrl-C or SIGTERM in that time ends
the run like one during the work, with one line and status 130 or 143, since nothing is written yet. The
signal is noted and acted on once loading is over, not raised where it lands: raised inside torch's or
OpenCV's module initialisation (C++ calling Python through pybind11), an exception cannot unwind and the
process aborts (status -6, "terminate called after throwing an instance of 'pybind11::error_already_set'").
Once the command has returned, its outputs are complete and its status decided: a signal during the
interpreter's shutdown (which puts the default handlers back, so it would kill the process silently
with -2) is ignored."""

from __future__ import annotations

import signal
import sys

from myrmb_data.core import signals


def main() -> None:
    """Load the command line, then run it (``myrmb_data.cli.main``)."""
    noted: list[int] = []
    with signals.handling(lambda signum, frame: noted.append(signum)):
        from myrmb_data.cli import main as run
    if noted:
        sys.exit(signals.stopped(noted[0]))
    try:
        run()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


if __name__ == "__main__":
    main()
