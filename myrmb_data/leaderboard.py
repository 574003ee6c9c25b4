"""The MyRMB leaderboard: validate, score and store submissions; render and check the board.

A submission is a predictions CSV (``sample_id,score``, one row per test sample of one task) and a
metadata JSON (``SubmissionMeta``). ``submit`` refuses anything malformed with one ``MyRMBError`` line and
writes nothing; a valid one is scored by ``iqa.evaluate`` exactly as ``myrmb eval-iqa --predictions``, and
stored as ``<board>/submissions/<slug>.json`` (metadata + result) beside ``<slug>.csv`` (the predictions,
so that ``check`` can rescore it). The board is rendered from the stored files only:
``<board>/README.md`` and a static, sortable ``<board>/index.html``.

Nothing from a submission is executed or unpickled: the CSV is parsed by pandas as text, the metadata by
``json`` and pydantic, and every string is HTML-escaped when rendered.
"""

from __future__ import annotations

import contextlib
import fcntl
import html
import json
import os
import re
import shutil
import unicodedata
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Literal

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from myrmb_data import __version__
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target, file_sha256, make_folder, read_json, require_file
from myrmb_data.iqa.evaluate import MAX_PREDICTIONS_BYTES, evaluate
from myrmb_data.store import DatasetFile, dataset_digest
from myrmb_data.tasks import TASKS, task_spec

BOARD_SPLIT = "test"
MAX_META_BYTES = 64 << 10
N_BOOT = 1000
CRITERIA = ("srcc", "plcc", "krcc", "rmse")
LOWER_IS_BETTER = ("RMSE",)  # the board's columns where a smaller number ranks higher
SUBMISSION_FORMAT = "myrmb-submission/1"
_UNSAFE = re.compile(r"[/\\\x00-\x1f\x7f]|\.\.")
# A link is http(s) with none of ()[]|<>"' or whitespace, so it can neither close nor open markdown or HTML.
URL = re.compile(r"https?://[A-Za-z0-9\-._~:/?#@!$&*+,;=%]+")


class SubmissionMeta(BaseModel):
    """The metadata of a submission (``META.json``); unknown keys are refused."""

    model_config = ConfigDict(extra="forbid", strict=True)

    method: str = Field(
        min_length=1, max_length=64, description="method name, shown on the board", examples=["My method"]
    )
    authors: list[str] = Field(min_length=1, description="who made the submission", examples=[["A. Author"]])
    paper: str = Field("", max_length=300, description="paper URL (http or https), or empty")
    code: str = Field("", max_length=300, description="code URL (http or https), or empty")
    task: Literal[tuple(TASKS)]  # type: ignore[valid-type]
    reference: Literal["full", "no"] = Field(
        description="full-reference or no-reference method", examples=["no"]
    )
    higher_is_better: bool = Field(description="whether a higher score means better quality", examples=[True])
    dataset_digest: str = Field(pattern=r"^[0-9a-f]{64}$", description="content digest of the build")
    split: Literal["test"] = "test"
    training_data: Literal["none", "myrmb-train", "external"] = Field(
        description="what the method learned from: nothing, MyRMB's train split, or other data",
        examples=["none"],
    )
    architecture: str = Field(
        min_length=1, max_length=120, description="e.g. ResNet-18, hand-crafted", examples=["hand-crafted"]
    )
    venue: str = Field("", max_length=120, description="where the method was published, or empty")
    notes: str = Field("", max_length=500)

    @field_validator("method", "authors", "paper", "code", "architecture", "venue", "notes", mode="before")
    @classmethod
    def _visible(cls, v):
        for text in v if isinstance(v, list) else [v]:
            hidden = hidden_characters(text) if isinstance(text, str) else []
            if hidden:
                raise ValueError(
                    f"must not contain invisible or bidi control characters ({', '.join(hidden[:3])})"
                )
        return v

    @field_validator("method")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if _UNSAFE.search(v) or v.strip() != v or v.startswith("."):
            raise ValueError("must not contain path separators, '..', control characters, or edge spaces")
        if not slugify(v):
            raise ValueError("must contain a letter or digit")
        return v

    @field_validator("architecture", "venue")
    @classmethod
    def _plain(cls, v: str) -> str:
        if _UNSAFE.search(v.replace("/", "")):
            raise ValueError("must not contain control characters or '..'")
        return v

    @field_validator("authors")
    @classmethod
    def _authors(cls, v: list[str]) -> list[str]:
        if any(not a.strip() or len(a) > 100 or _UNSAFE.search(a) for a in v):
            raise ValueError("each author must be a non-empty name of at most 100 characters")
        return v

    @field_validator("paper", "code")
    @classmethod
    def _url(cls, v: str) -> str:
        if v and not URL.fullmatch(v):
            raise ValueError("must be an http(s) URL without ()[]|<>\"' or spaces, or empty")
        return v


