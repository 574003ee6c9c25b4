"""The installed ``myrmb`` executable, run as a user runs it: exit codes, messages and signals."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

MYRMB = shutil.which("myrmb")


@pytest.fixture(scope="module")
def exe() -> str:
    assert MYRMB is not None, "the myrmb executable is not on PATH: run ./setup.sh"
    return MYRMB


def run(exe: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "400"}  # help on one line per option, whatever the terminal
    return subprocess.run(
        [exe, *args], capture_output=True, text=True, timeout=300, cwd=cwd, stdin=subprocess.DEVNULL, env=env
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["info"],  # missing argument
        ["info", "--jsn", "x.h5"],  # unknown option
        ["frobnicate"],  # unknown command
        ["references", "--count", "abc", "--out", "x.h5"],  # bad integer
        ["references", "--count", "0", "--out", "x.h5"],  # out of range
        ["build-dataset", "--workers", "-3"],
        ["eval-iqa", "--task", "middle"],  # not a choice
        ["eval-iqa", "--method", "psnr", "--device", "bogus", "--dataset", "x.h5"],
        ["eval-iqa", "--method", "psnr", "--device", "cuda:7", "--dataset", "x.h5"],
    ],
)
def test_usage_errors_are_one_line_and_exit_2(exe, tmp_path, args):
    res = run(exe, *args, cwd=tmp_path)
    assert res.returncode == 2, (args, res.stdout, res.stderr)
    assert "Traceback" not in res.stdout + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("myrmb: error: "), res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [[], ["weights"], ["leaderboard"]])
def test_bare_command_shows_help_and_exits_2(exe, args):
    res = run(exe, *args)
    assert res.returncode == 2 and "Traceback" not in res.stdout + res.stderr
    both = res.stdout + res.stderr  # Typer's rich help goes to stdout, Click's plain help to stderr
    assert "Usage: myrmb" in both and "Commands" in both


def test_version(exe):
    res = run(exe, "--version")
    assert res.returncode == 0 and "Traceback" not in res.stderr
    from myrmb_data import __version__
    from myrmb_data.store import SCHEMA_VERSION

    first, *rest = res.stdout.splitlines()
    assert first.startswith(f"myrmb {__version__} (dataset schema {SCHEMA_VERSION}")
    names = {line.split()[0] for line in rest}
    assert {"torch", "numpy", "opencv-python-headless", "simplejpeg", "h5py", "typer"} <= names


def test_help_lists_the_choices(exe):
    res = run(exe, "eval-iqa", "--help")
    assert res.returncode == 0
    text = " ".join(res.stdout.split())
    assert "high|low|both" in text and "train|val|test|all" in text
    assert "psnr, ssim, lpips, dists, clipiqa+" in text


@pytest.mark.slow
def test_methods_lists_every_method(exe):
    import json

    from myrmb_data.iqa.registry import METHODS

    res = run(exe, "methods", "--json")
    assert res.returncode == 0, res.stderr
    rows = {m["name"]: m for m in json.loads(res.stdout)}
    assert {n for n in rows if not n.startswith("pyiqa:")} == set(METHODS)
    assert rows["pyiqa:lpips"]["higher_is_better"] is False and rows["pyiqa:psnr"]["kind"] == "fr"
    assert rows["pyiqa:brisque"]["kind"] == "nr"
    assert rows["psnr"]["kind"] == "fr" and rows["psnr"]["higher_is_better"] and rows["psnr"]["ready"]
    assert rows["lpips"]["higher_is_better"] is False
    assert rows["clipiqa+"]["kind"] == "nr" and rows["clipiqa+"]["extra"] == "clip"
    assert [w["file"] for w in rows["dists"]["weights"]] == ["vgg16-397923af.pth", "dists_weights.pt"]
    from myrmb_data.iqa.external import MIN_SIDE, WEIGHT_FREE  # pyiqa's weight-free metrics that fit

    ready = {n for n, m in rows.items() if m["ready"] and n.startswith("pyiqa:")}
    assert ready == {f"pyiqa:{n}" for n in WEIGHT_FREE if MIN_SIDE.get(n, 0) <= 128}
    assert rows["learned"]["state"] == "needs a checkpoint" and not rows["learned"]["ready"]


def test_card_keeps_a_given_card_in_step(exe, tmp_path):
    from myrmb_data.exports.card import CARD

    card = tmp_path / "CARD.md"
    card.write_text(CARD.read_text())
    res = run(exe, "card", str(card), "--check")
    assert res.returncode == 0 and res.stdout.strip() == f"{card}: up to date", res.stderr
    drifted = CARD.read_text().replace("| agn | 1 |", "| agn | 1 (edited) |", 1)
    assert drifted != CARD.read_text()
    card.write_text(drifted)
    res = run(exe, "card", str(card), "--check")
    assert res.returncode == 2 and res.stderr.strip() == (
        f"myrmb: error: {card}: generated blocks are out of date; run `myrmb card {card}`"
    )
    assert card.read_text() == drifted  # --check writes nothing
    res = run(exe, "card", str(card))
    assert res.returncode == 0 and card.read_text() == CARD.read_text()


def test_card_without_a_checkout_says_so(run_cli, tmp_path, monkeypatch):
    """A wheel installs the package without the repository's DATASET_CARD.md."""
    import myrmb_data.exports.card

    monkeypatch.setattr(myrmb_data.exports.card, "CARD", tmp_path / "site-packages" / "DATASET_CARD.md")
    code, _, err = run_cli("card", "--check")
    assert code == 2 and err.count("\n") == 1
    assert "no DATASET_CARD.md beside this install's package" in err and "myrmb card PATH" in err


