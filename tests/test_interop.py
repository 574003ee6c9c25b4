"""Meeting the ecosystems: torch transforms, Hugging Face and image-folder exports, the Python API."""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch

import myrmb_data
from myrmb_data import distortions as D
from myrmb_data.core.errors import MyRMBError
from myrmb_data.distortions.transforms import MyRMBDistortion, corrupt
from myrmb_data.store import decode

ROOT = Path(__file__).resolve().parents[1]


def _stored(
    path: Path, task: str, ref: int, name: str, level: int, view: str
) -> tuple[np.ndarray, np.ndarray]:
    """(reference view, distorted view) of one build row."""
    with h5py.File(path) as f:
        g = f[task]
        refs, lv, dist = g["ref_id"][()], g["level"][()], decode(g["distortion"][()])
        (r0,) = np.flatnonzero((refs == ref) & (lv == 0))
        (r1,) = np.flatnonzero((refs == ref) & (lv == level) & (dist == name))
        return g[f"images/{view}"][r0], g[f"images/{view}"][r1]


@pytest.mark.parametrize("name", ["agn", "gb", "mb", "jpeg", "md"])
def test_the_transform_gives_the_builds_bytes(tiny_build, name):
    path, _ = tiny_build
    for task, view, ref, level in (("high", "side", 3, 4), ("low", "wrist45", 7, 2)):
        clean, stored = _stored(path, task, ref, name, level, view)
        chw = torch.from_numpy(clean).permute(2, 0, 1)
        t = MyRMBDistortion(name, level, seed=0, key=(task, ref, view))
        out = t(chw)
        assert out.dtype == torch.uint8 and out.shape == chw.shape
        assert torch.equal(out.permute(1, 2, 0), torch.from_numpy(stored))
        as_float = t(chw.float() / 255)  # float in [0, 1] in, float out, the same pixels
        assert as_float.dtype == torch.float32
        assert torch.equal((as_float * 255).round().to(torch.uint8), out)
        rng = D.image_rng(0, name, level, (task, ref, view))  # the numpy call, the build's generator
        assert np.array_equal(corrupt(clean, name, level, rng), stored)


def test_the_transform_as_an_augmentation(tiny_build):
    path, _ = tiny_build
    clean, _ = _stored(path, "high", 0, "agn", 1, "side")
    chw = torch.from_numpy(clean).permute(2, 0, 1)
    noise = MyRMBDistortion("agn", 3)  # no seed: fresh draws each call
    assert not torch.equal(noise(chw), noise(chw))
    blur = MyRMBDistortion("gb", 3)  # nothing random in a Gaussian blur
    assert torch.equal(blur(chw), blur(chw))
    seeded = [MyRMBDistortion("md", 5, seed=4) for _ in range(2)]  # a seed: the same sequence of draws
    batch = torch.stack([chw, chw.flip(-1)])
    first = [seeded[0](batch), seeded[0](batch)]
    second = [seeded[1](batch), seeded[1](batch)]
    assert all(torch.equal(a, b) for a, b in zip(first, second)) and not torch.equal(*first)
    assert first[0].shape == (2, 3, 128, 128)
    import torchvision.transforms.v2 as T

    pipeline = T.Compose([MyRMBDistortion("mb", 2), T.ToDtype(torch.float32, scale=True)])
    assert pipeline(chw).dtype == torch.float32
    for bad, msg in (
        (lambda: MyRMBDistortion("fog", 1), "unknown distortion type 'fog'"),
        (lambda: MyRMBDistortion("gb", 6), "outside 1..5"),
        (lambda: MyRMBDistortion("gb", 2, key=("high", 0, "side")), "needs the build's seed"),
        (lambda: MyRMBDistortion("gb", 2)(chw.permute(1, 2, 0)), "expected a \\(C, H, W\\)"),
    ):
        with pytest.raises(MyRMBError, match=msg):
            bad()


def test_dataset_layouts_and_transform(tiny_build):
    path, _ = tiny_build
    hwc = myrmb_data.MyRMBDataset(path, "low", "test")
    chw = myrmb_data.MyRMBDataset(path, "low", "test", layout="chw-float")
    a, b = hwc[5]["images/wrist45"], chw[5]["images/wrist45"]
    assert a.dtype == torch.uint8 and a.shape == (128, 128, 3)
    assert b.dtype == torch.float32 and b.shape == (3, 128, 128)
    assert torch.equal((b * 255).round().to(torch.uint8), a.permute(2, 0, 1))
    flip = myrmb_data.MyRMBDataset(path, "low", "test", layout="chw-float", transform=lambda x: x.flip(-1))
    assert torch.equal(flip[5]["images/wrist45"], b.flip(-1)) and flip[5]["q"] == chw[5]["q"]
    with pytest.raises(MyRMBError, match="unknown layout"):
        myrmb_data.MyRMBDataset(path, "low", "test", layout="nchw")