Finite = Annotated[float, Field(allow_inf_nan=False)]
Interval = tuple[Finite, Finite]


class StoredResult(BaseModel):
    """The scores a stored submission record holds (``_stable`` of an eval-iqa result)."""

    model_config = ConfigDict(extra="forbid")

    n: int = Field(ge=3)
    # how the scores met the labels' scale for RMSE (``criteria.normalise``); absent from records scored
    # before it was recorded, when every method was min-max normalised
    normalisation: dict[Literal["mode", "applied"], str] | None = None
    criteria: dict[Literal["plcc", "srcc", "krcc", "rmse"], Finite]
    intervals: dict[Literal["plcc", "srcc", "krcc", "rmse"], Interval] = {}
    per_type: dict[str, dict[str, Finite]]
    split: Literal["test"]
    fit: str
    higher_is_better: bool
    dataset_digest: str = Field(pattern=r"^[0-9a-f]{64}$")


class StoredSubmission(BaseModel):
    """A record under ``<board>/submissions/``; ``render`` and ``check`` re-validate every one."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["myrmb-submission/1"]
    meta: SubmissionMeta
    result: StoredResult
    predictions: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*\.csv$")
    predictions_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    toolkit_version: str


# Unicode categories no board field may hold: controls (C0 and C1), format characters (bidi overrides,
# zero-width spaces and joiners, the BOM), private use, surrogates, unassigned code points, and line and
# paragraph separators. Each can make one entry's text look like another's, or reorder a rendered row.
_INVISIBLE = frozenset({"Cc", "Cf", "Co", "Cs", "Cn", "Zl", "Zp"})


def hidden_characters(text: str) -> list[str]:
    """The code points of ``text`` (as U+XXXX) that render invisibly or reorder text (``_INVISIBLE``)."""
    return [f"U+{ord(c):04X}" for c in text if unicodedata.category(c) in _INVISIBLE]


def slugify(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:48]


def parse_meta(path: Path) -> SubmissionMeta:
    """Read and validate a metadata file; any problem is one MyRMBError naming the file."""
    path = require_file(path)
    if path.stat().st_size > MAX_META_BYTES:
        raise MyRMBError(f"{path}: larger than {MAX_META_BYTES >> 10} KiB")
    return parse_meta_text(path.read_bytes(), str(path))


def parse_meta_text(data: bytes, name: str = "metadata") -> SubmissionMeta:
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise MyRMBError(f"{name}: not valid UTF-8 JSON ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise MyRMBError(f"{name}: must be a JSON object, got {type(obj).__name__}")
    try:
        return SubmissionMeta.model_validate(obj)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(map(str, err["loc"])) or "(top level)"
        what = "missing" if err["type"] == "missing" else err["msg"]
        raise MyRMBError(f"{name}: field {where!r}: {what}") from None


def _few(items) -> str:
    items = list(items)
    return ", ".join(map(str, items[:5])) + (" ..." if len(items) > 5 else "")


def check_ids_belong(preds: Path, dataset: Path, task: str) -> None:
    """Name the wrong task or split when a predictions file's ids come from another one."""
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
    """The eval-iqa result of a predictions file (criteria, bootstrap intervals, per type)."""
    return evaluate(
        dataset,
        meta.task,
        predictions=preds,
        split=BOARD_SPLIT,
        n_boot=N_BOOT,
        higher_is_better=meta.higher_is_better,
    )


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
                f"{rec['_path']}: a submission with this method name and task exists (pass --replace)"
            )
        if rec["meta"]["method"] != meta.method:
            raise MyRMBError(
                f"{rec['_path']}: the name {slug!r} belongs to method {rec['meta']['method']!r}; "
                "--replace replaces only a submission of the same method; choose another name"
            )


def metadata_template(dataset: Path, task: str) -> dict:
    """A ``META.json`` to fill in: every field of ``SubmissionMeta`` with its example or default, and the
    build's digest and the task set."""
    known = {"dataset_digest": dataset_digest(dataset), "task": task_spec(task).name}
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


