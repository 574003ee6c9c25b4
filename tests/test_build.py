import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from scipy import stats as sps
from torch.utils.data import DataLoader

from myrmb_data.build import BuildConfig, assign_splits, build_dataset, run_policy
from myrmb_data.build import dataset as B
from myrmb_data.core.errors import MyRMBError
from myrmb_data.judges.reference import load_checkpoint
from myrmb_data.store import SCHEMA_VERSION, content_digest, decode, fields, validate
from myrmb_data.store.dataset import MyRMBDataset
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import get_preset

TINY = get_preset("tiny")


def _policy(path, task):
    with h5py.File(path) as f:
        sha = json.loads(f.attrs["policies"])[task]["sha256"]
    from myrmb_data.judges.reference import cache_dir

    for ckpt in cache_dir().glob(f"{task}-*.pt"):
        policy, _, digest = load_checkpoint(ckpt, task)
        if digest == sha:
            return policy
    raise AssertionError("checkpoint not in the cache")


def test_counts_ids_and_layout(tiny_build):
    path, summary = tiny_build
    assert summary["counts"] == {"high": 260, "low": 260}
    with h5py.File(path) as f:
        for task in TASKS:
            g = f[task]
            for p, field in fields(task):
                assert g[p].shape == (260, *field.shape) and g[p].dtype == field.dtype
            ids = decode(g["sample_id"][()])
            assert (
                len(set(ids)) == 260 and ids[0] == f"{task}-00000-none-0" and ids[1] == f"{task}-00000-agn-1"
            )
            dist, level = decode(g["distortion"][()]), g["level"][()]
            for name in ("agn", "gb", "mb", "jpeg", "md"):
                assert (dist == name).sum() == 50
                assert sorted(set(level[dist == name])) == [1, 2, 3, 4, 5]
            assert (level == 0).sum() == 10


def test_references_have_zero_ed_and_q_is_the_paper_normalisation(tiny_build):
    path, _ = tiny_build
    with h5py.File(path) as f:
        for task in TASKS:
            ed, q, level = f[task]["ed"][()], f[task]["q"][()], f[task]["level"][()]
            assert np.all(ed[level == 0] == 0) and np.all(ed[level > 0] > 0)
            np.testing.assert_allclose(q, (ed.max() - ed) / (ed.max() - ed.min()), atol=1e-6)
            assert q.min() == 0 and q.max() == 1


def test_reference_images_are_the_sources_and_distortions_regenerate(tiny_build):
    from myrmb_data import distortions as D
    from myrmb_data.sources import get_source

    path, _ = tiny_build
    refs = get_source().references("low", [3], seed=0)
    with h5py.File(path) as f:
        g = f["low"]
        row = 3 * 26
        np.testing.assert_array_equal(g["images/wrist45"][row], refs.arrays["images/wrist45"][0])
        agn3 = row + 1 + 2  # agn level 3
        again = D.distort(refs.arrays["images/wrist225"], "agn", 3, 0, [("low", 3, "wrist225")]).images[0]
        np.testing.assert_array_equal(g["images/wrist225"][agn3], again)
        assert g["params/noise_sigma"][agn3] == pytest.approx(D.AGN_SIGMA[2])
        assert np.isnan(g["params/blur_sigma"][agn3])


def test_ed_is_the_distance_between_frozen_policy_embeddings(tiny_build):
    path, _ = tiny_build
    for task in TASKS:
        policy = _policy(path, task)
        with h5py.File(path) as f:
            g = f[task]
            rows = [26, 27, 40, 51]  # reference 1 and three of its distorted versions
            arrays = {k: g[k][rows] for k in policy.input_keys}
            stored = g["ed"][rows]
            precision = f.attrs["precision"]
        assert precision == "fp32"  # the default on every machine: the same dataset everywhere
        _, emb = run_policy(policy, arrays, precision, threads=2)
        ed = np.linalg.norm(emb - emb[0], axis=1)
        # the build batched other rows beside these: fp32 sums in another order, last bits only
        np.testing.assert_allclose(ed[1:], stored[1:], rtol=1e-4, atol=1e-6)


