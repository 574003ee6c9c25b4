import dataclasses
import json

import numpy as np
import pandas as pd
import piq
import pytest
import torch
import torchvision
from scipy import stats
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from myrmb_data import distortions as D
from myrmb_data.core import seeding
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import file_sha256
from myrmb_data.iqa import classic, weights
from myrmb_data.iqa.criteria import CRITERIA, bootstrap, criteria, fit_logistic4, minmax
from myrmb_data.iqa.evaluate import evaluate, format_result, per_sample_scores
from myrmb_data.sources import get_source


@pytest.fixture(scope="module")
def pairs():
    refs = get_source().references("high", range(6), seed=0).arrays["images/wrist45"]
    dist = np.concatenate(
        [D.distort(refs, t, 3, 0, [("t", i, "v") for i in range(6)]).images for t in D.PAPER_TYPES]
    )
    return np.tile(refs, (5, 1, 1, 1)), dist


def _chw(a):
    return torch.from_numpy(a).permute(0, 3, 1, 2).double()


def test_psnr_matches_scikit_image(pairs):
    ref, dist = pairs
    ours = classic.psnr(ref, dist)
    sk = [peak_signal_noise_ratio(r, d, data_range=255) for r, d in zip(ref, dist)]
    np.testing.assert_allclose(ours, sk, rtol=1e-12)
    assert classic.psnr(ref[:1], ref[:1])[0] == np.inf


@pytest.mark.slow
def test_ssim_matches_piq_and_scikit_image(pairs):
    ref, dist = pairs
    ours = classic.ssim(ref, dist)
    p = piq.ssim(_chw(dist), _chw(ref), data_range=255.0, reduction="none").numpy()
    sk = [
        structural_similarity(
            r,
            d,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
            data_range=255,
            channel_axis=-1,
        )
        for r, d in zip(ref, dist)
    ]
    np.testing.assert_allclose(ours, p, atol=1e-4)
    np.testing.assert_allclose(ours, sk, atol=1e-4)
    np.testing.assert_allclose(classic.ssim(ref[0], dist[:1]), ours[:1])  # one reference, broadcast


def test_criteria_equal_scipy_on_random_data_and_ties():
    rng = np.random.default_rng(0)
    q = rng.random(200)
    pred = 0.7 * q + 0.3 * rng.random(200)
    for p, t in ((pred, q), (np.round(pred, 1), np.round(q, 1))):  # the second has many ties
        c = criteria(p, t)
        assert c["plcc"] == pytest.approx(stats.pearsonr(p, t).statistic)
        assert c["srcc"] == pytest.approx(stats.spearmanr(p, t).statistic)
        assert c["krcc"] == pytest.approx(stats.kendalltau(p, t).statistic)
        assert c["rmse"] == pytest.approx(np.sqrt(np.mean((p - t) ** 2)))


def test_logistic_fit_helps_a_monotonic_nonlinear_prediction():
    x = np.linspace(-3, 3, 100)
    q = 1 / (1 + np.exp(-2 * x))
    plain, fitted = criteria(x, q), criteria(x, q, fit="logistic4")
    assert fitted["plcc"] > plain["plcc"] and fitted["plcc"] > 0.999 and fitted["rmse"] < 0.01
    assert fitted["srcc"] == plain["srcc"]
    np.testing.assert_allclose(fit_logistic4(x, q), q, atol=1e-3)


def test_minmax_flips_lower_is_better():
    s = np.array([1.0, 3.0, 2.0])
    np.testing.assert_allclose(minmax(s, True), [0, 1, 0.5])
    np.testing.assert_allclose(minmax(s, False), [1, 0, 0.5])