def test_iqa_folder_export_equals_the_file(tiny_build, tmp_path, run_cli):
    path, summary = tiny_build
    out = tmp_path / "kadid"
    code, _, err = run_cli("export", path, "--format", "iqa-folder", "--out", out)
    assert code == 0, err
    with h5py.File(path) as f:
        for task in ("high", "low"):
            with open(out / task / "meta_info.csv") as fh:
                rows = list(csv.DictReader(fh))
            assert list(rows[0]) == list(myrmb_data.exports.folder.META_COLUMNS)
            g = f[task]
            assert len(rows) == int((g["level"][()] > 0).sum()) * len(myrmb_data.tasks.task_spec(task).views)
            for r in rows[::97]:
                i = int(np.flatnonzero(decode(g["sample_id"][()]) == r["sample_id"])[0])
                img = cv2.cvtColor(cv2.imread(str(out / task / r["dist_name"])), cv2.COLOR_BGR2RGB)
                assert np.array_equal(img, g[f"images/{r['view']}"][i])
                (ref,) = np.flatnonzero((g["ref_id"][()] == g["ref_id"][i]) & (g["level"][()] == 0))
                ref_img = cv2.cvtColor(cv2.imread(str(out / task / r["ref_name"])), cv2.COLOR_BGR2RGB)
                assert np.array_equal(ref_img, g[f"images/{r['view']}"][ref])
                assert float(r["score"]) == pytest.approx(float(g["q"][i]), rel=1e-7)
                assert r["split"] == decode(g["split"][i : i + 1])[0] and int(r["level"]) == g["level"][i]
                assert r["type"] == decode(g["distortion"][i : i + 1])[0]
    rec = json.loads((out / "export.json").read_text())
    assert rec["source_content_digest"] == summary["content_digest"] and rec["format"] == "iqa-folder"
    code, _, err = run_cli("export", path, "--format", "iqa-folder", "--out", out)
    assert code == 2 and "already exists" in err
    code, _, err = run_cli("export", path, "--format", "iqa-folder", "--out", out, "--force")
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kadid"]  # no temporary folder left


