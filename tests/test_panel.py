"""A judge panel: K judges per task label a build together, as raters make a MOS; its reliability."""

import json
import shutil

import h5py
import numpy as np
import pytest
from edits import edited

from myrmb_data.build import BuildConfig, build_dataset
from myrmb_data.core.errors import MyRMBError
from myrmb_data.stats.competence import judge_report, reliability, spearman_brown
from myrmb_data.store import JUDGE_PREFIX, DatasetFile, panel_ed, q_from_ed, validate
from myrmb_data.tasks.presets import get_preset


@pytest.fixture(scope="module")
def panel_build(tmp_path_factory, policy_cache):
    """The tiny preset labelled by a panel of two judges per task (seeds 0 and 1)."""
    out = tmp_path_factory.mktemp("panel") / "panel.h5"
    cfg = BuildConfig("synthetic", get_preset("tiny"), seed=0, judges=2)
    return out, build_dataset(out, cfg, log=lambda *_: None)


def test_panel_label_is_the_average_of_each_judges_standardised_ed():
    eds = np.array([[0.0, 0.0], [1.0, 10.0], [2.0, 30.0], [3.0, 20.0]])
    distorted = np.array([False, True, True, True])
    got = panel_ed(eds, distorted)
    sd = eds[1:].std(axis=0)
    assert np.allclose(got, (eds / sd).mean(axis=1) * sd.mean()) and got[0] == 0
    rescaled = panel_ed(eds * [7.0, 1.0], distorted)  # a judge embedding at another scale weighs the same
    assert np.allclose(q_from_ed(rescaled)[0], q_from_ed(got)[0])
    assert spearman_brown(0.5) == pytest.approx(2 / 3) and spearman_brown(1.0) == 1.0


@pytest.mark.slow
def test_a_panel_build_stores_every_judge_and_labels_by_the_panel(panel_build, tiny_build):
    path, summary = panel_build
    assert validate(path)["content_digest"] == summary["content_digest"]
    with DatasetFile(path) as f, DatasetFile(tiny_build[0]) as single:
        assert f.judges == 2 and single.judges == 1
        panel = f.attrs["panel"]
        assert [j["seed"] for j in panel["high"]] == [0, 1]
        assert (
            panel["low"][0]["sha256"] == single.attrs["policies"]["low"]["sha256"]
        )  # judge 0 is the build's
        for task in ("high", "low"):
            eds = np.stack([f.column(task, f"{JUDGE_PREFIX}{j}") for j in range(2)], axis=1)
            assert np.array_equal(eds[:, 0], single.column(task, "ed"))  # judge 0's ED, bit for bit
            distorted = f.column(task, "level") > 0
            want = panel_ed(eds.astype(np.float64), distorted).astype(np.float32)
            assert np.array_equal(f.column(task, "ed"), want)
            assert np.allclose(f.column(task, "q"), q_from_ed(want)[0], atol=1e-7)
            assert np.array_equal(
                f.column(task, "policy_" + ("skill" if task == "high" else "action")),
                single.column(task, "policy_" + ("skill" if task == "high" else "action")),
            )
            assert not np.array_equal(eds[distorted, 0], eds[distorted, 1])  # two judges, two opinions
    with DatasetFile(tiny_build[0]) as single:
        assert JUDGE_PREFIX + "0" not in single.fields("high")  # a one-judge file is as it was


@pytest.mark.slow
def test_stats_report_the_panels_split_half_reliability(panel_build, tiny_build, run_cli, tmp_path):
    path, _ = panel_build
    with DatasetFile(path) as f:
        rel = reliability(f, "low")
        distorted = f.column("low", "level") > 0
        a, b = (f.column("low", f"{JUDGE_PREFIX}{j}")[distorted] for j in range(2))
    from scipy.stats import spearmanr

    assert rel["judges"] == 2 and rel["split_half_per_sample"] == pytest.approx(spearmanr(a, b).statistic)
    assert rel["spearman_brown_per_sample"] == pytest.approx(spearman_brown(rel["split_half_per_sample"]))
    assert 0 < rel["split_half_per_sample"] < rel["spearman_brown_per_sample"] < 1
    with DatasetFile(tiny_build[0]) as single:
        assert reliability(single, "low") is None
    assert "reliability" in judge_report(path)["high"]
    code, out, err = run_cli("stats", path, "--out", tmp_path / "stats")
    assert code == 0, err
    assert "panel of 2 judges: split-half Spearman per sample" in out
    saved = json.loads((tmp_path / "stats" / "judge.json").read_text())
    assert saved["low"]["reliability"]["judges"] == 2
    # the ceiling: an ideal predictor correlates with the labels at the root of their reliability
    assert rel["noise_ceiling"] == pytest.approx(np.sqrt(rel["spearman_brown_per_sample"]))
    assert f"noise ceiling: an ideal predictor reaches SRCC {rel['noise_ceiling']:.3f}" in out


