"""Nothing lost, nothing let in: outputs that are inputs, concurrent writers, full disks, killed runs,
hostile TFRecord files."""

import contextlib
import json
import os
import re
import resource
import shutil
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from myrmb_data.build.shards import read_shard
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import TEMP_SUFFIX, atomic_target, file_sha256
from myrmb_data.sources.real import PNG_MAGIC, decode_image
from myrmb_data.sources.tfrecord import iter_records, masked_crc, parse_example, write_record
from myrmb_data.store import validate
from myrmb_data.tasks.presets import get_preset

MYRMB = shutil.which("myrmb")


_PROGRESS = re.compile(r"^[\w ./-]+: \d+/\d+ \(\d+ s\)$")  # progress.py's line on a slow machine


def _one_error_line(err: str) -> str:
    """The one error line; progress lines the work printed before it found the damage may precede it."""
    lines = [line for line in err.splitlines() if line.strip() and not _PROGRESS.match(line)]
    assert len(lines) == 1 and lines[0].startswith("myrmb: error: "), err
    return lines[0]


def _temps(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.endswith(TEMP_SUFFIX)]


# ---- outputs that are inputs ----------------------------------------------------------------------------


def test_an_output_that_is_an_input_is_refused(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    data = tmp_path / "data.h5"
    shutil.copyfile(path, data)
    before = data.read_bytes()
    link = tmp_path / "alias.h5"
    os.link(data, link)
    cases = [
        ("eval-iqa", "--method", "psnr", "--dataset", data, "--out", data, "--force"),
        ("eval-iqa", "--method", "psnr", "--dataset", data, "--out", link, "--force"),  # a hard link
        ("merge", data, "--out", data, "--force"),
        ("predict-iqa", data, "--dataset", data, "--out", data, "--force"),
    ]
    for args in cases:
        code, _, err = run_cli(*args)
        assert code == 2 and "is also an input of this command" in _one_error_line(err), (args, err)
    assert data.read_bytes() == before
    preds = tmp_path / "p.csv"
    preds.write_text("sample_id,score\n")
    code, _, err = run_cli("eval-iqa", "--predictions", preds, "--dataset", data, "--out", preds, "--force")
    assert code == 2 and "is also an input" in err and preds.read_text() == "sample_id,score\n"


def test_report_never_writes_over_its_inputs(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    res = tmp_path / "psnr.json"
    code, _, err = run_cli(
        "eval-iqa", "--method", "psnr", "--dataset", path, "--bootstrap", "0", "--out", res
    )
    assert code == 0, err
    keep = res.read_bytes()
    code, _, err = run_cli("report", res, "--out", res, "--force")
    assert code == 2 and "is also an input" in err and res.read_bytes() == keep
    code, _, err = run_cli("report", res, "--out", tmp_path / "psnr.md")  # its CSV would be psnr.csv
    assert code == 0, err
    code, _, err = run_cli("report", res, "--out", tmp_path / "psnr.md")
    assert code == 2 and "already exists" in err
    code, _, err = run_cli("report", res, "--out", tmp_path / "psnr.json.csv")
    assert code == 2 and "another suffix" in err


def test_report_refuses_what_is_not_a_result_in_one_line(tmp_path, run_cli):
    good = {
        "method": "psnr",
        "task": "high",
        "criteria": {"plcc": 0.5, "srcc": 0.5, "krcc": 0.4, "rmse": 0.2},
    }
    cases = {
        b"{": "not a valid result file (not JSON",
        b"\xff\xfe": "not a valid result file (not UTF-8 text)",
        b"[]": "holds no eval-iqa result",
        b"null": "needs method, task, criteria",
        json.dumps({**good, "criteria": {}}).encode(): "criteria must give plcc",
        json.dumps({**good, "criteria": {**good["criteria"], "srcc": "high"}}).encode(): "as numbers",
        json.dumps({**good, "task": "both"}).encode(): "task must be high or low",
    }
    for i, (data, reason) in enumerate(cases.items()):
        bad = tmp_path / f"bad{i}.json"
        bad.write_bytes(data)
        code, _, err = run_cli("report", bad, "--out", tmp_path / f"r{i}.md")
        assert code == 2 and reason in _one_error_line(err) and str(bad) in err, (data, err)
        assert not (tmp_path / f"r{i}.md").exists() and not (tmp_path / f"r{i}.csv").exists()
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps([good]))
    code, out, err = run_cli("report", ok, "--out", tmp_path / "ok.md")
    assert (
        code == 0
        and "| high | psnr | 0.5000 | 0.5000 | 0.4000 | 0.2000 |" in (tmp_path / "ok.md").read_text()
    )
    # one table compares methods scored on the same labels, each once
    scored = {"dataset_digest": "ab" * 32, "split": "test", "include_references": False}
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps([{**good, **scored}, {**good, **scored, "task": "low"}]))
    for other, reason in (
        ({**good, **scored}, f"a second psnr result for the high level (the first is in {a})"),
        ({**good, **scored, "method": "ssim", "split": "val"}, "split 'val' here, 'test' there"),
        ({**good, **scored, "method": "ssim", "dataset_digest": "cd" * 32}, "dataset_digest 'cdcd"),
        (
            {**good, **scored, "method": "ssim", "labels": "judge2.csv"},
            "labels 'judge2.csv' here, None there",
        ),
    ):
        b.write_text(json.dumps(other))
        code, _, err = run_cli("report", a, b, "--out", tmp_path / "two.md")
        assert code == 2 and reason in _one_error_line(err) and str(b) in err, (other, err)
        assert not (tmp_path / "two.md").exists()
    b.write_text(json.dumps({**good, **scored, "method": "ssim"}))
    code, _, err = run_cli("report", a, b, "--out", tmp_path / "two.md")
    assert code == 0 and (tmp_path / "two.md").read_text().count("| high |") == 2, err