def test_missing_extra_names_the_extra(run_cli, tiny_build, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "open_clip", None)  # import open_clip now raises ImportError
    code, _, err = run_cli("eval-iqa", "--method", "clipiqa+", "--dataset", tiny_build[0], "--task", "high")
    assert code == 2 and "pip install 'myrmb[clip]'" in err, err


# ---- signals -------------------------------------------------------------------------------------------


def _children(pid: int) -> set[int]:
    """Processes whose parent is ``pid`` (read from /proc)."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _wait_for(cond, timeout: float = 240.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def _start(exe: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [exe, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,  # its own process group, as a shell gives a foreground job
        # and Ctrl-C's default action, as a foreground job has: a runner started in the background of a
        # script (`.ci/run &`) passes SIGINT on ignored, and Python then never raises KeyboardInterrupt
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, to_group, code, word",
    [
        (signal.SIGINT, True, 130, "interrupted"),  # Ctrl-C: the terminal signals the whole group
        (signal.SIGTERM, False, 143, "terminated"),  # kill PID: the main process only
    ],
)
def test_signal_during_labelling_leaves_nothing(exe, tiny_build, tmp_path, sig, to_group, code, word):
    # tiny_build has put the tiny preset's policies in the session cache: this build goes straight to
    # labelling into its temporary file.
    out = tmp_path / "tiny.h5"
    proc = _start(exe, "build-dataset", "--preset", "tiny", "--out", str(out))
    _wait_for(lambda: any(tmp_path.iterdir()) or proc.poll() is not None)
    assert proc.poll() is None, proc.communicate()
    (os.killpg if to_group else os.kill)(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stdout + stderr
    assert stderr.strip().splitlines()[-1] == f"myrmb: {word}"
    assert list(tmp_path.iterdir()) == []


# The build's entry point with each chunk's labelling preceded by a weakref callback that receives the
# signal: its handler's exception is raised inside the callback, where Python only prints it.
SIGNAL_IN_A_CALLBACK = """
import os, signal, sys, weakref
import myrmb_data.build.dataset as build
from myrmb_data.cli import main

signal.signal(signal.SIGINT, signal.default_int_handler)
label_chunk = build.label_chunk


def signalled_label_chunk(*args, **kwargs):
    class Dying:
        pass

    dying = Dying()
    ref = weakref.ref(dying, lambda _: os.kill(os.getpid(), int(sys.argv[1])))
    del dying
    return label_chunk(*args, **kwargs)