def test_policy_outputs_are_stored_consistently(tiny_build):
    path, _ = tiny_build
    with h5py.File(path) as f:
        h, lo = f["high"], f["low"]
        np.testing.assert_array_equal(h["policy_correct"][()], h["policy_skill"][()] == h["skill"][()])
        mae = np.abs(lo["policy_action"][()] - lo["action"][()]).mean(1)
        np.testing.assert_allclose(lo["policy_mae"][()], mae, atol=1e-6)
        assert np.all(np.abs(lo["policy_action"][()]) <= 1)


def test_splits_are_by_reference_and_seeded(tiny_build):
    path, _ = tiny_build
    with h5py.File(path) as f:
        for task in TASKS:
            split, ref = decode(f[task]["split"][()]), f[task]["ref_id"][()]
            for r in np.unique(ref):
                assert len(set(split[ref == r])) == 1
            assert (split == "train").sum() == 6 * 26 and (split == "test").sum() == 2 * 26
    s = assign_splits(1192, 0, "high")
    assert [(s == k).sum() for k in ("train", "val", "test")] == [715, 238, 239]
    np.testing.assert_array_equal(s, assign_splits(1192, 0, "high"))
    assert not np.array_equal(s, assign_splits(1192, 1, "high"))


@pytest.mark.slow
def test_same_seed_same_digest_and_bytes(tiny_build, tmp_path):
    path, summary = tiny_build
    again = tmp_path / "again.h5"
    second = build_dataset(again, BuildConfig("synthetic", TINY, seed=0), log=lambda *_: None)
    assert second["content_digest"] == summary["content_digest"]
    assert again.read_bytes() == path.read_bytes()


def test_validate_accepts_the_build_and_info_counts(tiny_build, run_cli):
    path, summary = tiny_build
    assert validate(path)["content_digest"] == summary["content_digest"]
    code, out, err = run_cli("info", path, "--json")
    assert code == 0, err
    rep = json.loads(out)
    assert rep["tasks"]["high"]["types"] == {"none": 10, "agn": 50, "gb": 50, "mb": 50, "jpeg": 50, "md": 50}
    assert rep["tasks"]["low"]["splits"] == {"test": 52, "train": 156, "val": 52}
    assert rep["content_digest"] == summary["content_digest"]
    code, text, _ = run_cli("info", path)  # issue 53: readable text, no Python dicts
    held = rep["tasks"]["high"]["policy_metrics"]["accuracy"]
    assert code == 0 and f"held out: accuracy {held:.4g}, final loss " in text
    assert "{" not in text and "'" not in text


def _corrupt(src, dst, fn):
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        fn(f)