@pytest.mark.slow
def test_hf_export_loads_with_the_datasets_library(tiny_build, tmp_path, monkeypatch):
    import datasets  # the hf extra, part of dev

    import myrmb_data.exports.hf

    path, summary = tiny_build
    out = tmp_path / "hf"
    monkeypatch.setattr(myrmb_data.exports.hf, "SHARD_ROWS", 50)  # several Parquet files per split
    counts = myrmb_data.export(path, "hf", out)
    n_train = counts["high"]["train"]
    assert len(list((out / "high").glob("train-*.parquet"))) == -(-n_train // 50) > 1
    assert json.loads((out / "export.json").read_text())["source_content_digest"] == summary["content_digest"]
    for task in ("high", "low"):
        # datasets caches a local folder under its name: another run's export to a folder called "hf"
        # would be read back (seen: the previous build's q), so this test keeps its own cache
        ds = datasets.load_dataset(str(out), task, cache_dir=str(tmp_path / "hf-cache"))
        with h5py.File(path) as f:
            g = f[task]
            split = decode(g["split"][()])
            for s, name in (("train", "train"), ("val", "validation"), ("test", "test")):
                assert ds[name].num_rows == int((split == s).sum()) == counts[task][s]
            view = myrmb_data.tasks.task_spec(task).views[-1]
            assert isinstance(ds["test"].features[f"images.{view}"], datasets.Image)
            row = ds["test"][3]
            i = int(np.flatnonzero(decode(g["sample_id"][()]) == row["sample_id"])[0])
            assert np.array_equal(np.asarray(row[f"images.{view}"]), g[f"images/{view}"][i])
            assert row["q"] == pytest.approx(float(g["q"][i])) and row["ed"] == pytest.approx(
                float(g["ed"][i])
            )
            label = "skill" if task == "high" else "action"
            assert np.allclose(row[label], g[label][i])
    default = datasets.load_dataset(str(out), cache_dir=str(tmp_path / "hf-cache"))  # high is the default
    assert default["train"].num_rows == counts["high"]["train"]


def test_the_python_api_is_presented(tiny_build):
    import pkgutil

    modules = {m.name for m in pkgutil.iter_modules(myrmb_data.__path__)}
    assert not modules & set(myrmb_data.__all__), "an export shadowed by its submodule once imported"
    for name in myrmb_data.__all__:
        obj = getattr(myrmb_data, name)
        assert name == "__version__" or (obj.__doc__ or "").strip(), name
    with pytest.raises(AttributeError):
        myrmb_data.nothing_here  # noqa: B018


@pytest.mark.slow
def test_the_readme_use_from_python_section_runs(tiny_build, tmp_path):
    text = (ROOT / "README.md").read_text()
    section = text.split("## Use from Python", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "the README's Use from Python section has no python block"
    script = tmp_path / "snippet.py"
    script.write_text("\n".join(blocks))
    res = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert res.returncode == 0, res.stderr[-3000:]


@pytest.mark.slow
def test_the_readme_quick_start_runs_as_written(policy_cache, tmp_path):
    """Each line of the README's first quick-start block, run by the installed ``myrmb`` in an empty
    folder, as a newcomer types them after ``./setup.sh``."""
    import shlex

    from installed import myrmb, ok

    text = (ROOT / "README.md").read_text()
    block = re.findall(r"```bash\n(.*?)```", text.split("## Quick start", 1)[1], re.S)[0]
    lines = [line.split(" #")[0].strip() for line in block.splitlines() if line.strip()]
    assert lines[0].startswith("myrmb build-dataset --preset tiny")
    for line in lines:
        program, *args = shlex.split(line)
        assert program == "myrmb", line
        ok(myrmb(*args, cwd=tmp_path))
    made = {p.name for p in tmp_path.iterdir()}
    assert {"tiny.h5", "psnr.json", "table.md", "stats", "distortions.png", "tiny_iqa"} <= made, made
    assert "| psnr |" in (tmp_path / "table.md").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("metric", ["psnr", "ssim"])
def test_pyiqa_metrics_by_name_agree_with_pyiqa_itself(tiny_build, run_cli, metric):
    import pyiqa

    from myrmb_data.iqa.criteria import criteria, minmax
    from myrmb_data.iqa.evaluate import per_sample_scores, select_rows
    from myrmb_data.store import KIND_DATASET, DatasetFile, open_file

    path, _ = tiny_build
    task = "low"  # two views a row (pyiqa's SSIM takes seconds a view on one CPU thread)
    ours = per_sample_scores(path, task, f"pyiqa:{metric}")
    direct = pyiqa.create_metric(metric, device="cpu")
    views = myrmb_data.tasks.task_spec(task).views
    with open_file(path, KIND_DATASET) as f, DatasetFile(path) as ds:
        rows = select_rows(ds, task, "test", False)
        g = f[task]
        lv, refs = g["level"][()], g["ref_id"][()]
        expected = []  # pyiqa itself on every third row (each row costs pyiqa a call per view)
        for i, r in list(zip(rows.index, rows.ref_id))[::3]:
            (ref_row,) = np.flatnonzero((refs == r) & (lv == 0))
            per_view = []
            for v in views:
                d = torch.from_numpy(g[f"images/{v}"][i]).permute(2, 0, 1)[None].float() / 255
                ref = torch.from_numpy(g[f"images/{v}"][ref_row]).permute(2, 0, 1)[None].float() / 255
                per_view.append(float(direct(d, ref)))
            expected.append(np.mean(per_view))
    assert list(ours.sample_id) == list(rows.sample_id)
    np.testing.assert_allclose(ours.score.to_numpy()[::3], expected, rtol=1e-6)
    code, out, err = run_cli(
        "eval-iqa",
        "--method",
        f"pyiqa:{metric}",
        "--dataset",
        path,
        "--task",
        task,
        "--bootstrap",
        "0",
        "--json",
    )
    assert code == 0, err
    res = json.loads(out)
    want = criteria(minmax(ours.score.to_numpy(), not direct.lower_better), rows.q)
    assert res["criteria"] == pytest.approx(want, abs=1e-6)
    assert res["higher_is_better"] is (not direct.lower_better)


def test_pyiqa_refusals(tiny_build, run_cli, monkeypatch):
    path, _ = tiny_build
    code, _, err = run_cli("eval-iqa", "--method", "pyiqa:no_such_metric", "--dataset", path)
    assert code == 2 and "unknown pyiqa metric 'no_such_metric'" in err
    monkeypatch.setitem(sys.modules, "pyiqa", None)
    code, _, err = run_cli("eval-iqa", "--method", "pyiqa:psnr", "--dataset", path)
    assert code == 2 and "pip install 'myrmb[pyiqa]'" in err
