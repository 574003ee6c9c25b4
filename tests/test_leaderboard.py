"""The leaderboard: validation, scoring equal to eval-iqa, check, rendering, the page in Chromium."""

import contextlib
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from myrmb_data import leaderboard as lb
from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.evaluate import per_sample_scores, read_predictions, select_rows
from myrmb_data.store import KIND_DATASET, DatasetFile, decode, open_file


@pytest.fixture(scope="module")
def subs(tiny_build, tmp_path_factory):
    """A predictions CSV (PSNR scores of the high-level test split) and its valid metadata."""
    path, summary = tiny_build
    d = tmp_path_factory.mktemp("subs")
    df = per_sample_scores(path, "high", "psnr")
    df.to_csv(d / "psnr.csv", index=False)
    meta = {
        "method": "PSNR (test)",
        "authors": ["A. Tester"],
        "paper": "https://example.org/psnr",
        "code": "",
        "task": "high",
        "reference": "full",
        "higher_is_better": True,
        "dataset_digest": summary["content_digest"],
        "training_data": "none",
        "architecture": "hand-crafted (pixel MSE)",
    }
    return path, d, df, meta


def _write(folder: Path, meta: dict, df: pd.DataFrame | None = None, text: str | None = None):
    m, p = folder / "meta.json", folder / "preds.csv"
    m.write_text(json.dumps(meta))
    if text is not None:
        p.write_text(text)
    else:
        df.to_csv(p, index=False)
    return p, m


@pytest.mark.slow
def test_valid_submission_scores_exactly_like_eval_iqa(subs, tmp_path, run_cli):
    path, d, df, meta = subs
    preds, m = _write(tmp_path, meta, df)
    board = tmp_path / "board"
    code, out, err = run_cli("submit", preds, "--meta", m, "--dataset", path, "--board", board)
    assert code == 0, err
    rec = json.loads((board / "submissions" / "psnr-test-high.json").read_text())
    code, out, err = run_cli(
        "eval-iqa", "--predictions", preds, "--dataset", path, "--task", "high", "--json"
    )
    direct = json.loads(out)
    for k in ("criteria", "intervals", "per_type", "n"):
        assert rec["result"][k] == json.loads(json.dumps(direct[k]))
    assert (board / "submissions" / "psnr-test-high.csv").read_bytes() == preds.read_bytes()
    md = (board / "README.md").read_text()
    assert "| 1 | PSNR (test) | FR |" in md and "No submissions yet." in md  # low task is empty
    assert f"{rec['result']['criteria']['srcc']:.4f}" in md
    # a second submission under the same name is refused unless replaced
    code, _, err = run_cli("submit", preds, "--meta", m, "--dataset", path, "--board", board)
    assert code == 2 and "pass --replace" in err
    # the board cannot drift from its data
    code, out, err = run_cli("leaderboard", "check", "--dataset", path, "--board", board)
    assert code == 0 and "all 1 submissions rescore identically" in out
    stored = board / "submissions" / "psnr-test-high.json"
    rec["result"]["criteria"]["srcc"] += 1e-9
    stored.write_text(json.dumps(rec))
    code, _, err = run_cli("leaderboard", "check", "--dataset", path, "--board", board)
    assert code == 2 and "psnr-test-high.json: stored criteria differs" in err
    (board / "submissions" / "psnr-test-high.csv").write_text("sample_id,score\n")
    code, _, err = run_cli("leaderboard", "check", "--dataset", path, "--board", board)
    assert code == 2 and "missing or changed" in err


