"""The installed ``myrmb`` executable, run in a subprocess as a user runs it: exit codes and messages."""

import os
import shutil
import subprocess

# $MYRMB_EXE runs the tests against another installation (e.g. an older checkout's), else the one on PATH
MYRMB = os.environ.get("MYRMB_EXE") or shutil.which("myrmb")


def myrmb(*args, cwd=None, env=None, timeout=300) -> subprocess.CompletedProcess:
    """``myrmb ARGS``; ``env`` adds to this process's environment (a value of None removes the name)."""
    assert MYRMB is not None, "the myrmb executable is not on PATH: run ./setup.sh"
    return subprocess.run(
        [MYRMB, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        env={k: v for k, v in {**os.environ, "COLUMNS": "400", **(env or {})}.items() if v is not None},
    )


def refused(res: subprocess.CompletedProcess, *needles: str) -> str:
    """The one error line of a refused command (exit 2, no traceback), holding every needle."""
    assert res.returncode == 2, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
    assert "Traceback" not in res.stdout + res.stderr, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("myrmb: error: "), res.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:])
    return res.stdout