def board_build(recs: list[dict]) -> str | None:
    """The one build (content digest) a board's records were scored on; None for an empty board."""
    digests = sorted({r["meta"]["dataset_digest"] for r in recs})
    return digests[0] if digests else None


def _one_build(board: Path, recs: list[dict]) -> None:
    by_build: dict[str, list[str]] = {}
    for r in recs:
        by_build.setdefault(r["meta"]["dataset_digest"], []).append(r["_path"].name)
    if len(by_build) > 1:
        found = "; ".join(f"{d[:16]}...: {len(n)} ({_few(n)})" for d, n in sorted(by_build.items()))
        raise MyRMBError(
            f"{board}: the entries were scored on {len(by_build)} builds ({found}); a board holds one "
            "build: `myrmb leaderboard rebase --dataset BUILD` rescores every entry on one"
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


def _rows(recs: list[dict], task: str) -> list[dict]:
    rows = [r for r in recs if r["meta"]["task"] == task]
    return sorted(rows, key=lambda r: (-r["result"]["criteria"]["srcc"], r["meta"]["method"]))


def _cell(rec: dict, k: str) -> str:
    v = rec["result"]["criteria"][k]
    ci = rec["result"].get("intervals", {}).get(k)
    return f"{v:.4f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")


def _md_escape(s: str) -> str:
    return html.escape(s).replace("|", "\\|").replace("[", "\\[").replace("]", "\\]")


TRAINING_LABEL = {"none": "nothing", "myrmb-train": "MyRMB train", "external": "external data"}


