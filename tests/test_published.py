"""Published builds (issue 50): a rebuild is checked against the published data digests and labels, without
the build itself; the shipped judges label a few references as the published labels say."""

import gzip
import shutil

import numpy as np
import pandas as pd
import pytest
from edits import edited
from installed import myrmb, ok, refused

from myrmb_data.build import BuildConfig, assign_splits, label_chunk, resolve_panel
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.progress import StageTimer
from myrmb_data.sources import get_source
from myrmb_data.store import JUDGE_PREFIX, published
from myrmb_data.tasks.presets import get_preset


def _scale_ed(factor):
    def change(f):
        ed = f["high/ed"][()]
        f["high/ed"][...] = (ed * np.float32(factor)).astype(np.float32)

    return change


@pytest.fixture()
def record(tiny_build, tmp_path):
    folder = tmp_path / "published"
    ok(myrmb("publish-labels", tiny_build[0], "--out", folder, "--description", "the tiny test build"))
    return folder, tiny_build[1]["content_digest"]


def test_published_labels_round_trip_to_the_bit(tiny_build, record):
    folder, digest = record
    rep = published.check(tiny_build[0], _load(folder, digest))
    assert all(d == 0.0 for task in rep["deviations"].values() for d in task.values()), rep
    high = pd.read_csv(folder / f"{digest[:16]}-high.csv.gz")
    assert list(high.columns) == ["sample_id", "ed", "policy_correct", "policy_skill", "q"]
    assert len(high) == tiny_build[1]["counts"]["high"]


def _load(folder, digest):
    import json

    return {**json.loads((folder / f"{digest[:16]}.json").read_text()), "_dir": str(folder)}


def test_validate_expect_checks_a_rebuild_against_the_published_labels(tiny_build, record, tmp_path):
    folder, digest = record
    env = {published.FOLDER_VARIABLE: str(folder)}
    copy = tmp_path / "rebuild.h5"
    shutil.copy(tiny_build[0], copy)
    edited(copy, _scale_ed(1 + 3e-7))  # what another summation order does to the last bits
    out = ok(myrmb("validate", copy, "--expect", digest[:16], env=env))
    assert f"matches the published build {digest[:16]}...: data identical, labels within 1e-05" in out
    edited(copy, _scale_ed(1 + 3e-4))  # another judge's labels
    refused(
        myrmb("validate", copy, "--expect", digest[:16], env=env),
        "high/ed deviates",
        "by 0.0003 of its largest value",
    )

    def flip(f):
        img = f["low/images/wrist45"][3]
        img[0, 0, 0] ^= 1
        f["low/images/wrist45"][3] = img

    shutil.copy(tiny_build[0], copy)
    edited(copy, flip)
    refused(myrmb("validate", copy, "--expect", digest[:16], env=env), "data differ, low/images/wrist45")
    # without --expect a file is only checked against itself
    ok(myrmb("validate", copy, env=env))


def test_altered_published_labels_are_refused(tiny_build, record, tmp_path, monkeypatch):
    folder, digest = record
    csv = folder / f"{digest[:16]}-low.csv.gz"
    text = gzip.decompress(csv.read_bytes()).decode().replace(",", ";", 1)
    csv.write_bytes(gzip.compress(text.encode()))
    copy = tmp_path / "rebuild.h5"
    shutil.copy(tiny_build[0], copy)
    edited(copy, _scale_ed(1 + 1e-7))
    res = myrmb("validate", copy, "--expect", digest, env={published.FOLDER_VARIABLE: str(folder)})
    refused(res, csv.name, "published labels were altered")
    (folder / "junk.json").write_text('{"format": "other"}')
    monkeypatch.setenv(published.FOLDER_VARIABLE, str(folder))
    with pytest.raises(MyRMBError, match="junk.json: not a published build record"):
        published.records()