build.label_chunk = signalled_label_chunk
main(sys.argv[2:])
"""


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
def test_signal_swallowed_by_a_callback_still_stops_the_build(tiny_build, tmp_path, sig, code, word):
    out = tmp_path / "tiny.h5"
    args = [str(int(sig)), "build-dataset", "--preset", "tiny", "--out", str(out)]
    res = subprocess.run(
        [sys.executable, "-c", SIGNAL_IN_A_CALLBACK, *args], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == code, res.stderr
    assert "Exception ignored" not in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.strip().splitlines()[-1] == f"myrmb: {word}"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("sig, to_group, code", [(signal.SIGINT, True, 130), (signal.SIGTERM, False, 143)])
def test_signal_ends_worker_processes(exe, tmp_path, sig, to_group, code):
    out = tmp_path / "refs.h5"
    args = ["references", "--task", "high", "--count", "40000", "--workers", "2", "--out", str(out)]
    proc = _start(exe, *args)
    _wait_for(lambda: len(_children(proc.pid)) >= 2 or proc.poll() is not None)
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2
    time.sleep(0.5)  # let the workers get into their chunks
    (os.killpg if to_group else os.kill)(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stdout + stderr, stderr
    _wait_for(lambda: not any(_alive(w) for w in workers), timeout=10)
    assert list(tmp_path.iterdir()) == []


# Every command with --device, each given one missing input that it checks after the device.
HEAVY_COMMANDS = [
    ["build-dataset", "--preset", "tiny", "--policy-high", "missing.pt"],
    ["train-reference-policy", "--task", "low", "--out", "p.pt", "--source", "rlds:missing"],
    ["train-iqa", "--out", "m.pt"],
    ["predict-iqa", "m.pt", "--out", "p.csv"],
    ["gradient-maps", "m.pt"],
    ["train-policy", "--out", "d.pt"],
    ["experiment", "decision", "--iqa", "m.pt"],
    ["judge-agreement", "x.h5", "--policy-low", "p.pt"],
    ["eval-iqa", "--method", "psnr"],
]


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
@pytest.mark.parametrize("args", HEAVY_COMMANDS)
def test_every_heavy_command_refuses_cuda_without_a_gpu(exe, tmp_path, args):
    res = run(exe, *args, "--device", "cuda", cwd=tmp_path)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "no CUDA GPU" in lines[0] and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_every_heavy_command_accepts_cpu_and_auto(exe, tmp_path):
    """`--device cpu` and `auto` pass the device check: each command goes on to its next one (a missing
    input), which is a different one-line refusal. (cpu and auto alternate over the commands; both go
    through the same `devices.resolve_device`.) Two at a time: each is mostly a single-threaded import."""
    from concurrent.futures import ThreadPoolExecutor
    from itertools import cycle

    def refusal(args: list[str], device: str) -> subprocess.CompletedProcess:
        return run(exe, *args, "--device", device, cwd=tmp_path)

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(refusal, HEAVY_COMMANDS, cycle(("cpu", "auto"))))
    for args, res in zip(HEAVY_COMMANDS, results):
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert res.returncode == 2 and len(lines) == 1, (args, res.stderr)
        assert "--device" not in lines[0] and "CUDA" not in lines[0], (args, lines[0])
        assert "missing" in lines[0] or "no such" in lines[0] or "x.h5" in lines[0], (args, lines[0])
        assert list(tmp_path.iterdir()) == []


_STARTS_TORCH = """
import sys
from myrmb_data.cli import run
code = run(["eval-iqa", "--method", "psnr", "--dataset", sys.argv[1], "--bootstrap", "0", "--json"])
print(code, "torch" in sys.modules)
"""


def test_a_method_scored_with_opencv_does_not_start_torch(tiny_build):
    # torch takes seconds to import; PSNR (OpenCV) on the default device `auto` needs none of it unless
    # the machine has a GPU torch could use
    from myrmb_data.core.devices import _gpu_nodes

    res = subprocess.run(
        [sys.executable, "-c", _STARTS_TORCH, str(tiny_build[0])], capture_output=True, text=True, timeout=120
    )
    *result, last = res.stdout.strip().splitlines()
    assert last == f"0 {_gpu_nodes()}", res.stdout[-500:] + res.stderr[-2000:]
    devices = [r["device"] for r in json.loads("\n".join(result))]
    assert len(devices) == 2 and all(d.startswith("cpu (") and d.endswith(" threads)") for d in devices)


_LIGHT_COMMANDS = """
import sys
from myrmb_data.cli import run
codes = [run(["references", "--task", "low", "--count", "3", "--out", sys.argv[2]])]
codes.append(run(["info", sys.argv[1]]))
print(*codes, "torch" in sys.modules, "scipy.stats" in sys.modules)
"""


def test_references_and_info_start_neither_torch_nor_scipy_stats(tiny_build, tmp_path):
    # torch takes seconds to import and scipy.stats most of one: writing references needs no policy,
    # and `info` only counts
    out = tmp_path / "refs.h5"
    res = subprocess.run(
        [sys.executable, "-c", _LIGHT_COMMANDS, str(tiny_build[0]), str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.stdout.strip().splitlines()[-1] == "0 0 False False", res.stdout[-500:] + res.stderr[-2000:]
    assert out.is_file()


_REFUSES_CUDA = """
import sys
from myrmb_data.core.devices import resolve_device
from myrmb_data.core.errors import MyRMBError
for spec in ("cuda", "cuda:1", "tpu"):
    try:
        resolve_device(spec)
    except MyRMBError as exc:
        print(exc)