def render_markdown(recs: list[dict]) -> str:
    lines = [
        "# MyRMB leaderboard",
        "",
        "Generated by `myrmb leaderboard render` from `submissions/`; do not edit by hand. Test split,",
        f"ranked by SRCC; brackets are 95% bootstrap intervals over references ({N_BOOT} resamples).",
        "Submit with `myrmb submit PREDS.csv --meta META.json --dataset myrmb.h5`. RMSE as the paper",
        "defines it: scores already on the labels' [0, 1] scale as they are, others min-max normalised.",
    ]
    digest = board_build(recs)
    if digest:
        lines += [
            "",
            f"Dataset content digest: `{digest}` (a board holds one build; `myrmb leaderboard rebase`",
            "rescores every entry on another).",
        ]
    for task in TASKS:
        rows = _rows(recs, task)
        lines += ["", f"## {task}-level task", ""]
        if not rows:
            lines.append("No submissions yet.")
            continue
        lines += [
            "| # | method | type | trained on | architecture | SRCC | PLCC | KRCC | RMSE | n | authors "
            "| links |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for i, r in enumerate(rows, 1):
            m = r["meta"]
            links = " ".join(f"[{k}](<{m[k]}>)" for k in ("paper", "code") if m[k])
            lines.append(
                f"| {i} | {_md_escape(m['method'])} | {'FR' if m['reference'] == 'full' else 'NR'} | "
                f"{TRAINING_LABEL[m['training_data']]} | {_md_escape(m['architecture'])} | "
                + " | ".join(_cell(r, k) for k in CRITERIA)
                + f" | {r['result']['n']} | {_md_escape(', '.join(m['authors']))} | {links} |"
            )
    return "\n".join(lines) + "\n"


_HTML = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>MyRMB leaderboard</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin-bottom: 2em; }}
th, td {{ border: 1px solid #ccc; padding: 4px 8px; text-align: left; }}
th {{ background: #eee; cursor: pointer; user-select: none; }}
th[aria-sort=descending]::after {{ content: " \\25BC"; }}
th[aria-sort=ascending]::after {{ content: " \\25B2"; }}
td.num {{ text-align: right; font-variant-numeric: tabular-nums; }}
small {{ color: #666; }}
</style></head><body>
<h1>MyRMB leaderboard</h1>
<p>Test split; 95% bootstrap intervals over references. Click a column header to sort.</p>
{tables}
<script>
function sortTable(th) {{
  const table = th.closest("table"), body = table.tBodies[0], col = th.cellIndex;
  // the first click on a column sorts it best first (RMSE: lowest first), the next reverses it
  const first = th.dataset.better === "low" ? "ascending" : "descending";
  const now = th.getAttribute("aria-sort");
  const desc = now ? now !== "descending" : first === "descending";
  for (const h of table.tHead.rows[0].cells) h.removeAttribute("aria-sort");
  th.setAttribute("aria-sort", desc ? "descending" : "ascending");
  const key = td => td.dataset.v !== undefined ? parseFloat(td.dataset.v) : td.textContent.toLowerCase();
  const rows = Array.from(body.rows);
  rows.sort((a, b) => {{
    const x = key(a.cells[col]), y = key(b.cells[col]);
    return (x < y ? -1 : x > y ? 1 : 0) * (desc ? -1 : 1);
  }});
  for (const r of rows) body.appendChild(r);
}}
for (const th of document.querySelectorAll("th")) th.addEventListener("click", () => sortTable(th));
</script>
</body></html>
"""


def render_html(recs: list[dict]) -> str:
    e = html.escape
    parts = []
    for task in TASKS:
        rows = _rows(recs, task)
        parts.append(f"<h2>{task}-level task</h2>")
        if not rows:
            parts.append("<p>No submissions yet.</p>")
            continue
        head = "".join(
            f"<th{' aria-sort=descending' if h == 'SRCC' else ''}"
            f"{' data-better=low' if h in LOWER_IS_BETTER else ''}>{h}</th>"
            for h in ("method", "type", "trained on", "SRCC", "PLCC", "KRCC", "RMSE", "n", "authors")
        )
        body = []
        for r in rows:
            m, c = r["meta"], r["result"]["criteria"]
            ci = r["result"].get("intervals", {})
            name = e(m["method"])
            for k in ("paper", "code"):
                if m[k]:
                    name += f' <small><a href="{e(m[k])}">{k}</a></small>'
            nums = "".join(
                f'<td class="num" data-v="{c[k]!r}">{c[k]:.4f}'
                + (f" <small>[{ci[k][0]:.3f}, {ci[k][1]:.3f}]</small>" if k in ci else "")
                + "</td>"
                for k in CRITERIA
            )
            body.append(
                f"<tr><td>{name}</td><td>{'FR' if m['reference'] == 'full' else 'NR'}</td>"
                f"<td>{TRAINING_LABEL[m['training_data']]}</td>{nums}"
                f'<td class="num" data-v="{r["result"]["n"]}">{r["result"]["n"]}</td>'
                f"<td>{e(', '.join(m['authors']))}</td></tr>"
            )
        parts.append(
            f'<table id="board-{task}"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
        )
    return _HTML.format(tables="\n".join(parts))


BOARD_FORMAT = "myrmb-board/1"
_ENTRY_KEYS = ("meta", "result", "predictions", "predictions_sha256", "toolkit_version")  # record -> entry


class BoardEntry(BaseModel):
    """One entry of ``leaderboard.json``: the stored record, its rank, and how its numbers were made."""

    model_config = ConfigDict(extra="forbid")

    task: Literal["high", "low"]
    rank: int = Field(ge=1)
    slug: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
    evaluation: Literal["verified"]  # scored by `myrmb submit` from the predictions, never self-reported
    meta: SubmissionMeta
    result: StoredResult
    predictions: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*\.csv$")
    predictions_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    toolkit_version: str


class Board(BaseModel):
    """``<board>/leaderboard.json``: every entry, machine-readable (RobustBench-style)."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["myrmb-board/1"]
    split: Literal["test"]
    n_boot: int
    criteria: list[str]
    entries: list[BoardEntry]


def board_json(recs: list[dict]) -> dict:
    entries = []
    for task in TASKS:
        for rank, r in enumerate(_rows(recs, task), 1):
            entry = {k: r[k] for k in _ENTRY_KEYS}
            entries.append(
                {"task": task, "rank": rank, "slug": r["_path"].stem, "evaluation": "verified", **entry}
            )
    board = {"format": BOARD_FORMAT, "split": BOARD_SPLIT, "n_boot": N_BOOT, "criteria": list(CRITERIA)}
    board["entries"] = entries
    Board.model_validate(board)
    return board


def read_board_json(path: Path) -> list[dict]:
    """The records of a ``leaderboard.json``, in the shape ``render_markdown`` / ``render_html`` take."""
    obj = read_json(path, "leaderboard JSON", constants=False)
    try:
        Board.model_validate(obj)
    except ValidationError as exc:
        raise MyRMBError(
            f"{path}: not a valid leaderboard JSON ({' '.join(str(exc).split())[:200]})"
        ) from None
    return [
        {
            **{k: e[k] for k in _ENTRY_KEYS},
            "format": SUBMISSION_FORMAT,
            "_path": path.parent / "submissions" / f"{e['slug']}.json",
        }
        for e in obj["entries"]
    ]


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