def test_bootstrap_is_seeded_and_resamples_references():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(40), 25)
    q = rng.random(1000)
    pred = q + 0.3 * rng.random(1000)
    a = bootstrap(pred, q, groups, n=50, seed=3)
    assert a == bootstrap(pred, q, groups, n=50, seed=3)
    assert a != bootstrap(pred, q, groups, n=50, seed=4)
    point = criteria(pred, q)
    for k, (lo, hi) in a.items():
        assert lo <= point[k] <= hi
    # with one reference, every resample is the same set: a zero-width interval
    one = bootstrap(pred[:25], q[:25], groups[:25], n=10, seed=0)
    assert all(lo == pytest.approx(hi) for lo, hi in one.values())


def _scipy_bootstrap(pred, q, groups, n, seed):
    """The bootstrap as its definition reads: draw references, concatenate their rows, ask scipy."""
    gen = seeding.rng(seed, "bootstrap")
    uniq = np.unique(groups)
    out = {c: [] for c in CRITERIA}
    for _ in range(n):
        idx = np.concatenate(
            [np.flatnonzero(groups == uniq[g]) for g in gen.integers(0, len(uniq), len(uniq))]
        )
        p, t = pred[idx], q[idx]
        out["plcc"].append(stats.pearsonr(p, t).statistic)
        out["srcc"].append(stats.spearmanr(p, t).statistic)
        out["krcc"].append(stats.kendalltau(p, t).statistic)
        out["rmse"].append(np.sqrt(np.mean((p - t) ** 2)))
    return {c: (np.quantile(v, 0.025), np.quantile(v, 0.975)) for c, v in out.items()}


def test_the_batched_bootstrap_equals_scipy_on_each_concatenated_resample():
    rng = np.random.default_rng(5)
    groups = rng.permutation(np.repeat(np.arange(30), 7))  # references' rows interleaved, as in a split
    q = np.round(rng.random(210), 2)  # ties in both, as q and PSNR of identical images have
    pred = np.round(q + 0.4 * rng.random(210), 1)
    ours = bootstrap(pred, q, groups, n=250, seed=2)
    for c, (lo, hi) in _scipy_bootstrap(pred, q, groups, 250, 2).items():
        assert ours[c] == (pytest.approx(lo, abs=1e-12), pytest.approx(hi, abs=1e-12)), c


@pytest.fixture()
def no_hash_check(monkeypatch):
    """Let torchvision/piq load the test's random files from the hub cache (their names carry a hash)."""
    real = torch.hub.load_state_dict_from_url

    def load(url, *args, **kwargs):
        kwargs["check_hash"] = False
        return real(url, *args, **kwargs)

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", load)
    monkeypatch.setattr(torchvision.models._api, "load_state_dict_from_url", load, raising=False)


def test_missing_weights_name_the_file_and_the_fix(weight_home):
    from myrmb_data.iqa.deep import LPIPSScorer

    with pytest.raises(
        MyRMBError, match=r"missing weight file alexnet-owt-7be5be79\.pth.*myrmb weights import"
    ):
        LPIPSScorer("alex")


@pytest.mark.slow
def test_lpips_equals_the_lpips_package_with_the_same_weights(weight_home, no_hash_check, pairs):
    import lpips

    from myrmb_data.iqa.deep import LPIPSScorer

    torch.manual_seed(0)
    for net, key, ctor in (
        ("alex", "alexnet", torchvision.models.alexnet),
        ("squeeze", "squeezenet1_1", torchvision.models.squeezenet1_1),
    ):
        weight_home(key, ctor(weights=None).state_dict())
        ours = LPIPSScorer(net).score_group(pairs[0][0], pairs[1][:6])
        package = lpips.LPIPS(net=net, verbose=False).eval()  # loads its backbone from the hub cache
        t = lambda a: _chw(a).float() / 255  # noqa: E731
        with torch.no_grad():
            ref = [package(t(pairs[1][i : i + 1]), t(pairs[0][:1]), normalize=True).item() for i in range(6)]
        np.testing.assert_allclose(ours, ref, atol=1e-5)
        assert np.all(ours > 0)


