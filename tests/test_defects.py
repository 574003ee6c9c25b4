"""What a careful user tripped on (issue 41, items 1-7), each through the command they ran."""

import json
import os
import subprocess

import cv2
import numpy as np
import pandas as pd
import pytest
from installed import myrmb, ok, refused
from scipy import stats

from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.criteria import minmax, normalise
from myrmb_data.iqa.evaluate import evaluate, per_sample_scores
from myrmb_data.iqa.registry import get_method
from myrmb_data.sources.preview import history_text
from myrmb_data.store import DatasetFile


@pytest.mark.slow
def test_the_decision_experiment_with_one_seed_writes_its_tables(tiny_build, iqa_ckpts, tmp_path):
    path, ckpt = tiny_build[0], iqa_ckpts["low"]
    out = tmp_path / "exp"
    args = ["experiment", "decision", "--dataset", path, "--iqa", ckpt, "--preset", "tiny", "--seeds", "1"]
    ok(myrmb(*args, "--out", out))
    meta = json.loads((out / "experiment.json").read_text())
    assert meta["summary"]["low"]["baseline"]["std"] is None  # one seed: no spread, not NaN
    assert np.isfinite(meta["summary"]["low"]["baseline"]["mean"])
    table = pd.read_csv(out / "decision_table.csv", dtype=str)
    assert float(table.loc[1, "low mae"]) == pytest.approx(
        meta["summary"]["low"]["baseline"]["mean"], abs=5e-5
    )
    assert "one seed, so no spread" in (out / "decision_table.md").read_text()
    assert not (out / ".decision.progress.json").exists()


# --- RMSE as the paper defines it --------------------------------------------------------------------


def test_rmse_normalises_only_the_methods_the_paper_normalises(tiny_build, tmp_path):
    path = tiny_build[0]
    with DatasetFile(path) as f:
        rows = f.rows("high", "test", include_references=False)
        q = f.column("high", "q", rows).astype(np.float64)
    for name in ("psnr", "ssim"):
        raw = per_sample_scores(path, "high", name)["score"].to_numpy()
        res = evaluate(path, "high", method=name, n_boot=0)
        unit = get_method(name).unit_scale
        assert unit == (name == "ssim")  # PSNR is in dB: min-max, as the paper's q_psnr
        pred = raw if unit else (raw - raw.min()) / (raw.max() - raw.min())
        assert res["criteria"]["rmse"] == pytest.approx(np.sqrt(np.mean((pred - q) ** 2)), abs=1e-12)
        assert res["normalisation"] == {"mode": "paper", "applied": "none" if unit else "minmax"}
        assert res["criteria"]["srcc"] == pytest.approx(stats.spearmanr(raw, q).statistic, abs=1e-12)
        every = evaluate(path, "high", method=name, n_boot=0, normalisation="minmax")
        assert every["normalisation"]["applied"] == "minmax"
        assert every["criteria"]["srcc"] == res["criteria"]["srcc"]  # only RMSE depends on it
    # a predictions file of q-hat in [0, 1] (predict-iqa's) is used as it is; one in other units is not
    qhat = pd.DataFrame({"sample_id": per_sample_scores(path, "high", "psnr")["sample_id"]})
    qhat["score"] = np.clip(q + 0.05, 0, 1)
    qhat.to_csv(tmp_path / "qhat.csv", index=False)
    res = evaluate(path, "high", predictions=tmp_path / "qhat.csv", n_boot=0)
    assert res["criteria"]["rmse"] == pytest.approx(np.sqrt(np.mean((qhat["score"] - q) ** 2)), abs=1e-12)
    qhat.assign(score=qhat["score"] * 100).to_csv(tmp_path / "pct.csv", index=False)
    res = evaluate(path, "high", predictions=tmp_path / "pct.csv", n_boot=0)
    assert res["normalisation"]["applied"] == "minmax"
    lower, applied = normalise(np.array([3.0, 1.0, 2.0]), False, True)  # lower is better: never as is
    assert applied == "minmax" and np.allclose(lower, minmax(np.array([3.0, 1.0, 2.0]), False))


