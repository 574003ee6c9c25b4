"""The judge's report (`myrmb stats`) and label reliability (`myrmb judge-agreement`), issue 18."""

from __future__ import annotations

import itertools
import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from myrmb_data.stats.competence import auc, judge_report, meaning
from myrmb_data.store import DatasetFile


def _brute_auc(score, positive):
    pairs = list(itertools.product(score[positive], score[~positive]))
    return np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs])


def _error_rise(mae, ref, level):
    """Per row, the rise of the action error over its reference's, and that reference's error."""
    base = {r: mae[(ref == r) & (level == 0)][0] for r in np.unique(ref)}
    clean = np.array([base[r] for r in ref])
    return mae - clean, clean


def test_auc_counts_ordered_pairs_with_ties_as_halves():
    g = np.random.default_rng(3)
    score = g.integers(0, 6, 40).astype(float)  # many ties
    positive = g.random(40) < 0.4
    assert auc(score, positive) == pytest.approx(_brute_auc(score, positive))
    assert np.isnan(auc(score, np.zeros(40, bool)))


def test_judge_report_against_the_file_read_directly(tiny_build, tmp_path):
    path = tmp_path / "tiny.h5"
    shutil.copyfile(tiny_build[0], path)
    # the tiny judge is barely moved by a distortion: let every 7th one triple its action error
    with h5py.File(path, "r+") as f:
        lo = f["low"]
        level, ref, mae = lo["level"][()], lo["ref_id"][()], lo["policy_mae"][()]
        clean = {r: m for r, m, lv in zip(ref, mae, level) if lv == 0}
        for row in np.flatnonzero(level > 0)[::7]:
            mae[row] = 3 * clean[ref[row]]
        lo["policy_mae"][...] = mae
    psnr = {"high": None, "low": None}
    with h5py.File(path, "r") as f:
        for task in ("high", "low"):
            g = f[task]
            n = len(g["level"])
            psnr[task] = np.linspace(40, 10, n)  # a stand-in score per row, known to the test
        g = f["high"]
        lv, correct, skill = g["level"][()], g["policy_correct"][()], g["skill"][()]
        lo = f["low"]
        llv, act, split = lo["level"][()], lo["action"][()], lo["split"][()].astype(str)
        mae = lo["policy_mae"][()]
    rep = judge_report(path, psnr=psnr)
    c = rep["high"]["competence"]
    assert c["accuracy"] == pytest.approx(correct[lv == 0].mean())
    for k, name in enumerate(("route", "pickup", "perturb", "go_next")):
        sel = (lv == 0) & (skill == k)
        assert c["recall"][name] == (pytest.approx(correct[sel].mean()) if sel.any() else None)
    fit = (llv == 0) & (split == "train")
    held = (llv == 0) & (split != "train")
    c = rep["low"]["competence"]
    assert c["mae"] == pytest.approx(mae[held].mean())
    median = np.median(act[fit], axis=0)
    assert c["median_action_mae"] == pytest.approx(np.abs(act[held] - median).mean())
    assert c["z_only_mae"] > 0 and c["references"] == held.sum()
    m = rep["low"]["meaning"]
    with h5py.File(path, "r") as f:
        ed, ref = f["low/ed"][()], f["low/ref_id"][()]
    rise, clean = _error_rise(mae, ref, llv)
    dist = llv > 0
    assert m["spearman_ed_error_rise"] == pytest.approx(sps.spearmanr(ed[dist], rise[dist]).statistic)
    assert m["spearman_psnr_error_rise"] == pytest.approx(
        sps.spearmanr(-psnr["low"][dist], rise[dist]).statistic
    )
    harmful = rise[dist] > clean[dist]  # the distortion at least doubled the action error
    assert m["harmful"] == harmful.sum() and 0 < harmful.sum() < dist.sum()
    assert m["auc_ed_harmful"] == pytest.approx(_brute_auc(ed[dist], harmful))
    assert m["auc_psnr_harmful"] == pytest.approx(_brute_auc(-psnr["low"][dist], harmful))
    assert set(rep["high"]["meaning"]) >= {"auc_ed", "auc_psnr", "right_to_wrong", "worst_cell"}