def test_validate_rejects_damaged_files(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    cases = {
        "changed": lambda f: f["high"]["ed"].__setitem__(5, 9.0),
        "nan": lambda f: f["low"]["z"].__setitem__(0, np.nan),
        "split": lambda f: f["high"]["split"].__setitem__(
            1, b"test" if f["high"]["split"][0] != b"test" else b"val"
        ),
        "schema": lambda f: f.attrs.__setitem__("schema_version", SCHEMA_VERSION + 1),
        "incomplete": lambda f: f.attrs.__setitem__("complete", False),
        "missing": lambda f: f["low"].__delitem__("q"),
    }
    expected = {
        "changed": "content digest",
        "nan": "NaN",
        "split": "more than one split",
        "schema": f"schema version {SCHEMA_VERSION + 1}, but this toolkit reads schema version 1",
        "incomplete": "incomplete",
        "missing": "missing dataset low/q",
    }
    for name, fn in cases.items():
        bad = tmp_path / f"{name}.h5"
        _corrupt(path, bad, fn)
        code, _, err = run_cli("validate", bad)
        assert code == 2 and expected[name] in err and len(err.strip().splitlines()) == 1, (name, err)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(path.read_bytes()[:100_000])
    code, _, err = run_cli("validate", truncated)
    assert code == 2 and "truncated.h5" in err
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    code, _, err = run_cli("validate", foreign)
    assert code == 2 and "not a MyRMB dataset or shard file" in err
    folder = tmp_path / "folder.h5"
    folder.mkdir()
    code, _, err = run_cli("validate", folder)
    assert code == 2 and err.strip().endswith(f"{folder}: a folder, not a file"), err


def test_an_interrupted_build_leaves_nothing(tmp_path, policy_cache, monkeypatch):
    calls = {"n": 0}
    real = B.label_chunk

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(B, "label_chunk", flaky)
    out = tmp_path / "x.h5"
    with pytest.raises(KeyboardInterrupt):
        build_dataset(out, BuildConfig("synthetic", TINY, seed=0), log=lambda *_: None)
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_force(tiny_build, run_cli):
    path, _ = tiny_build
    before = path.read_bytes()
    code, _, err = run_cli("build-dataset", "--preset", "tiny", "--out", path)
    assert code == 2 and "--force" in err
    assert path.read_bytes() == before


def test_bad_build_arguments(tmp_path, run_cli, monkeypatch):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    for args, msg in (
        (("--source", f"rlds:{a_file}"), f"{a_file}: a file, not a folder (rlds)"),
        (("--label-threads", "100000"), "'--label-threads': Input should be less than or equal to 256"),
        (("--executor", "dask", "--shards", "0"), "--shards must be >= 1, got 0"),  # was the default
        (("--source", f"luo-raw:{tmp_path / 'none'}"), "none: no such folder (luo-raw)"),
        (("--preset", "huge"), "'huge' is not one of 'paper', 'tiny'"),
        (("--precision", "fp8"), "'fp8' is not one of 'auto', 'fp32', 'bf16'"),
        (("--source", "nowhere"), "valid sources: synthetic"),
        (("--source", "synthetic:v9"), "unknown synthetic world 'v9'; valid worlds: v5, v6"),
        (("--policy-high", tmp_path / "missing.pt"), "no such checkpoint"),
    ):
        code, _, err = run_cli("build-dataset", "--out", tmp_path / "o.h5", *args)
        assert code == 2 and msg in err, (args, err)
    monkeypatch.setenv("MYRMB_CACHE", str(a_file))  # the policy cache is checked before any work
    code, _, err = run_cli("build-dataset", "--preset", "tiny", "--out", tmp_path / "o.h5")
    assert code == 2 and "set $MYRMB_CACHE to a writable folder" in err and err.count("\n") == 1, err
    with pytest.raises(MyRMBError, match="label_threads must be 1..256, got 100000"):  # was a segfault
        BuildConfig("synthetic", "tiny", label_threads=100_000)
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.slow
def test_given_checkpoints_are_used_and_wrong_ones_refused(tiny_build, tiny_judges, tmp_path, run_cli):
    path, summary = tiny_build
    high, low = tiny_judges["high"], tiny_judges["low"]
    out = tmp_path / "given.h5"
    code, _, err = run_cli(
        "build-dataset",
        "--preset",
        "tiny",
        "--out",
        out,
        "--policy",
        f"low={low}",
        "--policy",
        f"high={high}",
    )
    assert code == 0, err
    with h5py.File(out) as f:
        assert f.attrs["content_digest"] == summary["content_digest"]
    code, _, err = run_cli(
        "build-dataset", "--preset", "tiny", "--out", tmp_path / "w.h5", "--policy-high", low
    )  # the option before --policy TASK=PATH, an alias
    assert code == 2 and "low-level policy, but a high-level one is needed" in err
    for bad, msg in (("middle=x.pt", "unknown task 'middle'"), ("low", "expected TASK=CHECKPOINT")):
        code, _, err = run_cli(
            "build-dataset", "--preset", "tiny", "--out", tmp_path / "b.h5", "--policy", bad
        )
        assert code == 2 and msg in err
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    code, _, err = run_cli(
        "build-dataset", "--preset", "tiny", "--out", tmp_path / "j.h5", "--policy-low", junk
    )
    assert code == 2 and "not a MyRMB reference-policy checkpoint" in err
    # a well-formed high-level checkpoint holding low-level weights (another architecture's file)
    payload = torch.load(low, weights_only=True)
    payload["info_json"] = torch.load(high, weights_only=True)["info_json"]
    misfit = tmp_path / "misfit.pt"
    torch.save(payload, misfit)
    code, _, err = run_cli(
        "build-dataset", "--preset", "tiny", "--out", tmp_path / "m.h5", "--policy-high", misfit
    )
    assert code == 2 and "misfit.pt: its weights do not fit this toolkit's reference-policy model" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "m.h5").exists()
    # a record of a model this toolkit cannot build: one line, before any work
    for change, why in (
        ({"width": 0}, "width must be a whole number from 1 to 256, got 0"),
        ({"width": "16"}, "width must be a whole number from 1 to 256, got '16'"),
        ({"colour": 1}, "unexpected keyword argument 'colour'"),
    ):
        payload = torch.load(low, weights_only=True)
        info = json.loads(payload["info_json"])
        info["config"].update(change)
        payload["info_json"] = json.dumps(info)
        odd = tmp_path / "odd.pt"
        torch.save(payload, odd)
        code, _, err = run_cli(
            "build-dataset", "--preset", "tiny", "--out", tmp_path / "o.h5", "--policy-low", odd
        )
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert (
            "odd.pt: its recorded reference-policy model is not one this toolkit builds" in err and why in err
        )


