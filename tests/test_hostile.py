"""Hostile inputs and faults, run through the installed ``myrmb`` as a user runs it (issue 41's sweep).

Every case is either refused (exit 2, one line naming the file and the problem, nothing written) or,
where the input is legitimate, done. The files are a copy of the session's tiny build, edited the way
a foreign tool or an attacker would edit it.
"""

import json
import os
import re
import shutil
import signal
import stat
import subprocess
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from edits import redigest
from installed import MYRMB, myrmb, ok, refused

from myrmb_data.iqa.evaluate import per_sample_scores


@pytest.fixture()
def copy(tiny_build, tmp_path):
    """A private copy of the tiny build (and nothing else in its folder)."""
    out = tmp_path / "t.h5"
    shutil.copyfile(tiny_build[0], out)
    return out


# --- data from outside the file ----------------------------------------------------------------------


def _external_storage(path: Path, tmp: Path) -> None:
    secret = tmp / "secret.bin"
    secret.write_bytes(b"root:x:0:0:root:/root:/bin/bash\n" * 400_000)
    with h5py.File(path, "r+") as f:
        ds = f["high/images/side"]
        shape, dtype = ds.shape, ds.dtype
        del f["high/images/side"]
        f["high"].create_dataset("images/side", shape, dtype, external=[(str(secret), 0, h5py.h5f.UNLIMITED)])


def _external_link(path: Path, tmp: Path) -> None:
    other = tmp / "other.h5"
    shutil.copyfile(path, other)
    with h5py.File(path, "r+") as f:
        del f["low"]
        f["low"] = h5py.ExternalLink(str(other), "/low")


def _soft_link(path: Path, tmp: Path) -> None:
    with h5py.File(path, "r+") as f:
        del f["high/ed"]
        f["high/ed"] = h5py.SoftLink("/high/q")


def _virtual(path: Path, tmp: Path) -> None:
    with h5py.File(path, "r+") as f:
        q = f["high/q"]
        layout = h5py.VirtualLayout(q.shape, q.dtype)
        layout[:] = h5py.VirtualSource(q)
        del f["high/ed"]
        f.create_virtual_dataset("high/ed", layout)


@pytest.mark.slow
@pytest.mark.parametrize(
    "edit, needle",
    [
        (_external_storage, "stores its data in external file"),
        (_external_link, "is an external link to"),
        (_soft_link, "is a soft link to /high/q"),
        (_virtual, "is a virtual dataset"),
    ],
    ids=["external-storage", "external-link", "soft-link", "virtual-dataset"],
)
def test_data_from_outside_the_file_is_refused_by_every_reader(copy, tmp_path, edit, needle):
    edit(copy, tmp_path)
    redigest(copy)
    commands = [["validate", copy], ["export", copy, "--format", "iqa-folder", "--out", tmp_path / "exp"]]
    if edit is _external_link:  # the reported case: a reader that silently read the other file
        commands.append(
            ["eval-iqa", "--method", "psnr", "--dataset", copy, "--task", "low", "--bootstrap", "0"]
        )
    for args in commands:
        refused(myrmb(*args), str(copy), needle)
    assert not (tmp_path / "exp").exists() and not list(tmp_path.glob(".exp*"))


# --- tampering --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_an_edit_that_recomputes_the_digests_is_caught_by_a_trusted_digest(copy, tiny_build, tmp_path):
    shutil.copyfile(Path(f"{tiny_build[0]}.build.json"), Path(f"{copy}.build.json"))
    good = json.loads(Path(f"{copy}.build.json").read_text())["content_digest"]
    out = ok(myrmb("validate", copy))
    assert "matches its build manifest t.h5.build.json" in out
    with h5py.File(copy, "r+") as f:
        q = f["high/q"][()]
        f["high/q"][: len(q)] = q[::-1]  # every value plausible, the labels scrambled
    redigest(copy)
    refused(myrmb("validate", copy), "high/q is not (max - ed) / (max - min) of its ed")  # derived: caught
    with h5py.File(copy, "r+") as f:
        f["high/q"][: len(q)] = q
        z = f["high/z"][()]
        f["high/z"][: len(z)] = z[::-1]  # an input scrambled: plausible, and derived from nothing
    redigest(copy)
    refused(myrmb("validate", copy), "its build manifest t.h5.build.json records", good[:16])
    Path(f"{copy}.build.json").unlink()
    refused(myrmb("validate", copy, "--expect", good[:16]), f"not the expected {good[:16]}")
    out = ok(myrmb("validate", copy))  # nothing vouches: said so, not called the build it claims
    assert "nothing vouches for this digest" in out and "--expect" in out