@pytest.mark.slow
def test_dists_equals_piq_with_the_same_weights(weight_home, no_hash_check, pairs):
    from myrmb_data.iqa.deep import DISTSScorer

    torch.manual_seed(0)
    weight_home("vgg16", torchvision.models.vgg16(weights=None).state_dict())
    a, b = torch.rand(1, 1475, 1, 1), torch.rand(1, 1475, 1, 1)
    s = a.sum() + b.sum()
    weight_home("dists", {"alpha": a / s, "beta": b / s})  # like the released weights, they sum to 1
    ours = DISTSScorer().score_group(pairs[0][0], pairs[1][:4])
    package = piq.DISTS(reduction="none")
    with torch.no_grad():
        same_ref = np.repeat(pairs[0][:1], 4, axis=0)
        ref = package(_chw(pairs[1][:4]).float() / 255, _chw(same_ref).float() / 255).numpy()
    np.testing.assert_allclose(ours, ref, atol=1e-5)


@pytest.mark.slow
def test_clipiqa_plus_loads_the_released_layout_and_wires_prompts(weight_home):
    import open_clip

    from myrmb_data.iqa.deep import CLIPIQA_N_CTX, CLIPIQAPlus

    torch.manual_seed(0)
    clip = open_clip.create_model("RN50")
    weight_home("clip_rn50", clip.state_dict())
    x_token = open_clip.tokenize(["X"])[0, 1]
    ctx = clip.token_embedding(torch.full((2, CLIPIQA_N_CTX), int(x_token))).detach()
    weight_home("clipiqa_plus_prompts", ctx)  # pyiqa's file holds the context tensor itself
    model = CLIPIQAPlus().eval()
    with torch.no_grad():
        # the learned prompt with "X" embeddings equals open_clip's text encoder on the rearranged tokens
        t = model.tokens
        half = CLIPIQA_N_CTX // 2
        rearranged = torch.cat(
            [
                t[:, :1],
                t[:, 1 : 1 + half],
                t[:, 1 + CLIPIQA_N_CTX : 4 + CLIPIQA_N_CTX],
                t[:, 1 + half : 1 + CLIPIQA_N_CTX],
                t[:, 4 + CLIPIQA_N_CTX :],
            ],
            dim=1,
        )
        np.testing.assert_allclose(model.text_features(), model.clip.encode_text(rearranged), atol=1e-4)
        # without its positional embedding, the image tower is open_clip's own
        model.clip.visual.attnpool.positional_embedding.zero_()
        img = torch.rand(2, 3, 224, 224)
        np.testing.assert_allclose(model.image_features(img), model.clip.visual(img), atol=1e-4)
        score = model(torch.rand(3, 3, 128, 128))
    assert score.shape == (3,) and torch.all((score > 0) & (score < 1))


@pytest.mark.slow
def test_weights_import_and_status(weight_home, tmp_path, run_cli, monkeypatch):
    src = tmp_path / "downloads"
    src.mkdir()
    f = src / "alexnet-owt-7be5be79.pth"
    torch.save(torchvision.models.alexnet(weights=None).state_dict(), f)
    code, _, err = run_cli("weights", "import", f)
    assert code == 2 and "SHA-256 does not match" in err  # a random file is not the published one
    w = weights.WEIGHTS["alexnet"]
    monkeypatch.setitem(weights.WEIGHTS, "alexnet", dataclasses.replace(w, sha256=file_sha256(f)[:8]))
    code, out, err = run_cli("weights", "import", f)
    assert code == 0, err
    installed = weights.cache_dirs()["torch_hub"] / w.filename
    assert installed.read_bytes() == f.read_bytes()
    code, out, _ = run_cli("weights", "status")
    assert "lpips" in out and f"{w.filename}" in out and "ok" in out
    junk = src / "junk.bin"
    junk.write_bytes(b"x")
    code, _, err = run_cli("weights", "import", junk)
    assert code == 2 and "not a known weight file" in err