def test_existing_pictures_need_force(tmp_path, run_cli):
    out = tmp_path / "sheet.png"
    out.write_bytes(b"keep")
    for cmd in (("preview", "--count", "2"), ("show-distortions",)):
        code, _, err = run_cli(*cmd, "--out", out)
        assert code == 2 and "--force" in _one_error_line(err)
        assert out.read_bytes() == b"keep"
    code, _, err = run_cli("preview", "--count", "2", "--out", out, "--force")
    assert code == 0 and out.read_bytes()[:8] == PNG_MAGIC


# ---- concurrent writers ---------------------------------------------------------------------------------


def test_the_later_publisher_is_refused(tmp_path):
    target = tmp_path / "y.bin"
    refused = pytest.raises(MyRMBError, match="appeared while this command was writing it")
    with refused, atomic_target(target) as a:  # A starts first ...
        a.write_bytes(b"A")
        with atomic_target(target) as b:  # ... B starts later, in its own temporary file
            assert b != a
            b.write_bytes(b"B")
        assert target.read_bytes() == b"B"  # B published first
    assert target.read_bytes() == b"B" and _temps(tmp_path) == []  # A's file did not replace it
    with atomic_target(target, force=True) as c:
        c.write_bytes(b"C")
    assert target.read_bytes() == b"C" and _temps(tmp_path) == []