@pytest.mark.slow
def test_shards_carry_and_check_their_own_digest(process_shards, tmp_path):
    shards = [tmp_path / p.name for p in process_shards]
    for src, dst in zip(process_shards, shards):
        shutil.copyfile(src, dst)
    out = ok(myrmb("validate", shards[0]))
    assert "valid shard" in out
    with h5py.File(shards[1], "r+") as f:  # one flipped bit in an image chunk, digests left alone
        ds = f["high/images/side"]
        _, raw = ds.id.read_direct_chunk((3, 0, 0, 0))
        raw = bytearray(raw)
        raw[100] ^= 1
        ds.id.write_direct_chunk((3, 0, 0, 0), bytes(raw))
    refused(myrmb("validate", shards[1]), str(shards[1]), "does not match the recorded")
    refused(
        myrmb("merge", *shards, "--out", tmp_path / "m.h5"), str(shards[1]), "does not match the recorded"
    )
    assert not (tmp_path / "m.h5").exists()


# --- attributes and strings a reader must not crash on -----------------------------------------------


def _attr(key: str, value: str):
    def edit(path: Path, tmp: Path) -> None:
        with h5py.File(path, "r+") as f:
            f.attrs[key] = value

    return edit


def _non_ascii_id(path: Path, tmp: Path) -> None:
    with h5py.File(path, "r+") as f:
        ids = f["high/sample_id"]
        ids[5] = b"high-\xff\xfe-agn-1"


@pytest.mark.slow
@pytest.mark.parametrize(
    "edit, command, needle",
    [
        (_non_ascii_id, "info", "not ASCII text"),
        (_non_ascii_id, "eval-iqa", "not ASCII text"),
        (_attr("distortion_params", "{not json"), "info", "attribute 'distortion_params' is not valid JSON"),
        (_attr("preset", json.dumps("tiny")), "info", "attribute 'preset' must be a JSON object, got str"),
        (_attr("policies", json.dumps({"high": "x"})), "stats", "attribute 'policies' must be"),
        (_attr("versions", "[" * 100_000 + "]" * 100_000), "info", "nested too deeply"),
        (_attr("label_threads", "two"), "eval-iqa", "attribute 'label_threads' must be an integer"),
    ],
    ids=["id-info", "id-eval", "params-json", "preset-type", "policies-type", "deep-json", "threads-type"],
)
def test_malformed_attributes_and_strings_are_one_line(copy, tmp_path, edit, command, needle):
    edit(copy, tmp_path)
    redigest(copy)
    args = {
        "info": ["info", copy],
        "stats": ["stats", copy, "--out", tmp_path / "st"],
        "eval-iqa": ["eval-iqa", "--method", "psnr", "--dataset", copy, "--bootstrap", "0"],
    }[command]
    refused(myrmb(*args), str(copy), needle)
    assert not (tmp_path / "st").exists()


def test_an_image_chunk_never_written_is_one_line(copy, tmp_path):
    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.store.dataset import MyRMBDataset

    with h5py.File(copy, "r+") as f:
        g = f["low"]
        old = g["images/wrist45"]
        data, chunks = old[()], old.chunks
        del g["images/wrist45"]
        new = g.create_dataset("images/wrist45", data.shape, data.dtype, chunks=chunks)
        for row in range(len(data)):
            if row != 7:  # row 7 is never written
                new[row] = data[row]
    ds = MyRMBDataset(copy, "low", split=None)
    with pytest.raises(MyRMBError, match=r"low/images/wrist45 row 7 cannot be read.*never written"):
        ds[7]
    assert ds[8]["images/wrist45"].shape == (128, 128, 3)


# --- CSV and JSON inputs -----------------------------------------------------------------------------


@pytest.mark.slow
def test_labels_with_conflicting_duplicates_are_refused(tiny_build, tmp_path):
    path = tiny_build[0]
    scores = per_sample_scores(path, "high", "psnr")
    labels = pd.DataFrame({"task": "high", "sample_id": scores["sample_id"], "q": 0.5})
    dup = pd.concat([labels, labels.iloc[:2].assign(q=0.9)])
    dup.to_csv(tmp_path / "dup.csv", index=False)
    args = ["eval-iqa", "--method", "psnr", "--dataset", path, "--task", "high", "--labels"]
    refused(myrmb(*args, tmp_path / "dup.csv"), "2 high-level sample ids appear more than once")