def _run(*args, cwd):
    return subprocess.run(["myrmb", *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_judge_agreement_relabels_and_eval_iqa_scores_against_it(
    tiny_build, tiny_judges, tmp_path, train_tiny_judge
):
    path, _ = tiny_build
    second = tmp_path / "judge2.pt"  # `myrmb train-reference-policy --task low --preset tiny --seed 1`
    train_tiny_judge("low", second, seed=1)
    out = tmp_path / "judge2.csv"
    res = _run(
        "judge-agreement",
        path,
        "--policy-low",
        second,
        "--references",
        4,
        "--out",
        out,
        "--json",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)["low"]
    assert rep["references"] == 4 and rep["samples"] == 4 * 25
    assert -1 <= rep["spearman_per_sample"] <= 1 and -1 <= rep["spearman_per_cell"] <= 1
    labels = pd.read_csv(out)
    assert list(labels.columns) == ["task", "sample_id", "ed", "q"] and len(labels) == 4 * 26
    assert labels.q.between(0, 1).all() and (labels[labels.ed == 0].q == 1).all()
    with h5py.File(path, "r") as f:  # the second judge's ED is not the build's
        ids = f["low/sample_id"][()].astype(str)
        ed = dict(zip(ids, f["low/ed"][()]))
    assert not np.allclose(labels.ed, [ed[s] for s in labels.sample_id])
    res = _run(
        "eval-iqa",
        "--dataset",
        path,
        "--method",
        "psnr",
        "--task",
        "low",
        "--split",
        "all",
        "--labels",
        out,
        "--bootstrap",
        0,
        "--json",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    result = json.loads(res.stdout)
    assert result["n"] == 4 * 25 and result["labels"] == str(out)
    # the build's own judge is refused; so is a run without a judge, and a malformed labels file
    own = tiny_judges["low"]
    for args in (("judge-agreement", path, "--policy-low", own), ("judge-agreement", path)):
        res = _run(*args, cwd=tmp_path)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and "error" in res.stderr, res.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("task,sample_id,q\nlow,low-00000-agn-1,1.7\n")
    res = _run(
        "eval-iqa", "--dataset", path, "--method", "psnr", "--task", "low", "--labels", bad, cwd=tmp_path
    )
    assert res.returncode == 2 and "within [0, 1]" in res.stderr


def test_a_second_judge_labels_as_the_build_did(tiny_build, tiny_judges, tmp_path):
    """The build's own weights, saved as another checkpoint, re-label its rows to its own ED: the second
    judge runs at the build's precision (fp32 by default) and thread count, so agreement measures the
    judges, not the arithmetic."""
    from myrmb_data.judges.reference import load_checkpoint, save_checkpoint
    from myrmb_data.stats.competence import agreement

    path, _ = tiny_build
    with h5py.File(path, "r") as f:
        assert f.attrs["precision"] == "fp32"
        ids = f["low/sample_id"][()].astype(str)
        ed = dict(zip(ids, f["low/ed"][()].astype(np.float64)))
    policy, info, _ = load_checkpoint(tiny_judges["low"], "low")
    twin = tmp_path / "twin.pt"
    save_checkpoint(twin, policy, {**info, "note": "same weights, another file"})
    out = tmp_path / "twin.csv"
    rep = agreement(path, {"low": twin}, references=4, out=out)
    assert rep["low"]["spearman_per_sample"] == pytest.approx(1.0)
    labels = pd.read_csv(out)
    # the build batched its rows otherwise, so fp32 sums in another order: the last bits only
    np.testing.assert_allclose(labels.ed, [ed[s] for s in labels.sample_id], rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_the_low_judge_meaning_script_measures_as_stats_does(tiny_build):
    # benchmarks/low_judge_meaning.py gives the card's per-level and panel figures: for the build's
    # judge, its Spearman(ED, rise) over every distorted sample and per level is ``myrmb stats``'s
    path, _ = tiny_build
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "low_judge_meaning.py"
    r = subprocess.run(
        [sys.executable, str(script), str(path), "--references", "10"],  # every low-level reference
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    whole = float(next(x for x in lines if x.startswith("| build's judge |")).split("|")[4])
    with DatasetFile(path, complete=True) as f:  # stats' own function; PSNR plays no part in this figure
        stats = meaning(f, "low", np.zeros(f.count("low")))["spearman_ed_error_rise"]
    assert whole == pytest.approx(stats, abs=2e-3)
    with h5py.File(path, "r") as f:
        lo = f["low"]
        ed, level, ref, mae = lo["ed"][()], lo["level"][()], lo["ref_id"][()], lo["policy_mae"][()]
    rise, _ = _error_rise(mae, ref, level)
    for lv in range(1, 6):
        printed = float(next(x for x in lines if x.startswith(f"  level {lv}:")).split("/")[-1])
        m = level == lv
        assert printed == pytest.approx(sps.spearmanr(ed[m], rise[m]).statistic, abs=2e-3)