def _cases(df: pd.DataFrame, meta: dict, low_ids, val_ids, test_refs):
    s = df.copy()
    nan = s.copy()
    nan.loc[3, "score"] = np.nan
    inf = s.copy()
    inf["score"] = inf["score"].astype(object)
    inf.loc[4, "score"] = "inf"
    word = s.copy()
    word["score"] = word["score"].astype(object)
    word.loc[1, "score"] = "high"
    extra = pd.concat([s, pd.DataFrame({"sample_id": ["high-99999-agn-1"], "score": [1.0]})])
    low = s.copy()
    low.loc[: len(low_ids) - 1, "sample_id"] = low_ids
    val = s.copy()
    val.loc[0, "sample_id"] = val_ids[0]
    return {
        "missing ids": (s.iloc[5:], meta, "5 sample ids missing (first: high-"),
        "no scores": (s.iloc[:0], meta, f"no scores for any of the {len(s)} samples of this task and split"),
        "duplicates": (pd.concat([s, s.iloc[:2]]), meta, "2 duplicated sample ids"),
        "unknown ids": (
            extra,
            meta,
            "1 unknown sample ids for this task and split (first: high-99999-agn-1)",
        ),
        "nan": (nan, meta, "1 non-numeric or non-finite scores"),
        "infinite": (inf, meta, "1 non-numeric or non-finite scores"),
        "non-numeric": (word, meta, "1 non-numeric or non-finite scores"),
        "wrong task": (low, meta, "are of the low-level task, but the metadata says task 'high'"),
        "wrong split": (val, meta, "of split 'val'; submissions are scored on the 'test' split"),
        "references": (
            pd.concat([s, pd.DataFrame({"sample_id": test_refs, "score": 1.0})]),
            meta,
            f"{len(test_refs)} sample ids are references (level 0), which are not scored",
        ),
        "wrong digest": (s, {**meta, "dataset_digest": "0" * 64}, "does not match"),
        "missing field": (s, {k: v for k, v in meta.items() if k != "authors"}, "field 'authors': missing"),
        "task in meta": (s, {**meta, "task": "middle"}, "field 'task'"),
        "unknown field": (s, {**meta, "run": "rm -rf /"}, "field 'run'"),
        "slash": (s, {**meta, "method": "a/b"}, "must not contain path separators"),
        "backslash": (s, {**meta, "method": "a\\b"}, "must not contain path separators"),
        "dotdot": (s, {**meta, "method": ".."}, "must not contain path separators"),
        "control": (s, {**meta, "method": "a\x07b"}, "invisible or bidi control characters (U+0007)"),
        "bad url": (s, {**meta, "code": "javascript:alert(1)"}, "must be an http(s) URL"),
        "markdown injection": (
            s,
            {**meta, "paper": "https://a.org)[x](javascript:alert(1))"},
            "must be an http(s) URL without",
        ),
        "constant": (s.assign(score=0.5), meta, "all 50 scores are equal (0.5): a constant predictor"),
        "huge span": (
            s.assign(score=np.where(np.arange(len(s)) % 2, 1e308, -1e308)),
            meta,
            "the scores span more than a float can hold",
        ),
    }


def test_bad_submissions_are_refused_and_write_nothing(subs, tmp_path, run_cli, monkeypatch):
    path, d, df, meta = subs
    with open_file(path, KIND_DATASET) as f:
        low_ids = decode(f["low/sample_id"][()])[:3]
        high = f["high"]
        val_ids = decode(high["sample_id"][()])[
            (decode(high["split"][()]) == "val") & (high["level"][()] > 0)
        ]
        test_refs = decode(high["sample_id"][()])[
            (decode(high["split"][()]) == "test") & (high["level"][()] == 0)
        ]
    board = tmp_path / "board"
    for name, (frame, m, message) in _cases(df, meta, low_ids, val_ids, test_refs).items():
        folder = tmp_path / name.replace(" ", "_")
        folder.mkdir()
        preds, mp = _write(folder, m, frame)
        code, _, err = run_cli("submit", preds, "--meta", mp, "--dataset", path, "--board", board)
        assert code == 2 and message in err, (name, err)
        assert err.count("\n") == 1, (name, err)  # one line
        assert "--task" not in err, (name, err)  # submit takes the task from the metadata
        assert not board.exists(), name
    preds, mp = _write(tmp_path, meta, df)
    monkeypatch.setattr(lb.board, "MAX_PREDICTIONS_BYTES", 100)
    code, _, err = run_cli("submit", preds, "--meta", mp, "--dataset", path, "--board", board)
    assert code == 2 and "larger than" in err and not board.exists()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=300))