def test_eval_on_a_build_and_predictions_give_the_same_numbers(tiny_build, tmp_path, run_cli):
    path, summary = tiny_build
    res = evaluate(path, "low", method="ssim", split="test", n_boot=20)
    assert res["n"] == 50 and res["dataset_digest"] == summary["content_digest"]
    assert set(res["per_type"]) == {"agn", "gb", "mb", "jpeg", "md"}
    assert res["intervals"]["srcc"][0] <= res["criteria"]["srcc"] <= res["intervals"]["srcc"][1]
    # the tiny build's test split holds 2 references: the line says what its intervals are worth
    assert res["references"] == 2 and "2 references: the intervals say little" in format_result(res)
    assert "references" not in format_result({**res, "references": 40})
    assert "references" not in format_result({k: v for k, v in res.items() if k != "intervals"})
    preds = per_sample_scores(path, "low", "ssim", "test")
    csv = tmp_path / "preds.csv"
    preds.to_csv(csv, index=False, float_format="%.17g")
    again = evaluate(path, "low", predictions=csv, split="test", n_boot=20)
    assert again["criteria"] == pytest.approx(res["criteria"], abs=1e-12)
    out = tmp_path / "r.json"
    code, _, err = run_cli(
        "eval-iqa", "--method", "psnr", "--dataset", path, "--bootstrap", "0", "--out", out
    )
    assert code == 0, err
    both = json.loads(out.read_text())
    assert [r["task"] for r in both] == ["high", "low"] and all("intervals" not in r for r in both)
    md = tmp_path / "table.md"
    code, stdout, err = run_cli("report", out, "--out", md)
    assert code == 0 and "| high | psnr |" in md.read_text() and md.with_suffix(".csv").exists()


def test_references_included_handle_infinite_psnr(tiny_build):
    path, _ = tiny_build
    res = evaluate(path, "high", method="psnr", split="test", include_references=True, n_boot=0)
    assert res["n"] == 52 and np.isfinite(res["criteria"]["plcc"])


def test_bad_predictions_are_refused_with_counts(tiny_build, tmp_path):
    path, _ = tiny_build
    good = per_sample_scores(path, "high", "psnr", "test")
    cases = {
        "missing": (good.iloc[3:], "3 sample ids missing"),
        "duplicate": (pd.concat([good, good.iloc[:2]]), "2 duplicated sample ids"),
        "unknown": (
            pd.concat([good, pd.DataFrame({"sample_id": ["high-99999-agn-1"], "score": [1.0]})]),
            "1 unknown sample ids",
        ),
        "nan": (good.assign(score=[np.nan] + list(good.score[1:])), "1 non-numeric or non-finite"),
        "inf": (good.assign(score=[np.inf, -np.inf] + list(good.score[2:])), "2 non-numeric or non-finite"),
        "text": (good.assign(score=["abc"] + list(good.score[1:].astype(str))), "1 non-numeric"),
    }
    for name, (df, msg) in cases.items():
        p = tmp_path / f"{name}.csv"
        df.to_csv(p, index=False)
        with pytest.raises(MyRMBError, match=msg):
            evaluate(path, "high", predictions=p, n_boot=0)
    wrong = tmp_path / "cols.csv"
    wrong.write_text("id,value\nx,1\n")
    with pytest.raises(MyRMBError, match="columns must be exactly sample_id,score"):
        evaluate(path, "high", predictions=wrong, n_boot=0)