def test_a_panels_label_is_checked_against_its_judges(panel_build, tmp_path):
    """Issue 51: a judge's ED permuted over the distorted rows, or NaN in it, digests recomputed, is
    refused by validate and by every reader (the export's variance over the judges)."""
    from installed import myrmb, refused

    def permute(f):
        ed = f["high/judge_ed/1"][()]
        rows = np.flatnonzero(f["high/level"][()] > 0)
        ed[rows] = ed[np.random.default_rng(0).permutation(rows)]
        f["high/judge_ed/1"][()] = ed

    def nan(f):
        ed = f["low/judge_ed/1"][()]
        ed[[3, 5, 7, 9]] = np.nan
        f["low/judge_ed/1"][()] = ed

    permuted = edited(shutil.copy(panel_build[0], tmp_path / "permuted.h5"), permute)
    with pytest.raises(MyRMBError, match="high/ed is not the panel's label from its judges' ED"):
        validate(permuted)
    broken = edited(shutil.copy(panel_build[0], tmp_path / "nan.h5"), nan)
    with pytest.raises(MyRMBError, match="low/judge_ed/1 has 4 NaN or infinite values"):
        validate(broken)
    res = myrmb("export", broken, "--format", "iqa-folder", "--out", tmp_path / "out")
    refused(res, "low/judge_ed/1 has NaN or infinite values")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_judge_agreement_takes_an_independent_panel(tiny_build, run_cli, tmp_path, train_tiny_judge):
    path, _ = tiny_build
    ckpts = [tmp_path / f"low{s}.pt" for s in (2, 3)]
    for s, ckpt in zip((2, 3), ckpts):
        train_tiny_judge("low", ckpt, s)
    args = ["--policy-low", ckpts[0], "--policy-low", ckpts[1], "--references", "4", "--json"]
    code, out, err = run_cli("judge-agreement", path, *args, "--out", tmp_path / "panel.csv")
    assert code == 0, err
    rep = json.loads(out)["low"]
    assert isinstance(rep["second_judge_sha256"], list) and len(rep["second_judge_sha256"]) == 2
    assert -1 <= rep["spearman_per_sample"] <= 1 and rep["samples"] == 4 * 25


def test_panel_sizes_and_checkpoint_counts_are_checked(tmp_path, policy_cache, run_cli, tiny_build):
    for k in (0, 17):
        with pytest.raises(MyRMBError, match="judges must be 1..16"):
            BuildConfig("synthetic", get_preset("tiny"), judges=k)
    code, _, err = run_cli(
        "build-dataset", "--preset", "tiny", "--judges", "2", "--policy-low", tiny_build[0], "--out",
        tmp_path / "x.h5",
    )  # fmt: skip
    assert code == 2 and "1 checkpoint(s) given for a panel of 2" in err
    bad = tmp_path / "hostile.h5"
    bad.write_bytes(tiny_build[0].read_bytes())
    with h5py.File(bad, "r+") as f:
        f.attrs["judges"] = 10**9  # would ask for a billion fields
    code, _, err = run_cli("validate", bad)
    assert code == 2 and "judges" in err and "1..16" in err