def test_meta_parser_accepts_or_refuses_arbitrary_bytes(data):
    with contextlib.suppress(MyRMBError):
        assert isinstance(lb.parse_meta_text(data), lb.SubmissionMeta)


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=3),
    max_leaves=8,
)
_KEYS = ("method", "authors", "paper", "code", "task", "reference", "higher_is_better", "dataset_digest")


@settings(max_examples=300, deadline=None)
@given(
    st.fixed_dictionaries(
        {},
        optional={
            "method": st.text(max_size=70) | _json,
            "authors": st.lists(st.text(max_size=10), max_size=3) | _json,
            "paper": st.sampled_from(["", "https://a.b/c", "ftp://x"]) | _json,
            "code": st.text(max_size=10),
            "task": st.sampled_from(["high", "low", "mid"]) | _json,
            "reference": st.sampled_from(["full", "no", "maybe"]),
            "higher_is_better": st.booleans() | _json,
            "dataset_digest": st.sampled_from(["a" * 64, "xyz"]) | _json,
            "split": st.sampled_from(["test", "val"]),
            "extra": _json,
        },
    )
)
def test_meta_parser_on_structured_input(obj):
    try:
        meta = lb.parse_meta_text(json.dumps(obj).encode())
    except MyRMBError:
        return
    assert set(_KEYS) <= set(obj) and meta.task in ("high", "low") and "/" not in meta.method


@pytest.fixture(scope="module")
def test_rows(tiny_build):
    with DatasetFile(tiny_build[0]) as f:
        return select_rows(f, "high", "test", False)


_ids = st.sampled_from(["high-00001-agn-1", "high-00001-gb-2", "x", "", "sample_id", "1e5"])
_cells = st.sampled_from(["0.5", "nan", "inf", "-1e308", "abc", "", '"', "1,2", "\x00", "é"]) | st.text(
    max_size=6
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.one_of(
        st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
        st.lists(st.tuples(_ids | st.text(max_size=5), _cells), max_size=6).map(
            lambda rows: "sample_id,score\n" + "".join(f"{a},{b}\n" for a, b in rows)
        ),
    )
)
def test_predictions_parser_accepts_or_refuses_arbitrary_text(test_rows, text):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "p.csv"
        p.write_text(text, encoding="utf-8", errors="surrogateescape")
        try:
            out = read_predictions(p, test_rows)
        except MyRMBError:
            return
        assert out.shape == test_rows.q.shape and np.isfinite(out).all()