@pytest.mark.slow
def test_predictions_nan_only_in_rows_not_asked_for_are_ignored(tiny_build, tmp_path):
    path = tiny_build[0]
    frames = [per_sample_scores(path, t, "psnr", split=None) for t in ("high", "low")]
    every = pd.concat(frames, ignore_index=True)
    every.loc[every["sample_id"] == frames[1]["sample_id"].iloc[0], "score"] = np.nan  # a low-level row
    every.to_csv(tmp_path / "all.csv", index=False)
    out = ok(myrmb("eval-iqa", "--predictions", tmp_path / "all.csv", "--dataset", path, "--task", "high"))
    assert out.startswith("all.csv high (test")


@pytest.mark.slow
def test_predictions_of_one_task_score_that_task_only(tiny_build, tmp_path):
    path = tiny_build[0]
    per_sample_scores(path, "low", "psnr").to_csv(tmp_path / "low.csv", index=False)
    res = myrmb("eval-iqa", "--predictions", tmp_path / "low.csv", "--dataset", path, "--json")
    result = json.loads(ok(res))
    assert isinstance(result, dict) and result["task"] == "low"  # one result: the file's task


def test_a_deeply_nested_result_file_is_refused_by_report(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 200_000 + "]" * 200_000)
    refused(myrmb("report", deep, "--out", tmp_path / "t.md"), str(deep), "nested too deeply")
    assert not (tmp_path / "t.md").exists()


@pytest.mark.slow
def test_a_pickle_posing_as_a_checkpoint_runs_nothing(tiny_build, tmp_path):
    import pickle

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    ckpt = tmp_path / "m.pt"
    ckpt.write_bytes(pickle.dumps({"info_json": Evil()}))
    refused(myrmb("predict-iqa", ckpt, "--dataset", tiny_build[0], "--out", tmp_path / "p.csv"), str(ckpt))
    assert not marker.exists() and not (tmp_path / "p.csv").exists()


# --- special files where files are expected ----------------------------------------------------------


@pytest.mark.slow
def test_fifos_and_devices_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "d.h5"
    os.mkfifo(fifo)
    refused(myrmb("info", fifo, timeout=60), str(fifo), "not a regular file")
    refused(myrmb("info", "/dev/zero", timeout=60), "/dev/zero", "not a regular file")
    raw = tmp_path / "luo" / "routing"
    raw.mkdir(parents=True)
    os.mkfifo(raw / "traj.npy")
    res = myrmb("preview", "--task", "low", "--source", f"luo-raw:{tmp_path / 'luo'}", "--trust-pickle",
                "--out", tmp_path / "p.png", timeout=60)  # fmt: skip
    refused(res, "traj.npy", "not a regular file")


# --- outputs ---------------------------------------------------------------------------------------