@pytest.mark.slow
def test_a_sharded_panel_build_merges_to_the_single_build(panel_build, tmp_path):
    """Shards keep every judge's raw ED; the merge computes the panel over all rows, as one build does."""
    from myrmb_data.build.shards import merge

    cfg = BuildConfig("synthetic", get_preset("tiny"), seed=0, judges=2)
    parts = [tmp_path / f"s{i}.h5" for i in (1, 2)]
    for i, part in enumerate(parts, 1):
        build_dataset(part, cfg, log=lambda *_: None, shard=(i, 2))
    summary = merge(parts[::-1], tmp_path / "merged.h5")
    assert summary["content_digest"] == panel_build[1]["content_digest"]


@pytest.mark.slow
def test_panel_harm_measures_the_label_against_every_judges_decisions(panel_build, tiny_build, run_cli):
    """Judge 0's figures are ``meaning``'s on the same rows; the panel's are the label against the mean
    harm of both judges' decisions, judge 1's recomputed here from its cached checkpoint."""
    import torch
    from scipy.stats import mannwhitneyu, spearmanr

    from myrmb_data.build import run_policy
    from myrmb_data.judges.reference import cache_dir, load_checkpoint
    from myrmb_data.stats.competence import meaning
    from myrmb_data.stats.panel_harm import _panel_criteria, panel_meaning
    from myrmb_data.tasks import task_spec

    path, _ = panel_build
    rep = panel_meaning(path)
    with DatasetFile(path) as f:
        for task in ("high", "low"):
            m = meaning(f, task, np.zeros(f.count(task)))
            mine = rep[task]["judge_0"]
            if task == "high":
                assert mine["auc_ed_right_to_wrong"] == pytest.approx(m["auc_ed"], nan_ok=True)
            else:
                assert mine["auc_ed_harmful"] == pytest.approx(m["auc_ed_harmful"], nan_ok=True)
                assert mine["spearman_ed_error_rise"] == pytest.approx(m["spearman_ed_error_rise"])
        spec, sha = task_spec("low"), f.attrs["panel"]["low"][1]["sha256"]
        ckpt = next(p for p in cache_dir().glob("low-*.pt") if load_checkpoint(p, "low")[2] == sha)
        policy = load_checkpoint(ckpt, "low")[0]
        rows = np.arange(f.count("low"))
        out, _ = run_policy(policy, next(f.blocks("low", policy.input_keys, rows, size=len(rows))), "fp32", 2)
        action = f.column("low", "action")
        err = np.stack(
            [
                f.decision_score("low"),
                np.abs(spec.head.decide(torch.from_numpy(out)).numpy() - action).mean(1),
            ]
        )
        ref = np.array([f.reference_rows("low")[int(r)] for r in f.index("low")["ref_id"]])
        dist, ed = f.column("low", "level") > 0, f.column("low", "ed").astype(np.float64)

        def by_hand(err):
            rise, clean = (err - err[:, ref]).mean(0), err[:, ref].mean(0)
            worse = rise[dist] > clean[dist]
            u = mannwhitneyu(ed[dist][worse], ed[dist][~worse]).statistic if worse.any() else np.nan
            return u / (worse.sum() * (~worse).sum()), spearmanr(ed[dist], rise[dist])[0], int(worse.sum())

        auc, rho, positives = by_hand(err)
        got = rep["low"]["panel"]
        assert got["spearman_ed_error_rise"] == pytest.approx(rho, abs=1e-6) and got["positives"] == positives
        assert got["auc_ed_harmful"] == pytest.approx(auc, abs=1e-6, nan_ok=True)
        # the tiny judges rarely double their error: a third judge whose error grows with the label does
        err = np.vstack([err, err[0] + 3 * ed])
        auc, rho, positives = by_hand(err)
        got = _panel_criteria(f, "low", rows, err)["panel"]
        assert positives > 10 and got["auc_ed_harmful"] == pytest.approx(auc, abs=1e-9)
        assert got["spearman_ed_error_rise"] == pytest.approx(rho, abs=1e-9) and got["positives"] == positives
    code, _, err = run_cli("panel-harm", tiny_build[0])
    assert code == 2 and "one judge per task" in err
    code, _, err = run_cli(
        "panel-harm", path, "--policy", f"low={tiny_build[0]}", "--policy", f"low={tiny_build[0]}"
    )
    assert code == 2 and "not judge 0" in err