def test_checkpoint_loads_without_pickle_and_records_what_it_saw(policy_cache):
    from myrmb_data.judges.reference import cache_dir

    ckpt = next(cache_dir().glob("low-*.pt"))
    payload = torch.load(ckpt, weights_only=True)
    info = json.loads(payload["info_json"])
    assert info["data"]["stream"] == "policy" and info["data"]["n_train"] == TINY.policy("low").n_train
    assert info["training"]["steps"] == TINY.policy("low").steps and "mae" in info["metrics"]
    # where it was trained; the thread count changes the weights, though not the cache key: shards
    # built on one thread (test_shards.py) label with the judge a two-thread build cached
    where = info["trained_on"]
    assert where["device"] == "cpu" and where["processes"] == 1 and where["threads"] >= 1
    assert where["precision"] == "fp32" and where["kernels"] == torch.backends.cpu.get_cpu_capability()
    # the tiny preset's judges are narrow ResNet-18s, and the checkpoint says so
    assert info["config"]["width"] == TINY.policy("low").width == 16
    assert payload["state_dict"]["encoder.nets.wrist45.conv1.weight"].shape == (16, 3, 7, 7)


def test_dataset_with_two_workers(tiny_build):
    path, _ = tiny_build
    ds = MyRMBDataset(path, "high", "val")
    assert len(ds) == 52
    loader = DataLoader(ds, batch_size=8, num_workers=2, shuffle=False)
    seen = []
    for batch in loader:
        assert batch["images/side"].shape[1:] == (128, 128, 3) and batch["images/side"].dtype == torch.uint8
        seen += batch["sample_id"]
    with h5py.File(path) as f:
        g = f["high"]
        rows = np.flatnonzero(decode(g["split"][()]) == "val")
        assert seen == list(decode(g["sample_id"][rows]))
        np.testing.assert_array_equal(ds[5]["images/wrist45"].numpy(), g["images/wrist45"][rows[5]])
        assert float(ds[5]["q"]) == pytest.approx(g["q"][rows[5]])
    with pytest.raises(MyRMBError, match="unknown split"):
        MyRMBDataset(path, "high", "dev")
    with pytest.raises(MyRMBError, match="no field"):
        MyRMBDataset(path, "low", "train", keys=("images/side",))