@pytest.mark.slow
def test_two_builds_to_one_out_started_together(tiny_build, tmp_path):
    """One publishes, the other refuses in one line and leaves nothing behind. (Builds of one shard:
    the same writer and publisher as a whole build, a third of the work.)"""
    out = tmp_path / "same.h5"
    procs = [
        subprocess.Popen(
            [MYRMB, "build-dataset", "--preset", "tiny", "--shard", "3/3", "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        for _ in range(2)
    ]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    loser = next(err for c, err in results if c == 2)
    assert "already exists" in loser or "appeared while" in loser
    assert "Traceback" not in loser
    shard = read_shard(out)  # complete, with its shard record
    assert shard["shard"]["index"] == 3 and shard["counts"] == tiny_build[1]["counts"]
    assert [p.name for p in tmp_path.iterdir()] == ["same.h5"]  # no temporary file left


# ---- a full disk ----------------------------------------------------------------------------------------


def _small_file_limit(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.slow
def test_a_full_disk_keeps_the_old_file(tiny_build, tmp_path):
    path, _ = tiny_build
    out = tmp_path / "old.h5"
    shutil.copyfile(path, out)
    before = out.read_bytes()
    res = subprocess.run(
        [MYRMB, "build-dataset", "--preset", "tiny", "--out", str(out), "--force"],
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=_small_file_limit(4 << 20),  # the build needs about 60 MB
    )
    assert res.returncode == 2, res.stderr[-2000:]
    line = _one_error_line(res.stderr)
    assert "not written" in line and "the old file is untouched" in line
    assert out.read_bytes() == before and _temps(tmp_path) == []


# ---- killed runs ----------------------------------------------------------------------------------------


def _kill_when(cmd: list[str], env: dict, ready) -> list[str]:
    """Start ``cmd`` and SIGKILL it once ``ready(output lines so far)`` holds; its output lines."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    end = time.monotonic() + 600
    while not ready(lines) and proc.poll() is None:
        assert time.monotonic() < end
        time.sleep(0.02)
    assert proc.poll() is None, f"the run finished before it could be killed: {lines[-3:]}"
    proc.kill()
    proc.wait()
    reader.join(10)
    return lines


@pytest.mark.slow
def test_a_build_killed_anywhere_reruns_to_the_same_digest(tiny_build, policy_cache, tmp_path):
    expected = tiny_build[1]["content_digest"]
    out = tmp_path / "k.h5"
    cold = tmp_path / "cache"  # an empty cache: the policies are trained
    cmd = [MYRMB, "build-dataset", "--preset", "tiny", "--out", str(out)]
    points = {  # the policy cache each run reads (tiny_build trained the session's), and the progress
        # lines that say where the run is
        "policy training": (cold, lambda lines: any(line.startswith("train policy high") for line in lines)),
        "labelling": (policy_cache, lambda lines: bool(_temps(tmp_path))),
        "just before publishing": (
            policy_cache,
            lambda lines: any(os.path.getsize(p) > 40 << 20 for p in _temps(tmp_path)),
        ),
    }
    for name, (cache, ready) in points.items():
        lines = _kill_when(cmd, {**os.environ, "MYRMB_CACHE": str(cache)}, ready)
        assert not out.exists(), name
        if name == "policy training":  # the silent first part of training is announced
            first = get_preset("tiny").policy("high")
            said = f"on {first.n_train + first.n_val} clean samples, rendered first"
            assert any(said in line for line in lines), lines
    assert _temps(tmp_path), "a SIGKILLed writer leaves its temporary file"
    env = {**os.environ, "MYRMB_CACHE": str(policy_cache)}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert validate(out)["content_digest"] == expected
    assert _temps(tmp_path) == []
    assert not [p for c in (cold, policy_cache) for p in c.rglob("*" + TEMP_SUFFIX)]


@pytest.mark.slow
def test_a_damaged_cached_policy_is_trained_again(
    tiny_build, tiny_judges, policy_cache, tmp_path, run_cli, monkeypatch
):
    cache = tmp_path / "cache"
    shutil.copytree(policy_cache, cache)
    low = cache / tiny_judges["low"].relative_to(policy_cache)  # the quicker of the two to train again
    whole = low.read_bytes()
    low.write_bytes(whole[: len(whole) // 3])  # a cache entry cut short (a full disk, a bad copy)
    monkeypatch.setenv("MYRMB_CACHE", str(cache))
    out = tmp_path / "again.h5"
    code, stdout, err = run_cli("build-dataset", "--preset", "tiny", "--out", out)
    assert code == 0, err
    assert f"the cached policy cannot be used ({low}: " in stdout and "training it again" in stdout
    assert validate(out)["content_digest"] == tiny_build[1]["content_digest"]
    assert low.read_bytes() == whole  # trained again to the same bytes


# ---- hostile TFRecord files -----------------------------------------------------------------------------


def _record_head(length: int) -> bytes:
    head = struct.pack("<Q", length)
    return head + struct.pack("<I", masked_crc(head))


@pytest.mark.parametrize("length", [2**33, 2**40, 2**63, 2**64 - 1])
def test_a_huge_record_length_is_a_truncated_record(tmp_path, length):
    p = tmp_path / "x.tfrecord"
    with open(p, "wb") as fh:
        write_record(fh, b"ok")
        fh.write(_record_head(length) + b"tiny")
    with pytest.raises(MyRMBError, match="truncated record at offset 18"):
        list(iter_records(p))


def test_a_varint_past_64_bits_is_refused():
    # field 1 (Features), LEN whose length varint has 10 bytes, the last with more than bit 0 set
    with pytest.raises(ValueError, match="varint past 64 bits"):
        parse_example(b"\x0a" + b"\xff" * 9 + b"\x7f")
    # the largest 64-bit varint still reads (an int64 of -1)
    ints = b"\x1a\x0b\x08" + b"\xff" * 9 + b"\x01"  # Feature.int64_list = [2**64 - 1]
    entry = b"\x0a\x01k\x12" + bytes([len(ints)]) + ints
    feats = b"\x0a" + bytes([len(entry)]) + entry
    out = parse_example(b"\x0a" + bytes([len(feats)]) + feats)
    assert out["k"][0] == "int64" and out["k"][1].tolist() == [-1]


def test_a_huge_png_is_refused_before_decoding():
    import zlib

    ihdr = struct.pack(">IIBBBBB", 12000, 12000, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    with pytest.raises(MyRMBError, match="image is 12000x12000, expected 128x128"):
        decode_image(PNG_MAGIC + chunk + b"\0" * 64, "x.tfrecord record 0")
    import cv2

    ok, jpg = cv2.imencode(".jpg", np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(MyRMBError, match="image is 96x64"):
        decode_image(jpg.tobytes(), "y")
    ok, png = cv2.imencode(".png", np.full((128, 128, 3), 7, np.uint8))
    assert decode_image(png.tobytes(), "z").shape == (128, 128, 3)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes_are_records_or_one_error(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("tf") / "f.tfrecord"
    p.write_bytes(data)
    with contextlib.suppress(MyRMBError, ValueError):  # rlds turns a ValueError into a MyRMBError
        for _, rec in iter_records(p):
            parse_example(rec)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_payloads_in_valid_records(tmp_path_factory, payload):
    p = tmp_path_factory.mktemp("tf") / "g.tfrecord"
    with open(p, "wb") as fh:
        write_record(fh, payload)
    ((offset, rec),) = list(iter_records(p))
    assert offset == 0 and rec == payload
    with contextlib.suppress(ValueError):
        parse_example(rec)


# ---- validate against damaged files ---------------------------------------------------------------------


def test_hand_edited_attributes_are_caught(tiny_build, tmp_path, run_cli):

    path, _ = tiny_build
    cases = {
        "no digest": (lambda f: f.attrs.__delitem__("content_digest"), "no content digest"),
        "complete as text": (lambda f: f.attrs.__setitem__("complete", "yes"), "incomplete file"),
        "complete as 1": (lambda f: f.attrs.__setitem__("complete", 1), "incomplete file"),
        "seed edited": (lambda f: f.attrs.__setitem__("seed", 99), "attributes do not match their digest"),
        "no attrs digest": (lambda f: f.attrs.__delitem__("attrs_digest"), "no attribute digest"),
        "kind as array": (lambda f: f.attrs.__setitem__("kind", np.arange(3)), "not a MyRMB dataset or"),
        "schema as text": (lambda f: f.attrs.__setitem__("schema_version", "abc"), "is not a number"),
    }
    for name, (edit, msg) in cases.items():
        bad = tmp_path / "bad.h5"
        shutil.copyfile(path, bad)
        with h5py.File(bad, "r+") as f:
            edit(f)
        code, _, err = run_cli("validate", bad)
        assert code == 2 and msg in _one_error_line(err), (name, err)
    with h5py.File(bad, "r+") as f:  # deleting the digest and changing the data is caught too
        del f.attrs["content_digest"]
        f["high"]["ed"][3] = 0.5
    code, _, err = run_cli("validate", bad)
    assert code == 2


def _fuzz(path: str, seed: int) -> dict:
    """Seeded single-bit flips over a dataset file, each validated and flipped back; run in a child
    process so that a crash of the HDF5 library would fail the test instead of killing the suite."""

    from myrmb_data.store import iter_datasets

    clean = validate(path)
    regions = []  # byte ranges of the data arrays' chunks
    with h5py.File(path) as f:
        for _, ds in iter_datasets(f):
            if ds.chunks is None:
                if ds.id.get_offset() is not None:
                    regions.append((ds.id.get_offset(), ds.id.get_storage_size()))
                continue
            for i in range(ds.id.get_num_chunks()):
                info = ds.id.get_chunk_info(i)
                regions.append((info.byte_offset, info.size))
        attr_values = [
            str(f.attrs[k]) for k in ("source", "preset", "versions", "policies", "distortion_table")
        ]
    data = Path(path).read_bytes()
    attr_regions = [(data.find(v.encode()), len(v)) for v in attr_values]
    assert all(a > 0 for a, _ in attr_regions)
    rng = np.random.default_rng(seed)
    plan = (
        [("data", *r) for r in (regions[i] for i in rng.integers(0, len(regions), 100))]
        + [("attribute", *r) for r in (attr_regions[i] for i in rng.integers(0, len(attr_regions), 50))]
        + [("anywhere", 0, len(data))] * 100
    )
    counts: dict = {}
    with open(path, "r+b") as fh:
        for where, start, size in plan:
            pos, bit = int(start + rng.integers(0, size)), int(rng.integers(0, 8))
            fh.seek(pos)
            byte = fh.read(1)[0]
            for value in (byte ^ (1 << bit), byte):  # flip, validate, flip back
                fh.seek(pos)
                fh.write(bytes([value]))
                fh.flush()
                if value != byte:
                    try:
                        validate(path)
                        outcome = "passed"
                    except MyRMBError:
                        outcome = "detected"
                    c = counts.setdefault(where, {"detected": 0, "passed": 0})
                    c[outcome] += 1
    assert validate(path) == clean
    return counts


def _set(f, key: str, row: int, value) -> None:
    data = f[key][()]
    data[row] = value
    f[key][...] = data


def _replace(f, key: str, data) -> None:
    del f[key]
    f.create_dataset(key, data=data)


# Edits that keep a file openable as HDF5 but break what every reader relies on (not only `validate`).
BROKEN = {
    "q not finite": (lambda f: _set(f, "high/q", 5, np.nan), "high/q outside [0, 1] or not finite"),
    "unknown split": (lambda f: _set(f, "high/split", 3, b"bogus"), "high/split has values other than"),
    "orphan row": (lambda f: _set(f, "high/ref_id", 7, 99999), "distorted rows of reference 99999"),
    "small images": (
        lambda f: _replace(f, "high/images/side", np.zeros((260, 64, 64, 3), np.uint8)),
        "high/images/side is uint8 (260, 64, 64, 3), expected uint8 (260, 128, 128, 3)",
    ),
    "q as text": (lambda f: _replace(f, "low/q", np.array([b"x"] * 260)), "low/q is |S1"),
    "short column": (lambda f: _replace(f, "low/ed", np.zeros(100, np.float32)), "low/ed is float32 (100,)"),
    "unknown type": (lambda f: _set(f, "low/distortion", 9, b"zzz"), "unknown type(s) 'zzz'"),
    "level 77": (lambda f: _set(f, "low/level", 9, 77), "low/level outside 0..5"),
    "duplicate id": (
        lambda f: _set(f, "low/sample_id", 9, f["low/sample_id"][10]),
        "sample_id has duplicates",
    ),
    "no count": (lambda f: f["low"].attrs.__delitem__("count"), "task group 'low' has no row count"),
}


@pytest.mark.parametrize("broken", BROKEN)
def test_every_reader_refuses_a_broken_file_in_one_line(tiny_build, tmp_path, run_cli, broken):

    edit, reason = BROKEN[broken]
    path = tmp_path / "broken.h5"
    shutil.copyfile(tiny_build[0], path)
    with h5py.File(path, "a") as f:
        edit(f)
    commands = [
        ["info", path],
        ["eval-iqa", "--method", "psnr", "--dataset", path, "--bootstrap", "0"],
        ["stats", path, "--out", tmp_path / "stats"],
        ["export", path, "--format", "iqa-folder", "--out", tmp_path / "export"],
    ]
    for args in commands:
        code, _, err = run_cli(*args)
        assert code == 2, (args, err)
        line = _one_error_line(err)
        assert line.startswith(f"myrmb: error: {path}: ") and reason in line, (args, line)
    assert not (tmp_path / "stats").exists() and not (tmp_path / "export").exists()


def _damaged_copy(src: Path, path: Path) -> None:
    """``src`` with its low-level wrist45 view stored gzip-compressed (as `--compression gzip` stores
    it) and row 30's deflate stream garbled, as a bad disk block would leave it."""

    shutil.copyfile(src, path)
    with h5py.File(path, "a") as f:
        data = f["low/images/wrist45"][()]
        del f["low/images/wrist45"]
        f.create_dataset("low/images/wrist45", data=data, chunks=(1, 128, 128, 3), compression="gzip")
        info = f["low/images/wrist45"].id.get_chunk_info(30)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        block = fh.read(64)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes(b ^ 0xFF for b in block))


@pytest.mark.slow
def test_a_damaged_chunk_is_one_line_naming_field_and_rows(tiny_build, tmp_path):
    path = tmp_path / "rot.h5"
    _damaged_copy(tiny_build[0], path)
    for args in (
        ["stats", path, "--out", tmp_path / "stats"],
        ["eval-iqa", "--method", "psnr", "--split", "all", "--dataset", path, "--bootstrap", "0"],
    ):
        res = subprocess.run([MYRMB, *map(str, args)], capture_output=True, text=True, timeout=300)
        assert res.returncode == 2, res.stderr[-2000:]
        line = _one_error_line(res.stderr)
        assert f"{path}: low/" in line and "cannot be read, the file is damaged" in line, line
    assert not (tmp_path / "stats").exists()


def test_a_damaged_chunk_read_by_a_dataloader_worker_is_still_one_line(tiny_build, tmp_path):
    import torch

    from myrmb_data.core.errors import user_message
    from myrmb_data.store.dataset import MyRMBDataset

    path = tmp_path / "rot.h5"
    _damaged_copy(tiny_build[0], path)
    data = MyRMBDataset(path, "low", split=None)
    loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=1, multiprocessing_context="fork")
    with pytest.raises(MyRMBError) as caught:
        list(loader)
    assert "Original Traceback" in str(caught.value)  # what torch re-raises in the main process
    assert user_message(caught.value) == (
        f"{path}: low/images/wrist45 row 30 cannot be read, the file is damaged "
        "(Error -3 while decompressing data: incorrect data check)"
    )


@pytest.mark.slow
def test_bit_flips_never_crash_validate_and_data_flips_are_caught(process_shards, tmp_path):
    import json
    import sys

    # a shard of the tiny build (a third of its rows, its own digest): 250 validations of a smaller file
    path = tmp_path / "flip.h5"
    shutil.copyfile(process_shards[0], path)
    res = subprocess.run(
        [sys.executable, __file__, str(path), "0"], capture_output=True, text=True, timeout=900
    )
    assert res.returncode == 0, res.stderr[-3000:]
    counts = json.loads(res.stdout.splitlines()[-1])
    print("bit flips:", counts)  # the rest ("anywhere"): shown with pytest -s
    assert counts["data"]["passed"] == 0 and counts["data"]["detected"] == 100
    assert counts["attribute"]["passed"] == 0 and counts["attribute"]["detected"] == 50
    assert sum(counts["anywhere"].values()) == 100


if __name__ == "__main__":  # the child process of the bit-flip test
    import json
    import sys

    print(json.dumps(_fuzz(sys.argv[1], int(sys.argv[2]))))


# ---- weight files ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_weights_without_a_published_checksum_are_used_only_once_imported(weight_home, tmp_path, run_cli):
    import torch

    from myrmb_data.iqa import weights

    w = weights.WEIGHTS["dists"]
    folder = weights.cache_dirs()[w.cache]
    folder.mkdir(parents=True, exist_ok=True)
    placed = folder / w.filename
    ones = torch.ones(1, 1475, 1, 1) / 2950
    torch.save({"alpha": ones, "beta": ones}, placed)  # put there by hand, not imported
    with pytest.raises(
        MyRMBError, match="publisher gives no checksum; install it with `myrmb weights import"
    ):
        weights.locate("dists")
    src = tmp_path / w.filename
    shutil.move(placed, src)
    # what is imported must at least be the tensors DISTS reads; nothing is installed otherwise
    junk = tmp_path / "junk" / w.filename
    junk.parent.mkdir()
    for content, reason in [
        (b"not a pickle", "not a PyTorch weight file"),
        ({"alpha": ones}, "does not hold the tensors of dists_weights.pt (alpha (1, 1475, 1, 1)"),
        ({"alpha": ones, "beta": torch.ones(3)}, "does not hold the tensors"),
    ]:
        junk.write_bytes(content) if isinstance(content, bytes) else torch.save(content, junk)
        code, _, err = run_cli("weights", "import", junk)
        assert code == 2 and reason in _one_error_line(err), err
        assert not placed.exists()
    (tmp_path / "a-file").write_text("x")
    for where, reason in [
        (tmp_path / "a-file", "exists and is not a folder"),
        ("/proc/x", "cannot be created"),
    ]:
        code, _, err = run_cli("weights", "import", src, "--weights-dir", where)
        assert code == 2 and reason in _one_error_line(err), err
    code, _, err = run_cli("weights", "import", src)
    assert code == 0, err
    assert weights.locate("dists") == placed
    pins = json.loads((folder / weights.PINS).read_text())
    assert pins[w.filename] == file_sha256(placed) and len(pins[w.filename]) == 64
    placed.write_bytes(placed.read_bytes() + b"x")  # swapped after import
    with pytest.raises(MyRMBError, match="differs from the one recorded"):
        weights.locate("dists")
    code, out, _ = run_cli("weights", "status")
    assert "changed since import" in out


def test_a_full_published_checksum_is_checked_in_full(weight_home):
    import dataclasses

    from myrmb_data.iqa import weights

    assert len(weights.WEIGHTS["vgg16"].sha256) == 64 and len(weights.WEIGHTS["clip_rn50"].sha256) == 64
    path = weight_home("vgg16", {"w": np.zeros(3)})  # the fixture trusts the file's 8-hex prefix ...
    w = weights.WEIGHTS["vgg16"]
    full = file_sha256(path)
    weights.WEIGHTS["vgg16"] = dataclasses.replace(
        w, sha256=full[:8] + "0" * 56
    )  # ... a full value must match
    try:
        with pytest.raises(MyRMBError, match="does not match"):
            weights.locate("vgg16")
    finally:
        weights.WEIGHTS["vgg16"] = w
    assert weights.locate("vgg16") == path


@pytest.mark.slow
def test_train_iqa_force_keeps_the_old_checkpoint_until_the_new_one_is_complete(tiny_build, tmp_path):
    from myrmb_data.iqa.learned import IQAConfig
    from myrmb_data.iqa.train import train_iqa
    from myrmb_data.tasks.presets import get_iqa_preset

    out = tmp_path / "model.pt"
    out.write_bytes(b"the old checkpoint")
    cfg, tr = IQAConfig("low"), get_iqa_preset("tiny", "low")

    class Killed(Exception):
        pass

    def kill(epoch):
        raise Killed

    with pytest.raises(Killed):  # stopped after its first (improving) epoch
        train_iqa(tiny_build[0], cfg, tr, out, seed=0, force=True, on_epoch=kill)
    assert out.read_bytes() == b"the old checkpoint"
    train_iqa(tiny_build[0], cfg, tr, out, seed=0, force=True)
    assert out.read_bytes() != b"the old checkpoint"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.log.csv", "model.pt"]


def test_folder_outputs_need_force(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    out = tmp_path / "stats"
    (tmp_path / "text.h5").write_text("not a dataset")
    code, _, err = run_cli("stats", tmp_path / "text.h5", "--out", out)
    assert code == 2 and "text.h5: not a readable HDF5 file" in _one_error_line(err)
    assert not out.exists()  # refused before the folder is made
    code, _, err = run_cli("stats", path, "--out", out)
    assert code == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = run_cli("stats", path, "--out", out)
    assert code == 2 and "already exists (pass --force" in _one_error_line(err)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    code, _, err = run_cli("stats", path, "--out", out, "--force")
    assert code == 0, err
    assert sorted(before) == sorted(p.name for p in out.iterdir())


def test_a_folder_where_a_file_goes_is_refused_even_with_force(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    folder, file = tmp_path / "taken.h5", tmp_path / "taken.txt"
    folder.mkdir()
    file.write_text("keep me")
    cases = [
        (["build-dataset", "--preset", "tiny", "--out", folder, "--force"], folder, "is a folder"),
        (
            ["eval-iqa", "--method", "psnr", "--dataset", path, "--out", folder, "--force"],
            folder,
            "is a folder",
        ),
        (["export", path, "--format", "iqa-folder", "--out", file, "--force"], file, "is a file"),
    ]
    for args, target, found in cases:
        code, _, err = run_cli(*args)  # the build's was an IsADirectoryError after all its work
        assert code == 2 and f"{target}: {found}; this command writes a" in _one_error_line(err), err
    assert folder.is_dir() and not any(folder.iterdir()) and file.read_text() == "keep me"
    assert not _temps(tmp_path)


def test_a_folder_that_takes_no_files_is_one_line(tiny_build, tmp_path, run_cli):
    """/proc lets root pass the access check and then refuses every new file: the write itself fails."""
    path, _ = tiny_build
    for args in (
        ["eval-iqa", "--method", "psnr", "--dataset", path, "--bootstrap", "0", "--out", "/proc/e.json"],
        ["export", path, "--format", "iqa-folder", "--out", "/proc/ex"],
        ["stats", path, "--out", "/proc/st"],
    ):
        code, _, err = run_cli(*args)
        line = _one_error_line(err)
        assert code == 2 and "/proc" in line and ("cannot be" in line or "not writable" in line), err


def test_a_checkpoint_written_twice_has_the_same_bytes(tmp_path):
    import torch

    from myrmb_data.core import checkpoints

    info, tensors = {"format": "myrmb-test/1", "n": 3}, {"state_dict": {"w": torch.arange(6.0).reshape(2, 3)}}
    a = checkpoints.save(tmp_path / "a.pt", info, tensors)
    b = checkpoints.save(tmp_path / "b.pt", info, tensors)  # another name, another random temporary file
    assert a == b == file_sha256(tmp_path / "a.pt")
    got, payload = checkpoints.read(tmp_path / "a.pt", "myrmb-test/1", "test", ("state_dict",))
    assert got == info and torch.equal(payload["state_dict"]["w"], tensors["state_dict"]["w"])
    with pytest.raises(MyRMBError, match="checkpoint format 'myrmb-test/1', expected 'other/1'"):
        checkpoints.read(tmp_path / "a.pt", "other/1", "test")
    with pytest.raises(MyRMBError, match="not a MyRMB test checkpoint \\(no optimizer in it\\)"):
        checkpoints.read(tmp_path / "a.pt", "myrmb-test/1", "test", ("optimizer",))
    data = (tmp_path / "a.pt").read_bytes()
    torch.save([1, 2], tmp_path / "list.pt")
    (tmp_path / "folder.pt").mkdir()
    bad = {
        "junk.pt": (b"not a zip", "not a torch.save file of tensors and plain values"),
        "half.pt": (data[: len(data) // 2], "a damaged or truncated torch archive"),
        "empty.pt": (b"", "empty or truncated"),
        "list.pt": (None, "no info_json in it"),
        "folder.pt": (None, None),
    }
    for name, (content, why) in bad.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
        want = (
            f"{name}: a folder, not a checkpoint"
            if why is None
            else f"{name}: not a MyRMB test checkpoint ({why})"
        )
        with pytest.raises(MyRMBError) as exc:
            checkpoints.read(tmp_path / name, "myrmb-test/1", "test")
        assert str(exc.value).endswith(want), str(exc.value)
