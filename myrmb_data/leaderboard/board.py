"""The board folder: ``submit`` scores a predictions file against the build (the same numbers as
``eval-iqa``) and stores the record; ``check`` rescores every record; ``rebase`` moves the board to
another build. A board holds one build, and one writer at a time (``board_lock``)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

import pandas as pd
from pydantic import ValidationError

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import atomic_target, check_csv, file_sha256, make_folder, read_json, require_file
from myrmb_data.iqa.evaluate import MAX_PREDICTIONS_BYTES, evaluate
from myrmb_data.leaderboard.pages import board_json, read_board_json, render_html, render_markdown
from myrmb_data.leaderboard.records import (
    BOARD_SPLIT,
    MAX_META_BYTES,
    N_BOOT,
    SUBMISSION_FORMAT,
    StoredSubmission,
    SubmissionMeta,
    board_build,
    parse_meta,
    slugify,
)
from myrmb_data.stats.competence import reliability
from myrmb_data.store import DatasetFile, dataset_digest
from myrmb_data.tasks import TASKS, task_spec


def _few(items) -> str:
    items = list(items)
    return ", ".join(map(str, items[:5])) + (" ..." if len(items) > 5 else "")


def check_ids_belong(preds: Path, dataset: Path, task: str) -> None:
    """Name the wrong task or split when a predictions file's ids come from another one."""
    check_csv(preds, "predictions CSV", MAX_PREDICTIONS_BYTES)
    try:
        ids = pd.read_csv(preds, usecols=["sample_id"], dtype=str, keep_default_na=False)["sample_id"]
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
        return  # read_predictions gives the precise error
    with DatasetFile(dataset) as f:
        for t in TASKS:
            idx = f.index(t)
            split = pd.Series(idx["split"].to_numpy(), index=idx["sample_id"].to_numpy())
            mine = ids[ids.isin(split.index)]
            if len(mine) and t != task:
                raise MyRMBError(
                    f"{preds}: {len(mine)} sample ids are of the {t}-level task, but the metadata says "
                    f"task {task!r} (first: {_few(mine)})"
                )
            if t == task:
                refs = set(idx["sample_id"][idx["level"] == 0])
                clean = mine[mine.isin(refs)]
                if len(clean):
                    raise MyRMBError(
                        f"{preds}: {len(clean)} sample ids are references (level 0), which are not "
                        f"scored; leave them out (first: {_few(clean)})"
                    )
                other = mine[split[mine].to_numpy() != BOARD_SPLIT]
                if len(other):
                    raise MyRMBError(
                        f"{preds}: {len(other)} sample ids are of split "
                        f"{split[other.iloc[0]]!r}; submissions are scored on the {BOARD_SPLIT!r} split "
                        f"(first: {_few(other)})"
                    )


def score(preds: Path, meta: SubmissionMeta, dataset: Path) -> dict:
    """The eval-iqa result of a predictions file (criteria, bootstrap intervals, per type), with the
    labels' noise ceiling where a panel labelled the build (``judge.reliability``)."""
    result = evaluate(
        dataset,
        meta.task,
        predictions=preds,
        split=BOARD_SPLIT,
        n_boot=N_BOOT,
        higher_is_better=meta.higher_is_better,
    )
    with DatasetFile(dataset, complete=True) as f:
        panel = reliability(f, meta.task)
    if panel is not None:
        result["noise_ceiling"] = panel["noise_ceiling"]
    return result


def _stable(result: dict) -> dict:
    """The numbers a rescore must reproduce exactly (timing and host fields left out)."""
    keep = (
        "n",
        "normalisation",
        "criteria",
        "intervals",
        "per_type",
        "split",
        "fit",
        "higher_is_better",
        "dataset_digest",
        "noise_ceiling",
    )
    return json.loads(json.dumps({k: result[k] for k in keep if k in result}))


def _check_board(board: Path, slug: str, meta: SubmissionMeta, replace: bool) -> None:
    """Before any scoring: the board's records are valid, its folders writable, and the slug is free (or,
    with ``replace``, held by the same method name)."""
    recs = load_submissions(board)
    held = board_build(recs)
    if held is not None and held != meta.dataset_digest:
        raise MyRMBError(
            f"{board}: the board holds build {held[:16]}..., this submission was scored on "
            f"{meta.dataset_digest[:16]}...; a board holds one build (`myrmb leaderboard rebase` moves a "
            "board to another build by rescoring every entry)"
        )
    folder = board / "submissions"
    for target in (
        folder / f"{slug}.json",
        folder / f"{slug}.csv",
        board / "README.md",
        board / "index.html",
    ):
        parent = target.parent
        while not parent.exists():
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise MyRMBError(f"{target}: folder {parent} is not writable")
    for rec in recs:
        if rec["_path"].stem != slug:
            continue
        if not replace:
            raise MyRMBError(
                f"{rec['_path']}: a submission with this method name and task exists (pass "
                f"{setting('replace', True)})"
            )
        if rec["meta"]["method"] != meta.method:
            raise MyRMBError(
                f"{rec['_path']}: the name {slug!r} belongs to method {rec['meta']['method']!r}; "
                f"{setting('replace', True)} replaces only a submission of the same method; "
                "choose another name"
            )