def test_outputs_that_are_links_are_refused(tiny_build, tmp_path):
    path = tiny_build[0]
    dangling = tmp_path / "out.h5"
    dangling.symlink_to(tmp_path / "nowhere" / "x.h5")
    refused(myrmb("merge", path, "--out", dangling), "is a symbolic link", "nowhere")
    real = tmp_path / "real"
    real.mkdir()
    (real / "keep.txt").write_text("mine")
    link = tmp_path / "exp"
    link.symlink_to(real)
    refused(myrmb("export", path, "--format", "iqa-folder", "--out", link, "--force"), "is a symbolic link")
    assert (real / "keep.txt").read_text() == "mine" and link.is_symlink()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_export_folders_follow_the_umask(tiny_build, tmp_path):
    out = tmp_path / "exp"
    ok(myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", out))
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask


@pytest.mark.slow
def test_export_killed_then_rerun(tiny_build, tmp_path):
    out = tmp_path / "exp"
    proc = subprocess.Popen(
        [MYRMB, "export", str(tiny_build[0]), "--format", "iqa-folder", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not any(p.name.endswith(".partial") for p in tmp_path.iterdir()):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()  # a killed export leaves nothing under the final name
    ok(myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", out))
    assert (out / "high" / "meta_info.csv").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]  # the dead one's removed


@pytest.mark.slow
def test_train_iqa_does_not_replace_another_runs_log_or_best_checkpoint(tiny_build, tmp_path):
    out = tmp_path / "m.pt"
    for side in ("m.log.csv", "m.best.pt"):
        (tmp_path / side).write_text("someone's")
        res = myrmb(
            "train-iqa", "--task", "low", "--preset", "tiny", "--dataset", tiny_build[0], "--out", out
        )
        refused(res, side, "already exists (pass --force")
        assert (tmp_path / side).read_text() == "someone's"
        (tmp_path / side).unlink()
    assert not out.exists()


# --- the board -----------------------------------------------------------------------------------------


def _meta(tmp: Path, digest: str, method: str = "PSNR", **over) -> Path:
    meta = {
        "method": method,
        "authors": ["A. Tester"],
        "task": "high",
        "reference": "full",
        "higher_is_better": True,
        "dataset_digest": digest,
        "training_data": "none",
        "architecture": "hand-crafted",
        **over,
    }
    path = tmp / f"meta-{len(list(tmp.glob('meta-*')))}.json"
    path.write_text(json.dumps(meta))
    return path


@pytest.fixture(scope="module")
def psnr_high(tiny_build, tmp_path_factory):
    """PSNR's scores of the tiny build's high-level test split: a valid predictions file."""
    preds = tmp_path_factory.mktemp("psnr") / "psnr.csv"
    per_sample_scores(tiny_build[0], "high", "psnr").to_csv(preds, index=False)
    return preds


@pytest.fixture(scope="module")
def seven(tiny_judges, tmp_path_factory):
    """A second tiny build (seed 7): another build, with other labels for the same sample ids. It is
    labelled by the first build's judges, given from the cache, so that none is trained for it."""
    out = tmp_path_factory.mktemp("seven") / "seven.h5"
    given = [arg for task, path in tiny_judges.items() for arg in ("--policy", f"{task}={path}")]
    ok(myrmb("build-dataset", "--preset", "tiny", "--seed", "7", *given, "--out", out))
    return out


@pytest.mark.slow
def test_a_board_holds_one_build(tiny_build, seven, psnr_high, tmp_path):
    path, summary = tiny_build
    digest = summary["content_digest"]
    other = json.loads(Path(f"{seven}.build.json").read_text())["content_digest"]
    board = tmp_path / "board"
    preds = psnr_high
    ok(myrmb("submit", preds, "--meta", _meta(tmp_path, digest), "--dataset", path, "--board", board))
    preds7 = tmp_path / "psnr7.csv"
    per_sample_scores(seven, "high", "psnr").to_csv(preds7, index=False)
    res = myrmb(
        "submit", preds7, "--meta", _meta(tmp_path, other, "P7"), "--dataset", seven, "--board", board
    )
    refused(res, f"holds build {digest[:16]}", other[:16], "leaderboard rebase")
    assert len(list((board / "submissions").glob("*.json"))) == 1
    # a board mixed by hand is refused by every reader, and rebase moves it to one build
    rec = json.loads((board / "submissions" / "psnr-high.json").read_text())
    rec["meta"]["dataset_digest"] = other
    (board / "submissions" / "p7-high.json").write_text(json.dumps(rec))
    shutil.copyfile(board / "submissions" / "psnr-high.csv", board / "submissions" / "p7-high.csv")
    refused(myrmb("leaderboard", "render", "--board", board), "scored on 2 builds")
    refused(myrmb("leaderboard", "check", "--board", board, "--dataset", path), "scored on 2 builds")
    out = ok(myrmb("leaderboard", "rebase", "--board", board, "--dataset", path))
    assert "psnr-high: SRCC" in out and "p7-high: SRCC" in out
    ok(myrmb("leaderboard", "check", "--board", board, "--dataset", path))
    page = (board / "README.md").read_text()
    assert page.count("Dataset content digest") == 1 and other not in page


@pytest.mark.slow
def test_two_submissions_at_once_are_one_after_the_other(tiny_build, psnr_high, tmp_path):
    path, summary = tiny_build
    preds = psnr_high
    metas = [_meta(tmp_path, summary["content_digest"]) for _ in range(2)]
    board = tmp_path / "board"
    results = [None, None]

    def go(i):
        results[i] = myrmb("submit", preds, "--meta", metas[i], "--dataset", path, "--board", board)

    threads = [threading.Thread(target=go, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    codes = sorted(r.returncode for r in results)
    assert codes == [0, 2], [(r.returncode, r.stderr) for r in results]
    refused(next(r for r in results if r.returncode == 2), "exists (pass --replace)")


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["GMSD\u202e)tset(", "G\u200bMSD", "GMSD\u0085", "GM\u2066SD", "\ufeffGMSD", "GM\u2028SD"]
)
def test_board_names_that_could_pass_for_another_are_refused(tiny_build, psnr_high, tmp_path, name):
    path, summary = tiny_build
    preds = psnr_high
    meta = _meta(tmp_path, summary["content_digest"], name)
    res = myrmb("submit", preds, "--meta", meta, "--dataset", path, "--board", tmp_path / "b")
    hidden = next(c for c in name if not c.isalnum() and c not in ")(")
    refused(res, "field 'method'", "invisible or bidi control characters", f"U+{ord(hidden):04X}")
    assert not (tmp_path / "b").exists()
    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.leaderboard import parse_meta

    for field in ("authors", "architecture", "venue", "notes"):  # every text the board shows
        value = [f"A{name}"] if field == "authors" else f"x{name}"
        with pytest.raises(MyRMBError, match=f"field '{field}'.*invisible or bidi"):
            parse_meta(_meta(tmp_path, summary["content_digest"], "ok", **{field: value}))


# --- a signal in every writing command, then a rerun -------------------------------------------------


def _writers(path: Path, psnr: Path, tmp: Path) -> dict[str, tuple[list, Path]]:
    """Writing commands that finish in seconds on the tiny build: (arguments, what they write)."""
    out = tmp / "out"
    return {
        "references": (["references", "--task", "low", "--count", "40", "--out", out], out),
        "export": (["export", path, "--format", "iqa-folder", "--out", out], out),
        "stats": (["stats", path, "--out", out], out),
        "eval-iqa": (["eval-iqa", "--method", "ssim", "--dataset", path, "--out", out], out),
        "show-distortions": (["show-distortions", "--out", out], out),
        "submit": (["submit", psnr, "--meta", tmp / "meta.json", "--dataset", path, "--board", out], out),
    }


def _assert_whole(name: str, out: Path) -> None:
    """A writer's published output is complete: never a half file under the final name."""
    if name == "export":
        # export.json is written last, inside the folder that is published whole
        info = json.loads((out / "export.json").read_text())
        assert info["format"] == "iqa-folder" and (out / "high" / "meta_info.csv").is_file(), info
    else:
        with h5py.File(out, "r") as f:
            assert len(f["low/z"]) == 40, list(f)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, sig",
    [(n, signal.SIGINT) for n in ("references", "export", "stats", "eval-iqa", "show-distortions", "submit")]
    + [(n, signal.SIGKILL) for n in ("references", "export", "submit")],
    ids=lambda v: v.name if isinstance(v, signal.Signals) else v,
)
def test_a_signal_in_a_writing_command_leaves_no_half_file_and_a_rerun_works(
    tiny_build, psnr_high, tmp_path, name, sig
):
    path, summary = tiny_build
    (tmp_path / "meta.json").write_text(_meta(tmp_path, summary["content_digest"]).read_text())
    args, out = _writers(path, psnr_high, tmp_path)[name]
    proc = subprocess.Popen(
        [MYRMB, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(2.5)  # past start-up, into the work (a command that finished already is fine too)
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    if proc.returncode != 0:
        assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
        assert "Traceback" not in err
        # submit's output is a board folder, made before its first record; another output that exists
        # was published whole before the signal came, and the command had not yet exited
        if name != "submit" and out.exists():
            _assert_whole(name, out)
    res = myrmb(*args, *([] if name == "submit" or not out.exists() else ["--force"]))
    if name == "submit" and res.returncode == 2:
        refused(res, "exists (pass --replace)")  # the signal came after the record was stored
    else:
        ok(res)
    assert out.exists()
    leftovers = [p for p in [*tmp_path.iterdir(), *(out.iterdir() if out.is_dir() else [])]]
    assert not [p for p in leftovers if p.name.endswith(".partial")], leftovers


@pytest.mark.parametrize(
    "sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"]
)
def test_a_signal_while_the_command_line_loads_is_one_line(tiny_build, sig, status):
    # CI's contended cores can take seconds to import torch and OpenCV; a signal in that time is the same
    # clean stop as one during the work. The first run's .pyc files are warm, so 0.15 s is mid-import.
    proc = subprocess.Popen(
        [MYRMB, "info", str(tiny_build[0])],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(0.15)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "Traceback" not in err
    assert err.strip() in ("myrmb: interrupted", "myrmb: terminated"), err


_SLOW_IMPORT = """
import os, signal, sys, threading, time
from myrmb_data.cli import _on_signal
signal.signal(signal.{sig}, _on_signal)
threading.Timer(0.2, os.kill, (os.getpid(), signal.{sig})).start()
try:
    import slowmod
    print("imported", slowmod.done, flush=True)
    time.sleep(10)
    print("not stopped")
except BaseException as exc:
    print(type(exc).__name__, "after the import" if "slowmod" in sys.modules else "inside the import")
"""


@pytest.mark.parametrize("sig, raised", [("SIGINT", "KeyboardInterrupt"), ("SIGTERM", "Terminated")])
def test_a_signal_inside_a_commands_import_stops_it_after_the_import(tmp_path, sig, raised):
    # commands import torch when they need it; a signal raised inside a module's initialisation aborts
    # the process where C++ calls Python (pybind11), so the handler lets the import finish first
    slow = "import time\nfor _ in range(20):\n    time.sleep(0.05)\ndone = True\n"
    (tmp_path / "slowmod.py").write_text(slow)
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    res = subprocess.run(
        ["python", "-c", _SLOW_IMPORT.format(sig=sig)], capture_output=True, text=True, env=env, timeout=60
    )
    assert res.stdout.splitlines() == ["imported True", f"{raised} after the import"], res.stdout + res.stderr


_SIGNAL_IN_A_CALLBACK = """
import os, signal, sys, time
import h5py
from myrmb_data.cli import _on_signal, run
for s in (signal.SIGINT, signal.SIGTERM):
    signal.signal(s, _on_signal)
visit_links = h5py.Group.visititems_links

def visit_with_a_signal(self, func):
    def each(name, link):
        os.kill(os.getpid(), signal.{sig})
        time.sleep(0.2)
        return func(name, link)
    return visit_links(self, each)

h5py.Group.visititems_links = visit_with_a_signal
sys.exit(run(["info", sys.argv[1]]))
"""


@pytest.mark.parametrize(
    "sig, status, word", [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")]
)
def test_a_signal_inside_a_c_callback_is_a_clean_stop(tiny_build, sig, status, word):
    # raised inside h5py's visit of a file's links, the exception comes back as a SystemError
    res = subprocess.run(
        ["python", "-c", _SIGNAL_IN_A_CALLBACK.format(sig=sig), str(tiny_build[0])],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (res.returncode, res.stderr.strip()) == (status, f"myrmb: {word}"), res.stderr


_SIGNAL_WHILE_THE_POOL_IS_MADE = """
import multiprocessing, os, signal, time
from multiprocessing.pool import Pool
from myrmb_data.cli import _on_signal
from myrmb_data.core.workers import worker_pool
signal.signal(signal.SIGINT, _on_signal)
repopulate = Pool._repopulate_pool

def repopulate_then_a_signal(self):
    repopulate(self)  # the workers are started; Pool() has not returned yet
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)

Pool._repopulate_pool = repopulate_then_a_signal
try:
    with worker_pool(2) as pool:
        time.sleep(5)
    print("not stopped")
except KeyboardInterrupt:
    left = multiprocessing.active_children()
    print(f"stopped, {len(left)} workers left")
    for child in left:
        child.kill()
"""


def test_a_signal_while_a_worker_pool_is_made_leaves_no_worker_running():
    # interrupted inside Pool(), the workers it had started would outlive the command (and hold its pipes)
    res = subprocess.run(
        ["python", "-c", _SIGNAL_WHILE_THE_POOL_IS_MADE], capture_output=True, text=True, timeout=60
    )
    assert res.stdout.strip() == "stopped, 0 workers left", res.stdout + res.stderr[-2000:]


_SIGNAL_WHILE_AN_OUTPUT_IS_PROBED = """
import os, signal, sys, tempfile, time
from myrmb_data.cli import _on_signal
from myrmb_data.core.fileio import check_writable
signal.signal(signal.SIGINT, _on_signal)
mkstemp = tempfile.mkstemp

def mkstemp_then_a_signal(*args, **kwargs):
    made = mkstemp(*args, **kwargs)  # the probe exists; it is not removed yet
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)
    return made

tempfile.mkstemp = mkstemp_then_a_signal
try:
    check_writable(os.path.join(sys.argv[1], "out.h5"))
    time.sleep(5)
    print("not stopped")
except KeyboardInterrupt:
    print("stopped", sorted(os.listdir(sys.argv[1])))
"""


def test_a_signal_while_an_outputs_folder_is_probed_leaves_no_probe(tmp_path):
    res = subprocess.run(
        ["python", "-c", _SIGNAL_WHILE_AN_OUTPUT_IS_PROBED, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.stdout.strip() == "stopped []", res.stdout + res.stderr[-2000:]


@pytest.mark.slow
def test_an_output_on_a_read_only_file_system_is_one_line(tiny_build):
    refused(myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", "/proc/myrmb-export"))
    refused(
        myrmb("eval-iqa", "--method", "psnr", "--dataset", tiny_build[0], "--out", "/proc/r.json"), "/proc"
    )


@pytest.mark.parametrize(
    ("kwargs", "error", "needle"),
    [
        ({"level": 2.5}, TypeError, "level must be an int (1..5), or a pair (lo, hi) of ints, got 2.5"),
        ({"level": "3"}, TypeError, "got '3'"),
        ({"level": True}, TypeError, "got True"),
        ({"level": (1, 9)}, ValueError, "level 9 of 'gb' is outside 1..5"),
        ({"level": (4, 2)}, ValueError, "level range (4, 2) is empty"),
        ({"p": "half"}, TypeError, "p must be a number in [0, 1]"),
    ],
)
def test_a_transform_refuses_a_level_it_cannot_apply(kwargs, error, needle):
    """Issue 51: a level or p that is not one names the argument, as a ValueError or TypeError."""
    from myrmb_data.distortions.transforms import MyRMBDistortion

    with pytest.raises(error) as exc:
        MyRMBDistortion("gb", **kwargs)
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    ("image", "error", "needle"),
    [
        (np.zeros((0, 0, 3), np.uint8), ValueError, "the image is empty (shape (0, 0, 3))"),
        (np.full((8, 8, 3), np.nan), ValueError, "the float image has NaN or infinite values"),
        (np.full((8, 8, 3), 300.0), ValueError, "must lie in"),
        (np.full((8, 8, 3), -2.0), ValueError, "must lie in"),
    ],
)
def test_a_transform_refuses_an_image_it_cannot_distort(image, error, needle):
    """Issue 51: an empty, non-finite or out-of-range image is refused before OpenCV sees it (it was a
    cv2.error, or an all-white image returned silently)."""
    from myrmb_data.distortions.transforms import MyRMBDistortion, corrupt

    for call in (MyRMBDistortion("gb", 2, seed=0), lambda im: corrupt(im, severity=2, corruption_name="gb")):
        with pytest.raises(error) as exc:
            call(image)
        assert needle in str(exc.value)
    with pytest.raises(TypeError, match="severity must be an int"):
        corrupt(np.zeros((8, 8, 3), np.uint8), severity=2.5, corruption_name="gb")
    # the transform takes torch's conventions (uint8, or float in [0, 1]); corrupt also imagecorruptions'
    # 0..255 of any dtype (issue 53)
    with pytest.raises(ValueError, match="a float image must lie in \\[0, 1\\], found 200..200"):
        MyRMBDistortion("gb", 2, seed=0)(np.full((8, 8, 3), 200.0))
    with pytest.raises(TypeError, match="expected uint8 or float images, got int64"):
        MyRMBDistortion("gb", 2, seed=0)(np.zeros((8, 8, 3), np.int64))


def test_an_export_replaces_only_an_earlier_export(tiny_build, tmp_path):
    """Issue 51: --force replaces a folder an export wrote (its record lists what it wrote), never one
    holding the user's files; they stay as they were."""
    thesis = tmp_path / "thesis"
    (thesis / "chapters").mkdir(parents=True)
    (thesis / "thesis.tex").write_text("\\documentclass{book}")
    res = myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", thesis, "--force")
    refused(res, "not an export of this toolkit", "never a folder of other files")
    assert (thesis / "thesis.tex").read_text() == "\\documentclass{book}" and (thesis / "chapters").is_dir()
    out = tmp_path / "iqa"
    ok(myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", out))
    ok(myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", out, "--force"))  # its own: replaced
    (out / "notes.txt").write_text("mine")
    res = myrmb("export", tiny_build[0], "--format", "iqa-folder", "--out", out, "--force")
    refused(res, "holds 'notes.txt', which its export did not write")
    assert (out / "notes.txt").read_text() == "mine"


def test_a_sample_id_that_is_not_its_rows_is_refused_before_it_names_a_file(tiny_build, tmp_path):
    """Issue 51: an id of ../../../ESCAPED (digests recomputed) wrote files outside --out."""
    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.exports import file_name

    bad = tmp_path / "bad.h5"
    shutil.copy(tiny_build[0], bad)
    with h5py.File(bad, "r+") as f:
        ids = f["high/sample_id"][()]
        ids[0] = b"../../../ESCAPED"
        f["high/sample_id"][()] = ids
    redigest(bad)
    res = myrmb("export", bad, "--format", "iqa-folder", "--out", tmp_path / "out")
    refused(res, "high/sample_id of row 0 is '../../../ESCAPED', not the id its row makes")
    assert sorted(p.name for p in tmp_path.rglob("*ESCAPED*")) == []
    for name in ("../x", "a/b", "..", "", ".hidden"):
        with pytest.raises(MyRMBError, match="cannot name a file"):
            file_name(name, "sample id")
    assert file_name("high-00003-gb-2", "sample id") == "high-00003-gb-2"


def _small_disk(tmp_path):
    """A 1 MB tmpfs (as root), else None: smaller than every export of the tiny build."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0:
        return None
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True)
    return disk if res.returncode == 0 else None


PROGRESS_LINE = re.compile(r"[^:]+: \d+/\d+ \(\d+ s\)")


@pytest.mark.parametrize(
    "fmt",
    [
        "iqa-folder",
        pytest.param("hf", marks=pytest.mark.slow),
        pytest.param("lerobot", marks=pytest.mark.slow),
    ],
)
def test_an_export_onto_a_full_disk_is_one_line_and_leaves_nothing(tiny_build, tmp_path, fmt):
    """Issue 51: ENOSPC (a 1 MB tmpfs where the machine lets root mount one) or EFBIG (a file-size
    limit) during an export is one line, exit 2, and nothing of the export is left."""
    import resource

    disk = _small_disk(tmp_path)
    few = ["--episodes", "1"] if fmt == "lerobot" else []  # whole demonstrations: 26 per reference

    def error_lines(res):  # the progress lines of a stage that ran a while come before the error
        res.stderr = "\n".join(ln for ln in res.stderr.splitlines() if not PROGRESS_LINE.fullmatch(ln))
        return res

    try:
        if disk is not None:
            res = myrmb("export", tiny_build[0], "--format", fmt, "--out", disk / "out", *few)
            refused(error_lines(res), "cannot write the export (No space left on device)")
            assert os.listdir(disk) == []

            if few:  # the demonstrations take a while: one of the two write errors is enough here
                return

        def limit():
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (64 << 10, 64 << 10))  # below the CSVs' size

        cmd = [MYRMB, "export", str(tiny_build[0]), "--format", fmt, "--out", str(tmp_path / "out"), *few]
        res = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=limit, timeout=300)
        refused(error_lines(res), "cannot write the export (File too large)")
        assert sorted(os.listdir(tmp_path)) == ["disk"]
    finally:
        if disk is not None:
            subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_csv_past_its_bounds_is_refused_before_it_is_parsed(tiny_build, tmp_path):
    """Issue 51: a 10 MB line of ten million columns grew eval-iqa past 14 GB; every user CSV (predictions,
    labels) is measured first: a line too long, too many columns, too large a file, each said."""
    wide = tmp_path / "wide.csv"
    wide.write_bytes(b"sample_id," + b"x," * 5_000_000 + b"score\n")
    refused(
        myrmb("eval-iqa", "--predictions", wide, "--dataset", tiny_build[0]), "line 1 is longer than 64 KiB"
    )
    many = tmp_path / "many.csv"
    many.write_text(",".join(["sample_id", "score", *(f"c{i}" for i in range(100))]) + "\n")
    refused(myrmb("eval-iqa", "--predictions", many, "--dataset", tiny_build[0]), "header has 102 columns")
    labels = tmp_path / "labels.csv"
    labels.write_bytes(b"task,sample_id,q\n" + b"high," + b"9" * 70_000 + b",0.5\n")
    res = myrmb("eval-iqa", "--method", "psnr", "--labels", labels, "--dataset", tiny_build[0])
    refused(res, "line 2 is longer than 64 KiB (a labels CSV)")


def test_every_writer_refuses_a_read_only_place_in_one_line(tiny_build, tmp_path):
    """Issue 51's sweep: a read-only mount (as root, where permission bits do not stop a write) is one
    line for each kind of writer, before any work, and nothing is written there."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "ro", "tmpfs", str(ro)]).returncode:
        pytest.skip("needs root to mount a read-only tmpfs (the full-disk test covers the write errors)")
    try:
        for args in (
            ("export", tiny_build[0], "--format", "iqa-folder", "--out", ro / "out"),
            ("stats", tiny_build[0], "--out", ro / "stats"),
            ("publish-labels", tiny_build[0], "--out", ro / "pub", "--description", "x"),
            ("build-dataset", "--preset", "tiny", "--out", ro / "t.h5"),
            ("eval-iqa", "--method", "psnr", "--dataset", tiny_build[0], "--out", ro / "r.json"),
        ):
            line = refused(myrmb(*args))
            assert "writable" in line or "Read-only" in line or "cannot be created" in line, (args, line)
        assert os.listdir(ro) == []
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)