def test_stats_figures_and_label_checks(tiny_build, tmp_path, run_cli):
    path, _ = tiny_build
    code, out, err = run_cli("stats", path, "--out", tmp_path / "stats")
    assert code == 0, err
    for stem in ("high_accuracy", "high_ed", "low_mae", "low_ed"):  # issue 53: vectors for papers too
        for fmt in ("png", "svg", "pdf"):
            assert (tmp_path / "stats" / f"{stem}.{fmt}").stat().st_size > 0
    assert "additive Gaussian noise" in (tmp_path / "stats" / "low_ed.svg").read_text()  # type names
    for name in ("high_cells.csv", "low_cells.csv"):
        assert (tmp_path / "stats" / name).stat().st_size > 0
    import pandas as pd
    from scipy import stats as scipy_stats

    cells = pd.read_csv(tmp_path / "stats" / "low_cells.csv")
    assert len(cells) == 26 and set(cells.columns) >= {"distortion", "level", "n", "ed", "mae"}
    with h5py.File(path) as f:
        g = f["low"]
        sel = (decode(g["distortion"][()]) == "gb") & (g["level"][()] == 4)
        row = cells[(cells.distortion == "gb") & (cells.level == 4)].iloc[0]
        assert row.ed == pytest.approx(g["ed"][()][sel].mean(), rel=1e-5)
        assert row.mae == pytest.approx(g["policy_mae"][()][sel].mean(), rel=1e-5)
        ed = g["ed"][()][sel]  # the 95% interval's half-width, as scipy gives it
        lo, _ = scipy_stats.t.interval(0.95, len(ed) - 1, loc=ed.mean(), scale=scipy_stats.sem(ed))
        assert row.ed_ci95 == pytest.approx(ed.mean() - lo, rel=1e-4)
    rep = json.loads((tmp_path / "stats" / "stats.json").read_text())
    assert -1 <= rep["low"]["spearman_ed_vs_harm"] <= 1
    assert "Spearman" in out


def test_label_checks_against_scipy():
    import pandas as pd

    from myrmb_data.stats import label_checks

    rng = np.random.default_rng(0)
    rows = [{"distortion": "none", "level": 0, "ed": 0.0, "mae": 0.3}]
    for t in ("agn", "gb"):
        for lv in range(1, 6):
            rows.append({"distortion": t, "level": lv, "ed": lv + rng.random(), "mae": 0.3 + lv * 0.05})
    table = pd.DataFrame(rows)
    rep = label_checks(table, "low")
    cells = table[table.level > 0]
    assert rep["spearman_ed_vs_harm"] == pytest.approx(sps.spearmanr(cells.ed, cells.mae - 0.3).statistic)
    assert rep["ed_rises_with_level"] == {"agn": True, "gb": True}


def test_content_digest_ignores_storage_layout(tiny_build, tmp_path):
    path, summary = tiny_build
    copy = tmp_path / "recompressed.h5"
    with h5py.File(path) as src, h5py.File(copy, "w") as dst:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dst.create_dataset(name, data=obj[()], compression="gzip")

        src.visititems(visit)
    with h5py.File(copy) as f:
        assert content_digest(f) == summary["content_digest"]