def metadata_template(dataset: Path, task: str) -> dict:
    """A ``META.json`` to fill in: every field of ``SubmissionMeta`` with its example or default, and the
    build's digest and the task set."""
    # "reported" stays empty: a block left as the example would be shown as a report the scores contradict
    known = {"dataset_digest": dataset_digest(dataset), "task": task_spec(task).name, "reported": {}}
    return {
        name: known.get(name, f.examples[0] if f.examples else f.default)
        for name, f in SubmissionMeta.model_fields.items()
    }


@contextlib.contextmanager
def board_lock(board: Path) -> Iterator[None]:
    """Hold the board while a command reads and writes it, so that two submissions at once are one
    after the other (the second sees the first; without ``--replace`` it is refused) and none is lost.
    The lock is ``flock`` on the board's parent folder, which exists before the board does."""
    parent = Path(board).absolute().parent
    if not parent.is_dir():
        raise MyRMBError(f"{board}: folder {parent} does not exist")
    fd = os.open(parent, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def submit(preds: Path, meta_path: Path, dataset: Path, board: Path, replace: bool = False) -> Path:
    """Validate, score and store a submission; returns the stored JSON's path. Re-renders the board.

    Everything that can refuse it (the metadata, the board and its build, the predictions, the scores)
    is checked before the first file is written, with the board locked (``board_lock``)."""
    with board_lock(board):
        return _submit(Path(preds), meta_path, dataset, Path(board), replace)


def _submit(preds: Path, meta_path: Path, dataset: Path, board: Path, replace: bool) -> Path:
    meta = parse_meta(meta_path)
    slug = f"{slugify(meta.method)}-{meta.task}"
    _check_board(board, slug, meta, replace)
    require_file(preds)
    if preds.stat().st_size > MAX_PREDICTIONS_BYTES:
        raise MyRMBError(f"{preds}: larger than the {MAX_PREDICTIONS_BYTES >> 20} MiB limit")
    digest = dataset_digest(dataset)
    if meta.dataset_digest != digest:
        raise MyRMBError(
            f"{meta_path}: dataset_digest {meta.dataset_digest[:16]}... does not match {dataset} "
            f"({digest[:16]}...); score the build the predictions were made on"
        )
    check_ids_belong(preds, dataset, meta.task)
    result = score(preds, meta, dataset)
    folder = board / "submissions"
    target = folder / f"{slug}.json"
    make_folder(folder)
    record = {
        "format": SUBMISSION_FORMAT,
        "meta": meta.model_dump(),
        "result": _stable(result),
        "predictions": f"{slug}.csv",
        "predictions_sha256": file_sha256(preds),
        "toolkit_version": __version__,
        "submitted": datetime.now(timezone.utc).date().isoformat(),
    }
    with atomic_target(folder / f"{slug}.csv", force=True) as tmp:
        shutil.copyfile(preds, tmp)
    _write_record(target, record)
    _render(board)
    return target


def _write_record(path: Path, record: dict) -> None:
    """Store a submission record, validated as ``render`` and ``check`` will read it back."""
    StoredSubmission.model_validate(record)
    with atomic_target(path, force=True) as tmp:
        tmp.write_text(json.dumps(record, indent=1, sort_keys=True, allow_nan=False) + "\n")


def _stored_predictions(rec: dict) -> Path | None:
    """A record's predictions file, or None where it is missing or no longer the file that was scored."""
    preds = rec["_path"].with_name(rec["predictions"])
    return preds if preds.is_file() and file_sha256(preds) == rec["predictions_sha256"] else None


def require_board(board: Path) -> Path:
    """``board``, refused in one line unless it is a leaderboard folder (one holding ``submissions/``)."""
    board = Path(board)
    if not (board / "submissions").is_dir():
        what = "no such folder" if not board.exists() else "not a leaderboard folder (it has no submissions/)"
        raise MyRMBError(f"{board}: {what}; `myrmb submit` starts a board")
    return board


def _one_build(board: Path, recs: list[dict]) -> None:
    by_build: dict[str, list[str]] = {}
    for r in recs:
        by_build.setdefault(r["meta"]["dataset_digest"], []).append(r["_path"].name)
    if len(by_build) > 1:
        found = "; ".join(f"{d[:16]}...: {len(n)} ({_few(n)})" for d, n in sorted(by_build.items()))
        raise MyRMBError(
            f"{board}: the entries were scored on {len(by_build)} builds ({found}); a board holds one "
            f"build: `myrmb leaderboard rebase --dataset BUILD` rescores every entry on one"
        )


def load_submissions(board: Path, one_build: bool = True) -> list[dict]:
    """Every stored record of the board, each re-validated (a hand edit is caught here, not rendered);
    ``one_build`` refuses a board whose entries were scored on different builds."""
    out = []
    for p in sorted((Path(board) / "submissions").glob("*.json")):
        rec = read_json(p, "submission record", MAX_META_BYTES * 16, constants=False)
        try:
            StoredSubmission.model_validate(rec)
        except ValidationError as exc:
            err = exc.errors()[0]
            why = f"field {'.'.join(map(str, err['loc']))!r}: {err['msg']}"
            raise MyRMBError(f"{p}: not a valid submission record ({why[:200]})") from None
        if rec["format"] != SUBMISSION_FORMAT:
            raise MyRMBError(f"{p}: format {rec['format']!r}, expected {SUBMISSION_FORMAT!r}")
        rec["_path"] = p
        out.append(rec)
    if one_build:
        _one_build(Path(board), out)
    return out


def rebase(board: Path, dataset: Path) -> list[tuple[str, dict, dict]]:
    """Move the board to the build ``dataset``: every entry's stored predictions are rescored on it and
    its record rewritten with the new digest and result. Returns (slug, old criteria, new criteria) per
    entry. Every entry is rescored before the first record is written, so a refusal changes nothing; a
    run killed while writing leaves a board of two builds, which every command refuses and a rerun
    finishes."""
    with board_lock(board):
        recs = load_submissions(require_board(board), one_build=False)
        digest = dataset_digest(dataset)
        fresh = []
        for rec in recs:
            preds = _stored_predictions(rec)
            if preds is None:
                raise MyRMBError(
                    f"{rec['_path']}: predictions file {rec['predictions']} is missing or changed; "
                    "nothing rebased"
                )
            meta = SubmissionMeta.model_validate({**rec["meta"], "dataset_digest": digest})
            check_ids_belong(preds, dataset, meta.task)
            fresh.append((rec, meta, _stable(score(preds, meta, dataset))))
        for rec, meta, result in fresh:
            record = {k: rec[k] for k in ("format", "predictions", "predictions_sha256")}
            record.update(meta=meta.model_dump(), result=result, toolkit_version=__version__)
            _write_record(rec["_path"], record)
        _render(board)
    return [(rec["_path"].stem, rec["result"]["criteria"], result["criteria"]) for rec, _, result in fresh]


def check(board: Path, dataset: Path) -> list[str]:
    """Rescore every stored submission and compare ``leaderboard.json`` with the records; returns the
    problems found (empty: the board matches its data)."""
    problems = []
    recs = load_submissions(require_board(board))
    digest = dataset_digest(dataset)
    scored_on = sorted({r["meta"]["dataset_digest"] for r in recs})
    if recs and digest not in scored_on:
        raise MyRMBError(
            f"{dataset}: build {digest[:16]}..., but the board was scored on "
            f"{', '.join(d[:16] + '...' for d in scored_on)}; check it against that build"
        )
    js = Path(board) / "leaderboard.json"
    if not js.is_file():
        problems.append(f"{js.name} is missing (run `myrmb leaderboard render`)")
    elif read_board_json(js) and json.loads(js.read_text()) != board_json(recs):
        problems.append(f"{js.name} differs from the stored submissions (run `myrmb leaderboard render`)")
    for rec in recs:
        p = rec["_path"]
        if rec["meta"]["dataset_digest"] != digest:
            problems.append(f"{p.name}: scored on another build ({rec['meta']['dataset_digest'][:16]}...)")
            continue
        preds = _stored_predictions(rec)
        if preds is None:
            problems.append(f"{p.name}: predictions file {rec['predictions']} is missing or changed")
            continue
        meta = SubmissionMeta.model_validate(rec["meta"])
        try:
            fresh = _stable(score(preds, meta, dataset))
        except MyRMBError as exc:
            problems.append(f"{p.name}: {exc}")
            continue
        for key in fresh:
            if fresh[key] != rec["result"].get(key):
                problems.append(f"{p.name}: stored {key} differs from a rescore on {dataset}")
    return problems


def render(board: Path) -> tuple[Path, Path, Path]:
    """Write ``README.md``, ``index.html`` and ``leaderboard.json`` of the board from its stored
    submissions."""
    with board_lock(board):
        return _render(board)


def _render(board: Path) -> tuple[Path, Path, Path]:
    board = require_board(board)
    recs = load_submissions(board)
    md, page, js = board / "README.md", board / "index.html", board / "leaderboard.json"
    with atomic_target(md, force=True) as tmp:
        tmp.write_text(render_markdown(recs))
    with atomic_target(page, force=True) as tmp:
        tmp.write_text(render_html(recs))
    with atomic_target(js, force=True) as tmp:
        tmp.write_text(json.dumps(board_json(recs), indent=1, sort_keys=True, allow_nan=False) + "\n")
    return md, page, js