@pytest.mark.slow
def test_eval_iqa_records_and_takes_the_normalisation(tiny_build, tmp_path):
    path = tiny_build[0]
    out = tmp_path / "r.json"
    ok(myrmb("eval-iqa", "--method", "ssim", "--dataset", path, "--task", "low", "--bootstrap", "0",
             "--normalise", "minmax", "--out", out))  # fmt: skip
    assert json.loads(out.read_text())["normalisation"] == {"mode": "minmax", "applied": "minmax"}
    refused(myrmb("eval-iqa", "--method", "ssim", "--dataset", path, "--normalise", "zscore"), "zscore")


# --- pyiqa ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_pyiqa_metric_too_big_for_the_views_is_one_line(tiny_build):
    pytest.importorskip("pyiqa")
    res = myrmb("eval-iqa", "--method", "pyiqa:ms_ssim", "--dataset", tiny_build[0], "--task", "low")
    refused(res, "pyiqa metric 'ms_ssim' cannot score 128x128 views")


@pytest.mark.slow
def test_methods_tell_which_pyiqa_metrics_need_weights_and_name_the_missing_file(tiny_build, tmp_path):
    pytest.importorskip("pyiqa")
    lines = ok(myrmb("methods")).splitlines()
    line = {ln.split()[0]: ln for ln in lines}
    assert ", ready  (" in line["pyiqa:gmsd"]
    assert "cannot run at this resolution: views of at least 161 px a side" in line["pyiqa:ms_ssim"]
    assert "needs weights: the files pyiqa fetches on first use" in line["pyiqa:lpips"]
    assert "needs a checkpoint: a model from `myrmb train-iqa`" in line["learned"]
    assert "needs weights: alexnet-owt-7be5be79.pth in " in line["lpips"]
    assert (
        lines[-1] == f"{len(lines) - 1} methods: " + lines[-1].split(": ", 1)[1] and " ready, " in lines[-1]
    )
    env = {"TORCH_HOME": str(tmp_path / "torch")}
    res = myrmb("eval-iqa", "--method", "pyiqa:lpips", "--dataset", tiny_build[0], env=env)
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    refused(res, "pyiqa metric 'lpips' needs alexnet-owt-7be5be79.pth in", str(hub))
    assert "Downloading" not in res.stdout + res.stderr  # pyiqa's own line never reaches the user


@pytest.mark.slow
def test_methods_ready_lists_only_what_scores_the_tiny_build(tiny_build):
    """Issue 53: every method `methods --ready` lists scores the tiny build (its 128 px views); each
    weight-free pyiqa metric it leaves out for size fails at 128 px and scores at its stated side."""
    pytest.importorskip("pyiqa")
    import dataclasses

    from myrmb_data.iqa.evaluate import method_scores, select_rows
    from myrmb_data.iqa.external import MIN_SIDE, WEIGHT_FREE, PyiqaScorer
    from myrmb_data.iqa.registry import MethodOptions
    from myrmb_data.store import DatasetFile

    rows = json.loads(ok(myrmb("methods", "--ready", "--json")))
    names = [m["name"] for m in rows]
    assert all(m["state"] == "ready" for m in rows) and "psnr" in names and "learned" not in names
    assert {f"pyiqa:{n}" for n in WEIGHT_FREE if MIN_SIDE.get(n, 0) <= 128} <= set(names)
    with DatasetFile(tiny_build[0]) as f:
        test = select_rows(f, "high", "test", False)
        few = np.flatnonzero(test.ref_id == test.ref_id[0])[:2]  # two samples of one reference: fast
        test = dataclasses.replace(
            test,
            **{
                k: getattr(test, k)[few] for k in ("index", "sample_id", "ref_id", "distortion", "level", "q")
            },
        )
        for name in names:
            scores = method_scores(f, "high", test, name, MethodOptions())
            assert len(scores) == 2 and np.isfinite(scores).all(), name
    rng = np.random.default_rng(0)
    for metric, side in MIN_SIDE.items():
        scorer = PyiqaScorer(metric)
        for n, fits in ((128, False), (side - 1, False), (side, True)):
            x = rng.integers(0, 256, (2, n, n, 3), dtype=np.uint8)
            if fits:
                assert np.isfinite(scorer.score_group(x[0], x[1:])).all()
            else:
                with pytest.raises(MyRMBError, match="cannot score"):
                    scorer.score_group(x[0], x[1:])


