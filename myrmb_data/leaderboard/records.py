"""What a leaderboard holds: the metadata a submission brings (checked field by field, with no hidden
characters), the record ``submit`` stores, and the entries of ``leaderboard.json``."""

from __future__ import annotations

import json
import re
import unicodedata
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import require_file
from myrmb_data.iqa.criteria import CRITERIA, RANKED_BY
from myrmb_data.tasks import TASKS

BOARD_SPLIT = "test"


MAX_META_BYTES = 64 << 10


N_BOOT = 1000


# the board's columns: the criterion it ranks by first, then the others in their usual order
COLUMNS = (RANKED_BY, *(c for c in CRITERIA if c != RANKED_BY))


SUBMISSION_FORMAT = "myrmb-submission/1"


_UNSAFE = re.compile(r"[/\\\x00-\x1f\x7f]|\.\.")


# A link is http(s) with none of ()[]|<>"' or whitespace, so it can neither close nor open markdown or HTML.
URL = re.compile(r"https?://[A-Za-z0-9\-._~:/?#@!$&*+,;=%]+")


Finite = Annotated[float, Field(allow_inf_nan=False)]


Interval = tuple[Finite, Finite]

# a reported score and the verified one differ when they disagree by more than this (rounding aside)
REPORTED_TOLERANCE = 0.005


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
    reported: dict[Literal[CRITERIA], Finite] = Field(  # type: ignore[valid-type]
        {},
        description="the test criteria the authors report (the board shows the verified ones beside)",
        examples=[{"srcc": 0.71}],
    )
    unreliable: bool = Field(
        False,
        description="the maintainers' flag for an entry whose evaluation is known to mislead "
        "(say why in notes)",
    )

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


class StoredResult(BaseModel):
    """The scores a stored submission record holds (``_stable`` of an eval-iqa result)."""

    model_config = ConfigDict(extra="forbid")

    n: int = Field(ge=3)
    # how the scores met the labels' scale for RMSE (``criteria.normalise``); absent from records scored
    # before it was recorded, when every method was min-max normalised
    normalisation: dict[Literal["mode", "applied"], str] | None = None
    criteria: dict[Literal[CRITERIA], Finite]
    intervals: dict[Literal[CRITERIA], Interval] = {}
    per_type: dict[str, dict[str, Finite]]
    split: Literal["test"]
    fit: str
    higher_is_better: bool
    dataset_digest: str = Field(pattern=r"^[0-9a-f]{64}$")
    # the SRCC an ideal predictor reaches against a panel build's labels (``judge.noise_ceiling``)
    noise_ceiling: float | None = Field(default=None, gt=0, le=1)


class StoredSubmission(BaseModel):
    """A record under ``<board>/submissions/``; ``render`` and ``check`` re-validate every one."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["myrmb-submission/1"]
    meta: SubmissionMeta
    result: StoredResult
    predictions: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*\.csv$")
    predictions_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    toolkit_version: str
    submitted: str | None = Field(None, pattern=r"^\d{4}-\d{2}-\d{2}$")  # UTC date `submit` scored it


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


TRAINING_LABEL = {"none": "nothing", "myrmb-train": "MyRMB train", "external": "external data"}


BOARD_FORMAT = "myrmb-board/1"


# record -> entry
_ENTRY_KEYS = ("meta", "result", "predictions", "predictions_sha256", "toolkit_version", "submitted")


class BoardEntry(BaseModel):
    """One entry of ``leaderboard.json``: the stored record, its rank, and how its numbers were made."""

    model_config = ConfigDict(extra="forbid")

    task: Literal[tuple(TASKS)]  # type: ignore[valid-type]
    rank: int = Field(ge=1)
    slug: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
    evaluation: Literal["verified"]  # scored by `myrmb submit` from the predictions, never self-reported
    reported_matches: bool | None  # whether meta.reported agrees with the verified criteria; None: none given
    meta: SubmissionMeta
    result: StoredResult
    predictions: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*\.csv$")
    predictions_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    toolkit_version: str
    submitted: str | None = None


class Board(BaseModel):
    """``<board>/leaderboard.json``: every entry, machine-readable (RobustBench-style)."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["myrmb-board/1"]
    dataset_digest: str | None = None  # the one build every entry was scored on
    split: Literal["test"]
    n_boot: int
    criteria: list[str]
    entries: list[BoardEntry]


def reported_matches(rec: dict) -> bool | None:
    """Whether the criteria a submission reports agree with the verified ones (None: it reports none)."""
    reported = rec["meta"].get("reported") or {}
    if not reported:
        return None
    verified = rec["result"]["criteria"]
    return all(abs(v - verified[k]) <= REPORTED_TOLERANCE for k, v in reported.items())


def board_build(recs: list[dict]) -> str | None:
    """The one build (content digest) a board's records were scored on; None for an empty board."""
    digests = sorted({r["meta"]["dataset_digest"] for r in recs})
    return digests[0] if digests else None