def test_one_predictions_file_of_every_sample_scores_each_task(tiny_build, tmp_path, run_cli):
    """eval-iqa takes a file of every sample (both tasks, every split, references too) and scores the
    rows asked for; the leaderboard's call still wants exactly the scored rows."""
    from myrmb_data.store import DatasetFile

    path, _ = tiny_build
    scored = pd.concat([per_sample_scores(path, t, "psnr", "test") for t in ("high", "low")])
    with DatasetFile(path) as f:
        every = [i for t in f.tasks for i in f.index(t)["sample_id"]]
    rest = pd.DataFrame({"sample_id": [i for i in every if i not in set(scored.sample_id)]})
    rest["score"] = np.random.default_rng(0).random(len(rest))
    whole = tmp_path / "every.csv"
    pd.concat([rest, scored]).to_csv(whole, index=False, float_format="%.17g")
    code, out, err = run_cli(
        "eval-iqa", "--predictions", whole, "--dataset", path, "--bootstrap", "0", "--json"
    )
    assert code == 0, err
    got = {r["task"]: r["criteria"] for r in json.loads(out)}
    for t in ("high", "low"):
        assert got[t] == pytest.approx(evaluate(path, t, method="psnr", n_boot=0)["criteria"], abs=1e-12)
    with pytest.raises(MyRMBError, match="unknown sample ids for this task and split"):
        evaluate(path, "high", predictions=whole, n_boot=0)  # as `submit` scores it

    stray = tmp_path / "stray.csv"
    pd.concat([scored, pd.DataFrame({"sample_id": ["high-99999-agn-1"], "score": [0.5]})]).to_csv(
        stray, index=False
    )
    code, _, err = run_cli("eval-iqa", "--predictions", stray, "--dataset", path, "--bootstrap", "0")
    assert code == 2 and "1 unknown sample ids in this dataset (first: high-99999-agn-1)" in err
    high_only = tmp_path / "high.csv"
    scored[scored.sample_id.str.startswith("high")].to_csv(high_only, index=False)
    code, out, err = run_cli(  # --task both (the default): the file's one task, nothing else computed
        "eval-iqa", "--predictions", high_only, "--dataset", path, "--bootstrap", "0", "--json"
    )
    assert code == 0 and json.loads(out)["task"] == "high", err
    code, _, err = run_cli(
        "eval-iqa", "--predictions", high_only, "--dataset", path, "--bootstrap", "0", "--task", "low"
    )
    assert code == 2 and "no scores for any of the 50 samples" in err and "--task" in err


def test_bad_eval_arguments(tiny_build, run_cli):
    path, _ = tiny_build
    code, _, err = run_cli("eval-iqa", "--method", "brisque", "--dataset", path)
    assert code == 2 and "valid methods: psnr, ssim, lpips, dists, clipiqa+" in err
    code, _, err = run_cli("eval-iqa", "--method", "ssim", "--dataset", path, "--fit", "cubic")
    assert code == 2 and "'cubic' is not one of 'none', 'logistic4'" in err  # the choices from FITS
    import myrmb_data as mr

    with pytest.raises(mr.MyRMBError, match="valid: none, logistic4"):
        mr.evaluate(path, "high", method="ssim", fit="cubic")
    code, _, err = run_cli("eval-iqa", "--method", "ssim", "--dataset", path, "--split", "dev")
    assert code == 2 and "'dev' is not one of 'train', 'val', 'test', 'all'" in err


def test_each_builtin_method_is_one_declaration_of_all_its_facts():
    """A built-in's citation, direction and weight files (with checksums) are in its one ``Method``
    declaration: the weight files a method asks for are its own, every known file is some method's, and
    the direction is a named field (a bare positional one is refused)."""
    import dataclasses

    from myrmb_data.iqa.base import Method, MethodOptions
    from myrmb_data.iqa.builtins import BUILTINS, LPIPS_NETS
    from myrmb_data.iqa.weights import WEIGHTS

    declared = {w.key: w for m in BUILTINS for w in m.weight_files}
    assert declared == WEIGHTS
    for m in BUILTINS:
        assert m.cite is not None and m.cite.title
        own = {w.key for w in m.weight_files}
        nets = LPIPS_NETS if m.name == "lpips" else {"alex": None}
        for net in nets:
            assert set(m.weights(MethodOptions(net=net))) <= own, m.name
    assert all(w.sha256 is None or len(w.sha256) in (8, 64) for w in WEIGHTS.values())
    with pytest.raises(TypeError):
        Method("x", "fr", True, lambda o: None)
    assert "higher_is_better" in {f.name for f in dataclasses.fields(Method) if f.kw_only}