def test_the_shipped_judges_label_the_first_references_as_published(tmp_path, monkeypatch):
    """No training: the shipped panel relabels two references of each task of the default build, and every
    judge's ED and the judge's decisions agree with the published labels within their tolerance."""
    monkeypatch.setenv("MYRMB_CACHE", str(tmp_path / "empty-cache"))
    cfg = BuildConfig("synthetic", get_preset("paper"))
    source = get_source("synthetic")
    (record,) = published.records().values()
    for task in ("high", "low"):
        panel = resolve_panel(task, cfg, source, None, StageTimer(), 1, log=pytest.fail)
        ids = np.arange(2)
        splits = assign_splits(cfg.preset.count(task), cfg.seed, task, cfg.preset.split)
        rows = label_chunk(task, ids, cfg, source, [p.policy for p in panel], splits)
        pub = pd.read_csv(f"{record['_dir']}/{record['labels'][task]['file']}").iloc[: len(rows["level"])]
        assert list(pub["sample_id"]) == list(rows["sample_id"].astype(str))
        for j in range(cfg.panel):
            col = f"{JUDGE_PREFIX}{j}"
            full = pd.read_csv(f"{record['_dir']}/{record['labels'][task]['file']}", usecols=[col])[col]
            dev = np.max(np.abs(rows[col] - pub[col].to_numpy())) / np.max(np.abs(full.to_numpy()))
            assert dev <= record["label_tolerance"], (task, j, dev)
        decided = {k: v for k, v in rows.items() if k.startswith("policy_")}
        for key, values in decided.items():
            cols = [c for c in pub.columns if c == key or c.startswith(f"{key}.")]
            want = pub[cols].to_numpy().reshape(values.shape)
            if values.dtype.kind == "f":
                assert np.max(np.abs(values - want)) <= record["label_tolerance"] * np.max(np.abs(want)), key
            else:
                assert np.array_equal(values, want.astype(values.dtype)), key
    assert not list((tmp_path / "empty-cache").glob("**/*.pt"))


def test_publish_refuses_before_it_writes_anything(tiny_build, tmp_path):
    """One existing output (without --force) refuses the record before any of its files is written."""
    digest = tiny_build[1]["content_digest"][:16]
    folder = tmp_path / "pub"
    folder.mkdir()
    (folder / f"{digest}-low.csv.gz").write_bytes(b"mine")
    res = myrmb("publish-labels", tiny_build[0], "--out", folder, "--description", "x")
    refused(res, f"{digest}-low.csv.gz: already exists")
    assert sorted(p.name for p in folder.iterdir()) == [f"{digest}-low.csv.gz"]
    assert (folder / f"{digest}-low.csv.gz").read_bytes() == b"mine"


def test_the_independent_panel_beside_the_baselines_agrees_as_the_docs_say():
    """baselines/independent-panel.csv (three judges of seeds 3-5): every sample of the published default
    build, q normalised from its own ED per task, and a per-sample agreement with the published labels of
    0.879 (high) and 0.876 (low), the figures README.md and docs/panel.md give."""
    from pathlib import Path

    from scipy.stats import spearmanr

    from myrmb_data.store import q_from_ed

    repo = Path(__file__).resolve().parents[1]
    panel = pd.read_csv(repo / "baselines" / "independent-panel.csv")
    (record,) = (repo / "myrmb_data" / "store" / "published_builds").glob("*.json")
    for task, agreement in (("high", 0.879), ("low", 0.876)):
        pub = pd.read_csv(record.with_name(f"{record.stem}-{task}.csv.gz"))
        mine = panel[panel["task"] == task].set_index("sample_id")
        assert len(mine) == len(pub) and set(mine.index) == set(pub["sample_id"])
        assert np.allclose(q_from_ed(mine["ed"].to_numpy())[0], mine["q"], atol=1e-7)
        distorted = ~pub["sample_id"].str.endswith("-none-0")
        ed2 = mine.loc[pub["sample_id"][distorted], "ed"].to_numpy()
        assert round(spearmanr(pub["ed"][distorted], ed2).statistic, 3) == agreement
