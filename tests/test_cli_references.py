import cv2
import numpy as np

from myrmb_data.sources import get_source
from myrmb_data.store import read_references


def test_references_roundtrip(tmp_path, run_cli):
    out = tmp_path / "refs.h5"
    code, stdout, _ = run_cli("references", "--task", "low", "--count", "5", "--seed", "7", "--out", out)
    assert code == 0, stdout
    batch = read_references(out)
    direct = get_source().references("low", range(5), seed=7)
    for key in direct.arrays:
        np.testing.assert_array_equal(batch.arrays[key], direct.arrays[key])
    assert [p.name for p in tmp_path.iterdir()] == ["refs.h5"]


def test_existing_output_is_refused_without_force(tmp_path, run_cli):
    out = tmp_path / "refs.h5"
    out.write_bytes(b"keep me")
    code, _, err = run_cli("references", "--count", "2", "--out", out)
    assert code == 2 and "--force" in err
    assert out.read_bytes() == b"keep me"


def test_bad_arguments_give_one_line_and_no_file(tmp_path, run_cli):
    cases = [
        ("--count", "0", "--out", tmp_path / "a.h5"),
        ("--count", "-3", "--out", tmp_path / "b.h5"),
        ("--task", "middle", "--count", "2", "--out", tmp_path / "c.h5"),
        ("--count", "2", "--out", tmp_path / "missing" / "d.h5"),
        ("--count", "2", "--seed", "-1", "--out", tmp_path / "e.h5"),  # was a ValueError traceback
        # 9 TiB: refused before rendering, not a numpy MemoryError traceback (or a swapping machine)
        ("--task", "low", "--count", "100000000", "--out", tmp_path / "f.h5"),
    ]
    for args in cases:
        code, _, err = run_cli("references", *args)
        assert code == 2, args
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("myrmb: error:"), err
    assert "100,000,000 low-level references take 9,157.1 GiB in memory, more than this machine's" in err
    code, _, err = run_cli("preview", "--count", "65", "--out", tmp_path / "p.png")  # a sheet, not a dump
    assert code == 2 and "less than or equal to 64" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_unwritable_folder(tmp_path, run_cli):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        import os

        if os.access(ro, os.W_OK):  # root ignores permission bits: use a path under a file instead
            target = tmp_path / "afile"
            target.write_text("x")
            out = target / "x.h5"
        else:
            out = ro / "x.h5"
        code, _, err = run_cli("references", "--count", "2", "--out", out)
        assert code == 2 and "myrmb: error:" in err
    finally:
        ro.chmod(0o700)


def test_preview_draws_a_contact_sheet(tmp_path, run_cli):
    out = tmp_path / "grid.png"
    code, _, err = run_cli("preview", "--task", "high", "--count", "3", "--out", out)
    assert code == 0, err
    img = cv2.imread(str(out))
    assert img.shape[1] == 3 * 128 * 2 and img.shape[0] > 3 * 128 * 2


def test_source_report_prints_the_diagnostics(run_cli):
    code, out, err = run_cli("source-report", "--count", "400", "--json")
    assert code == 0, err
    import json

    rep = json.loads(out)
    assert set(rep["high"]["skill_distribution"]) == {"route", "pickup", "perturb", "go_next"}
    assert set(rep["low"]["z_r2"]) == {"vx", "vy", "vz", "wz"}


def test_source_report_shows_each_tasks_sampling():
    import contextlib

    from myrmb_data.sources import get_source
    from myrmb_data.sources.report import source_report

    seen = {}

    @contextlib.contextmanager
    def stage(name, total):
        seen[name] = [total, 0]
        yield lambda n: seen[name].__setitem__(1, seen[name][1] + n)

    rep = source_report(get_source("synthetic"), 300, 0, stage=stage)
    assert seen == {"sample high": [300, 300], "sample low": [300, 300]} and rep["high"]["n"] == 300