def test_a_registered_distortion_builds_with_its_parameters_stored(tmp_path, policy_cache, run_cli):
    import dataclasses

    from myrmb_data import distortions as D

    def wave(img, p, rng):
        phase = float(rng.uniform(0, 2 * np.pi))
        x = (
            img.astype(np.float32)
            + p["amplitude"] * np.sin(np.arange(img.shape[1]) / 4 + phase)[None, :, None]
        )
        return D.to_uint8(x), {"amplitude": p["amplitude"], "phase": phase}

    D.register_distortion(
        "wave", wave, [{"amplitude": a} for a in (5, 10, 20, 30, 40)], "test", sampled=("phase",)
    )
    try:
        preset = dataclasses.replace(TINY, types=("agn", "wave"))
        out = tmp_path / "wave.h5"
        build_dataset(out, BuildConfig("synthetic", preset, seed=0), log=lambda *_: None)
        code, _, err = run_cli("validate", out)
        assert code == 0, err
        with h5py.File(out) as f:
            g = f["high"]
            dist = decode(g["distortion"][()])
            assert sorted(g["params"]) == ["amplitude", "noise_sigma", "phase"]
            wave_rows, agn_rows = dist == "wave", dist == "agn"
            amp = g["params/amplitude"][()]
            assert np.array_equal(amp[wave_rows], np.tile([5, 10, 20, 30, 40], wave_rows.sum() // 5))
            assert np.isnan(amp[agn_rows]).all() and np.isnan(g["params/noise_sigma"][()][wave_rows]).all()
            phase = g["params/phase"][()][wave_rows]
            assert ((phase >= 0) & (phase < 2 * np.pi)).all() and len(np.unique(phase)) > 1
            assert json.loads(f.attrs["distortion_params"]) == {
                "agn": ["noise_sigma"],
                "wave": ["amplitude", "phase"],
            }
        ds = MyRMBDataset(out, "high", "train", keys=("params/amplitude", "params/phase"))
        assert set(ds[0]) == {"params.amplitude", "params.phase"}  # the exports' naming

        def sloppy(img, p, rng):  # records a parameter it did not declare
            return img.copy(), {"amplitude": p["amplitude"], "secret": 1.0}

        D.register_distortion("wave", sloppy, [{"amplitude": 1}] * 5, replace=True)
        with pytest.raises(MyRMBError, match="recorded parameter 'secret', which it does not declare"):
            D.distort(np.zeros((1, 8, 8, 3), np.uint8), "wave", 1, 0, [("k",)])
    finally:
        D.DISTORTIONS.pop("wave", None)


def test_the_dataset_reader_agrees_with_h5py(tiny_build, tmp_path):
    """``store.DatasetFile``, the one door to a build, against h5py reading the same file itself."""
    import pickle

    import h5py

    from myrmb_data.store import DatasetFile

    path, _ = tiny_build
    with h5py.File(path, "r") as raw, DatasetFile(path, complete=True) as f:
        g = raw["low"]
        assert f.digest == raw.attrs["content_digest"] and f.tasks == ("high", "low")
        assert f.attrs["label_device"].startswith("cpu (")  # the device that computed the labels
        assert f.attrs["policies"]["low"]["trained_on"]["device"] == "cpu"  # and that trained the judge
        split = g["split"][()].astype(str)
        level = g["level"][()]
        expected = np.flatnonzero((split == "val") & (level > 0))
        assert np.array_equal(f.rows("low", "val", include_references=False), expected)
        assert np.array_equal(f.column("low", "ed", expected), g["ed"][()][expected])
        assert list(f.index("low")["sample_id"]) == list(g["sample_id"][()].astype(str))
        refs = f.reference_rows("low")
        assert all(level[row] == 0 and g["ref_id"][row] == r for r, row in refs.items())
        row = int(expected[3])
        assert np.array_equal(f.image("low", "images/wrist45", row), g["images/wrist45"][row])
        block = f.block("low", ["images/wrist225", "distortion"], 5, 9)
        assert np.array_equal(block["images/wrist225"], g["images/wrist225"][5:9])
        assert list(block["distortion"]) == list(g["distortion"][5:9].astype(str))
        assert np.array_equal(f.decision_score("low"), g["policy_mae"][()].astype(np.float64))
        with pytest.raises(MyRMBError, match="no field"):
            f.column("low", "skill")
        with pytest.raises(MyRMBError, match="unknown split"):
            f.rows("low", "dev")
    lazy = DatasetFile(path, lazy=True)
    clone = pickle.loads(pickle.dumps(lazy))  # what a DataLoader worker receives: no open handle
    assert clone._f is None and clone.count("high") == 260
    clone.close()
    unfinished = tmp_path / "unfinished.h5"
    shutil.copyfile(path, unfinished)
    with h5py.File(unfinished, "r+") as raw:
        raw.attrs["complete"] = False
    with pytest.raises(MyRMBError, match="incomplete"):
        DatasetFile(unfinished, complete=True)
    with DatasetFile(unfinished) as f, pytest.raises(MyRMBError, match="incomplete"):
        _ = f.digest