print(resolve_device(" CPU "), "torch" in sys.modules)
"""


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_a_device_this_machine_lacks_is_refused_without_starting_torch():
    from myrmb_data.core.devices import _gpu_nodes

    res = subprocess.run([sys.executable, "-c", _REFUSES_CUDA], capture_output=True, text=True, timeout=120)
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 4, res.stdout + res.stderr
    # the library speaks of the setting and its value; the command line names the flag (test_hostile)
    assert lines[0].startswith("device=cuda: this machine has no CUDA GPU")
    assert lines[1].startswith("device=cuda:1: this machine has no CUDA GPU")
    assert lines[2] == "unknown device 'tpu'; valid: auto (cuda when present), cpu, cuda or cuda:N"
    assert lines[3] == f"cpu {_gpu_nodes()}"  # torch started only where a GPU device node exists


_REFUSES_MISSING_INPUTS = """
import sys
from myrmb_data.cli import run
for args in (["train-iqa", "--out", "m.pt"], ["judge-agreement", "x.h5", "--policy", "low=p.pt"]):
    print(run([*args, "--device", "cpu"]), "torch" in sys.modules)
"""


def test_a_missing_input_is_refused_before_torch_starts(tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", _REFUSES_MISSING_INPUTS],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert res.stdout.split() == ["2", "False", "2", "False"], res.stdout + res.stderr
    assert res.stderr.splitlines() == [
        "myrmb: error: myrmb.h5: no such file",
        "myrmb: error: x.h5: no such file",
    ]


def test_the_command_line_names_the_flag_the_library_names_the_setting(tmp_path):
    """One message, two readers: the library's error names the parameter and its value, the installed
    ``myrmb`` names the flag the user typed."""
    from myrmb_data.build.execution import parse_shard
    from myrmb_data.core.errors import MyRMBError

    with pytest.raises(MyRMBError) as caught:
        parse_shard("5/4")
    assert str(caught.value) == "shard=5/4: need 1 <= I <= N"
    res = subprocess.run(
        ["myrmb", "build-dataset", "--preset", "tiny", "--shard", "5/4", "--out", str(tmp_path / "x.h5")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and res.stderr.strip().splitlines() == [
        "myrmb: error: --shard 5/4: need 1 <= I <= N"
    ]
    assert not (tmp_path / "x.h5").exists()