def test_the_weight_free_table_is_what_pyiqa_creates_without_a_download():
    pytest.importorskip("pyiqa")
    import pyiqa

    from myrmb_data.iqa.external import WEIGHT_FREE, DownloadRefused, no_downloads

    for name in sorted(WEIGHT_FREE):
        with no_downloads():
            pyiqa.create_metric(name, device="cpu")  # would raise DownloadRefused
    with no_downloads(), pytest.raises(DownloadRefused) as caught:
        pyiqa.create_metric("lpips", device="cpu")
    assert caught.value.path.name == "alexnet-owt-7be5be79.pth"


# --- small ones ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_info_counts_levels_and_stats_prints_no_nan(tiny_build, tmp_path):
    path = tiny_build[0]
    out = ok(myrmb("info", path))
    assert "  levels: 0 10, 1 50, 2 50, 3 50, 4 50, 5 50 (0: references)" in out
    out = ok(myrmb("stats", path, "--out", tmp_path / "st"))
    assert "nan" not in out.lower()
    with DatasetFile(path) as f:  # the tiny judges are no better than chance: figures without a value
        flips = int(f.column("high", "policy_correct").sum()) if "high" in f.tasks else 0
    assert "undefined (" in out or flips  # each says why it has no value


def test_preview_captions_name_the_skill_history():
    assert history_text(np.array([0, 0, 0, 0, 1, 2])) == "route > pickup"
    assert history_text(np.array([0] * 6)) == "no skill yet"
    assert (
        history_text(np.array([3, 4, 1, 2, 3, 4])) == "perturb > go_next > route > pickup > perturb > go_next"
    )


def test_show_distortions_opens_each_row_with_the_clean_image(tmp_path):
    out = tmp_path / "d.png"
    ok(myrmb("show-distortions", "--out", out))
    sheet = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    tile = 256  # a 128-px view at scale 2
    assert sheet.shape[1] == 6 * tile  # clean, then levels 1..5
    first = sheet[:tile, :tile]
    # the second row starts below the first's captions (20 px lines, one to three)
    starts = [y for y in range(tile + 20, tile + 61, 20) if np.array_equal(sheet[y : y + tile, :tile], first)]
    assert len(starts) == 1  # the same clean tile opens every type's row


def test_the_board_page_sorts_rmse_best_first():
    from myrmb_data import leaderboard as lb
    from myrmb_data.leaderboard.pages import _HTML as page

    assert 'th.dataset.better === "low"' in page
    rec = {
        "meta": {"method": "m", "reference": "full", "training_data": "none", "authors": ["a"], "paper": "",
                 "code": "", "task": "high", "architecture": "x", "dataset_digest": "0" * 64},
        "result": {"criteria": {"srcc": 0.5, "plcc": 0.5, "krcc": 0.4, "rmse": 0.2}, "n": 3},
    }  # fmt: skip
    html = lb.render_html([rec])
    assert "<th data-better=low>RMSE</th>" in html and "<th data-better=low>SRCC" not in html


@pytest.mark.slow
def test_a_subprocess_sees_the_pinned_kernels():
    code = "import myrmb_data, torch; print(torch.backends.cpu.get_cpu_capability())"
    import sys

    from myrmb_data.core import kernels

    env = {k: v for k, v in os.environ.items() if k not in kernels.PINNED and k != kernels.MODE_VARIABLE}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    if "avx2" in kernels.cpu_flags():
        assert res.stdout.strip() == "AVX2"