def _chrome():
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.skip("no Chromium/ChromeDriver: ./setup.sh installs Debian's chromium and chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)


@pytest.mark.slow
def test_html_board_sorts_in_a_headless_browser(subs, tmp_path):
    from selenium.webdriver.common.by import By

    path, d, df, meta = subs
    board = tmp_path / "board"
    rng = np.random.default_rng(0)
    for i, noise in enumerate((0.0, 5.0, 30.0)):
        noisy = df.assign(score=df["score"] + noise * rng.standard_normal(len(df)))
        folder = tmp_path / f"s{i}"
        folder.mkdir()
        preds, m = _write(folder, {**meta, "method": f"m{i} <b>x", "paper": ""}, noisy)
        lb.submit(preds, m, path, board)
    recs = {r["meta"]["method"]: r["result"]["criteria"] for r in lb.load_submissions(board)}
    assert "<b>x" not in (board / "index.html").read_text().split("<table", 1)[1]  # names are escaped
    browser = _chrome()
    try:
        browser.get((board / "index.html").as_uri())
        table = browser.find_element(By.ID, "board-high")

        def names():
            return [
                r.find_elements(By.TAG_NAME, "td")[1].text  # after the rank
                for r in table.find_elements(By.CSS_SELECTOR, "tbody tr")
            ]

        by = lambda k, rev: [n for n, _ in sorted(recs.items(), key=lambda x: x[1][k], reverse=rev)]  # noqa: E731
        assert names() == by("srcc", True)  # as rendered: ranked by SRCC
        headers = {h.text.strip(" ▲▼"): h for h in table.find_elements(By.TAG_NAME, "th")}
        headers["RMSE"].click()  # the first click sorts best first: for RMSE, the lowest
        assert names() == by("rmse", False)
        assert headers["RMSE"].get_attribute("aria-sort") == "ascending"
        headers["RMSE"].click()
        assert names() == by("rmse", True)
        headers["KRCC"].click()  # a correlation: the highest first
        assert names() == by("krcc", True)
        headers["method"].click()
        assert names() == sorted(recs, reverse=True)
        headers["#"].click()  # back to the ranking: rank 1 first
        assert names() == by("srcc", True)
    finally:
        browser.quit()


def _submit_ok(run_cli, subs, tmp_path, board, meta_over=None, *extra):
    path, d, df, meta = subs
    folder = tmp_path / f"s{len(list(tmp_path.iterdir()))}"
    folder.mkdir()
    preds, m = _write(folder, {**meta, **(meta_over or {})}, df)
    return run_cli("submit", preds, "--meta", m, "--dataset", path, "--board", board, *extra)


def test_stored_records_are_revalidated(subs, tmp_path, run_cli):
    board = tmp_path / "board"
    code, _, err = _submit_ok(run_cli, subs, tmp_path, board)
    assert code == 0, err
    rec_path = board / "submissions" / "psnr-test-high.json"
    good = rec_path.read_text()
    assert "NaN" not in good and "(<https://example.org/psnr>)" in (board / "README.md").read_text()
    edits = {
        "javascript link": lambda r: r["meta"].__setitem__("paper", "javascript:alert(1)"),
        "nan criterion": lambda r: r["result"]["criteria"].__setitem__("srcc", float("nan")),
        "missing result": lambda r: r.pop("result"),
        "path in predictions": lambda r: r.__setitem__("predictions", "../../etc/passwd"),
    }
    for name, edit in edits.items():
        rec = json.loads(good)
        edit(rec)
        rec_path.write_text(json.dumps(rec))
        for args in (("leaderboard", "render", "--board", board), ("leaderboard", "check", "--board", board)):
            code, _, err = run_cli(*args, "--dataset", subs[0]) if args[1] == "check" else run_cli(*args)
            assert code == 2 and str(rec_path) in err and err.count("\n") == 1, (name, args, err)
            assert "javascript" not in (board / "index.html").read_text()
        # a new submission is refused before scoring while the board holds a bad record
        before = sorted(p.name for p in (board / "submissions").iterdir())
        code, _, err = _submit_ok(run_cli, subs, tmp_path, board, {"method": "Other"})
        assert code == 2 and "not a valid submission record" in err, (name, err)
        assert sorted(p.name for p in (board / "submissions").iterdir()) == before
    rec_path.write_text(good)
    code, _, err = run_cli("leaderboard", "render", "--board", board)
    assert code == 0, err


def test_render_and_check_need_a_board_and_its_build(subs, tmp_path, run_cli):
    path = subs[0]
    for folder, reason in [(tmp_path / "typo", "no such folder"), (tmp_path, "not a leaderboard folder")]:
        for args in (("render",), ("check", "--dataset", path)):
            code, _, err = run_cli("leaderboard", *args, "--board", folder)
            assert code == 2 and reason in err and err.count("\n") == 1, err
    assert not (tmp_path / "typo").exists()  # a mistyped --board is not a new, empty board
    board = tmp_path / "board"
    assert _submit_ok(run_cli, subs, tmp_path, board)[0] == 0
    rec_path = board / "submissions" / "psnr-test-high.json"
    rec = json.loads(rec_path.read_text())
    rec["meta"]["dataset_digest"] = "0" * 64  # as if scored on another build
    rec_path.write_text(json.dumps(rec))
    code, _, err = run_cli("leaderboard", "check", "--board", board, "--dataset", path)
    assert code == 2 and "the board was scored on 0000000000000000...; check it against that build" in err
    (board / "submissions" / "odd.json").mkdir()
    code, _, err = run_cli("leaderboard", "render", "--board", board)
    assert code == 2 and "odd.json: a folder, not a submission record" in err and err.count("\n") == 1


@pytest.mark.slow
def test_replace_never_takes_another_methods_slot(subs, tmp_path, run_cli):
    board = tmp_path / "board"
    assert _submit_ok(run_cli, subs, tmp_path, board)[0] == 0
    stored = (board / "submissions" / "psnr-test-high.json").read_text()
    code, _, err = _submit_ok(run_cli, subs, tmp_path, board)
    assert code == 2 and "pass --replace" in err
    code, _, err = _submit_ok(run_cli, subs, tmp_path, board, {"method": "psnr test"}, "--replace")
    assert code == 2 and "belongs to method 'PSNR (test)'" in err  # same slug, another name
    assert (board / "submissions" / "psnr-test-high.json").read_text() == stored
    code, _, err = _submit_ok(run_cli, subs, tmp_path, board, {"notes": "v2"}, "--replace")
    assert code == 0, err
    assert json.loads((board / "submissions" / "psnr-test-high.json").read_text())["meta"]["notes"] == "v2"


@pytest.mark.slow
def test_board_json_validates_and_round_trips_into_render(subs, tmp_path, run_cli):
    board = tmp_path / "board"
    assert _submit_ok(run_cli, subs, tmp_path, board)[0] == 0
    over = {
        "method": "PSNR learned",
        "training_data": "myrmb-train",
        "architecture": "MLP",
        "venue": "X 2026",
    }
    assert _submit_ok(run_cli, subs, tmp_path, board, over)[0] == 0
    js = board / "leaderboard.json"
    obj = json.loads(js.read_text())
    lb.Board.model_validate(obj)  # the schema
    assert obj["format"] == "myrmb-board/1" and [e["rank"] for e in obj["entries"]] == [1, 1]  # a tie
    entry = next(e for e in obj["entries"] if e["meta"]["method"] == "PSNR learned")
    assert entry["evaluation"] == "verified" and entry["meta"]["venue"] == "X 2026"
    assert entry["meta"]["training_data"] == "myrmb-train" and len(entry["predictions_sha256"]) == 64
    stored = lb.load_submissions(board)
    back = lb.read_board_json(js)
    assert lb.render_markdown(back) == lb.render_markdown(stored) == (board / "README.md").read_text()
    assert lb.render_html(back) == (board / "index.html").read_text()
    code, out, err = run_cli("leaderboard", "check", "--dataset", subs[0], "--board", board)
    assert code == 0, err
    obj["entries"][0]["result"]["criteria"]["srcc"] = 0.99  # a hand edit of the JSON
    js.write_text(json.dumps(obj))
    code, _, err = run_cli("leaderboard", "check", "--dataset", subs[0], "--board", board)
    assert code == 2 and "leaderboard.json differs from the stored submissions" in err
    obj["entries"][0]["meta"]["training_data"] = "somewhere"
    js.write_text(json.dumps(obj))
    with pytest.raises(MyRMBError, match="not a valid leaderboard JSON"):
        lb.read_board_json(js)


def test_records_carry_date_reported_scores_and_flags_and_the_page_shows_rank_and_build(
    subs, tmp_path, run_cli
):
    from datetime import datetime, timezone

    path, d, df, meta = subs
    board = tmp_path / "board"
    honest = {"method": "PSNR honest", "reported": {"srcc": 0.0}, "code": "https://example.org/code"}
    assert _submit_ok(run_cli, subs, tmp_path, board, honest)[0] == 0
    rec = json.loads((board / "submissions" / "psnr-honest-high.json").read_text())
    assert rec["submitted"] == datetime.now(timezone.utc).date().isoformat()
    srcc = rec["result"]["criteria"]["srcc"]
    honest["reported"] = {"srcc": round(srcc, 3)}  # what its authors report, within rounding
    assert _submit_ok(run_cli, subs, tmp_path, board, honest, "--replace")[0] == 0
    boast = {"method": "PSNR boast", "reported": {"srcc": srcc + 0.2}}
    flagged = {"method": "PSNR flagged", "unreliable": True, "notes": "scores a leaked split"}
    for over in (boast, flagged):
        assert _submit_ok(run_cli, subs, tmp_path, board, over)[0] == 0
    entries = {
        e["meta"]["method"]: e for e in json.loads((board / "leaderboard.json").read_text())["entries"]
    }
    assert (
        entries["PSNR honest"]["reported_matches"] is True
        and entries["PSNR boast"]["reported_matches"] is False
    )
    assert (
        entries["PSNR flagged"]["reported_matches"] is None and entries["PSNR flagged"]["meta"]["unreliable"]
    )
    readme = (board / "README.md").read_text()
    assert (
        f"PSNR boast (reported scores differ: SRCC {srcc + 0.2:.4f} reported, {srcc:.4f} verified)" in readme
    )
    assert "PSNR flagged (unreliable)" in readme
    assert "| submitted |" in readme and rec["submitted"] in readme
    page = (board / "index.html").read_text()
    digest = meta["dataset_digest"]
    assert f"<code>{digest}</code>" in page and "<th data-better=low>#</th>" in page
    assert "<th>architecture</th>" in page and "hand-crafted (pixel MSE)" in page
    assert "<th data-better=low>RMSE</th>" in page  # sorted best (lowest) first on the first click
    bad = {"method": "PSNR nan", "reported": {"srcc": "high"}}
    code, _, err = _submit_ok(run_cli, subs, tmp_path, board, bad)
    assert code == 2 and "reported" in err


@pytest.mark.slow
def test_baselines_paired_compares_entries_on_the_same_rows(tiny_build, tmp_path, capsys, baselines_script):
    """`baselines/paired.py` (the card's paired bootstraps): its point differences are the board's own
    SRCCs subtracted (GMSD is lower-is-better, PSNR higher), labels restrict the rows (``--rows-of``:
    the same rows, the build's q), bad input is one line and exit 2."""
    import subprocess
    import sys

    path, _ = tiny_build
    board = tmp_path / "board"
    baselines_script("submit").main([str(path), "--methods", "psnr", "gmsd", "--board", str(board)])
    recs = [r for r in lb.load_submissions(board) if r["meta"]["task"] == "low"]
    srcc = {r["meta"]["method"]: r["result"]["criteria"]["srcc"] for r in recs}
    paired = baselines_script("paired").paired
    common = [str(path), "--task", "low", "--board", str(board), "--draws", "50", "--entry", "psnr"]

    capsys.readouterr()
    paired(common)
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("- gmsd-piq"))
    assert f"{srcc['PSNR'] - srcc['GMSD (piq)']:+.3f} [" in line and "of 50 draws" in line

    with DatasetFile(path) as f:
        rows = select_rows(f, "low", "test", False)
    first = rows.ref_id == rows.ref_id.min()
    labels = tmp_path / "labels.csv"
    table = pd.DataFrame({"task": "low", "sample_id": rows.sample_id[first], "q": rows.q[first]})
    table.to_csv(labels, index=False)
    paired([*common, "--labels", str(labels)])
    relabelled = capsys.readouterr().out
    assert f"{int(first.sum())} rows, 1 references" in relabelled
    paired([*common, "--rows-of", str(labels)])  # the same rows with the build's q: here the same q
    assert capsys.readouterr().out.splitlines()[1:] == relabelled.splitlines()[1:]

    cmd = [sys.executable, Path(__file__).parents[1] / "baselines" / "paired.py", *common[:-1], "nosuch"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "no low-level entry 'nosuch'" in lines[0], res.stderr


def test_the_published_entries_cite_what_the_registry_says_of_each_method():
    """Methods describe themselves (``Method.cite``); baselines/submit.py enters them from it."""
    from myrmb_data.iqa.registry import BUILTINS

    assert all(m.cite is not None for m in BUILTINS)  # every built-in says who made it
    by_title = {m.cite.title: m.cite for m in BUILTINS}
    records = sorted((Path(__file__).parents[1] / "leaderboard" / "submissions").glob("*.json"))
    assert len(records) >= 12
    for path in records:
        meta = json.loads(path.read_text())["meta"]
        title = meta["method"] if meta["method"] in by_title else "MyRMB multi-view IQA"
        cite = by_title[title]
        assert meta["authors"] == list(cite.authors) and meta["code"] == cite.code, path.name
        assert meta["paper"] == cite.paper and meta["architecture"].startswith(cite.architecture), path.name


def test_eval_iqa_scores_out_goes_straight_into_submit(subs, tmp_path):
    """Issue 53: the installed executable, in a folder outside any checkout, writes a method's
    per-sample scores (one file per task) and `submit` takes them as they are, scoring exactly as
    eval-iqa did."""
    from installed import myrmb, ok, refused

    path, _, df, meta = subs
    res = ok(
        myrmb(
            "eval-iqa",
            "--method",
            "psnr",
            "--dataset",
            path,
            "--scores-out",
            "p.csv",
            "--json",
            "--bootstrap",
            "0",
            cwd=tmp_path,
        )
    )
    direct = {r["task"]: r for r in json.loads(res)}
    high, low = pd.read_csv(tmp_path / "p-high.csv"), pd.read_csv(tmp_path / "p-low.csv")
    assert list(high.columns) == ["sample_id", "score"] and len(low) == direct["low"]["n"]
    assert high.equals(df)  # the scores submit's own helper computes
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    ok(
        myrmb(
            "submit", "p-high.csv", "--meta", "meta.json", "--dataset", path, "--board", "board", cwd=tmp_path
        )
    )
    rec = json.loads((tmp_path / "board" / "submissions" / "psnr-test-high.json").read_text())
    assert rec["result"]["criteria"] == direct["high"]["criteria"]
    low_only = ("eval-iqa", "--method", "psnr", "--dataset", path, "--task", "low", "--scores-out", "low.csv")
    one = ok(myrmb(*low_only, "--bootstrap", "0", cwd=tmp_path))
    assert "wrote low.csv" in one and pd.read_csv(tmp_path / "low.csv").equals(low)
    before = (tmp_path / "low.csv").read_bytes()
    refused(myrmb(*low_only, cwd=tmp_path), "low.csv")  # never over an earlier file without --force
    assert (tmp_path / "low.csv").read_bytes() == before


def test_board_ranks_ties_equal_shows_what_was_reported_and_explains_its_columns(subs, tmp_path, run_cli):
    """Issue 53: two identical scores share a rank; a report the scores contradict is shown with its
    values; the template leaves `reported` empty; the pages say what FR/NR and the directions mean."""
    path, d, df, meta = subs
    code, out, _ = run_cli("leaderboard", "template", "--dataset", path, "--task", "high")
    assert code == 0 and json.loads(out)["reported"] == {}
    board = tmp_path / "board"
    for name, reported in (("PSNR one", {}), ("PSNR two", {"srcc": 0.1})):
        preds, m = _write(tmp_path, {**meta, "method": name, "reported": reported}, df)
        code, _, err = run_cli("submit", preds, "--meta", m, "--dataset", path, "--board", board)
        assert code == 0, err
    md = (board / "README.md").read_text()
    srcc = json.loads((board / "submissions" / "psnr-one-high.json").read_text())["result"]["criteria"][
        "srcc"
    ]
    assert (
        "| 1 | PSNR one | FR |" in md
        and "| 1 | PSNR two (reported scores differ: SRCC 0.1000 reported, " in md
    )
    assert f"SRCC 0.1000 reported, {srcc:.4f} verified)" in md
    assert "FR: full-reference" in md and "RMSE: lower is better" in md
    assert "RMSE: lower is better" in (board / "index.html").read_text()
    ranks = [e["rank"] for e in json.loads((board / "leaderboard.json").read_text())["entries"]]
    assert ranks == [1, 1]
