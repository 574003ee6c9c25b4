"""One door for every checkpoint the toolkit writes: reference policies, IQA models and their resume
state, decision models.

A checkpoint is a ``torch.save`` dict of tensors and plain types whose ``info_json`` is a JSON record
with a ``format`` tag (``myrmb-reference-policy/2``, ``myrmb-iqa/1``, ...). It is written atomically
(``fileio.atomic_target``), read with ``torch.load(weights_only=True)`` so that nothing is unpickled, and
identified by its SHA-256. A missing, damaged, foreign or other-format file, or one whose weights do not
fit the model, is one line naming it; the refusals that depend on what a checkpoint holds (another task,
model or schema) stay with its owner.
"""

from __future__ import annotations

import json
import pickle
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import torch

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, file_sha256, require_file

T = TypeVar("T")


def save(path: Path, info: dict, tensors: dict, *, force: bool = True) -> str:
    """Write ``{"info_json": json(info), **tensors}`` atomically; returns the file's SHA-256."""
    payload = {"info_json": json.dumps(info, sort_keys=True), **tensors}
    # through a file object: torch.save names the archive inside after a path it is given, and the
    # temporary file's name is random, which would make the bytes (and the SHA-256) differ per run
    with atomic_target(Path(path), force) as tmp, open(tmp, "wb") as fh:
        torch.save(payload, fh)
    return file_sha256(path)


def read(path: Path, fmt: str, what: str, keys: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """(info, payload) of a checkpoint of format ``fmt`` holding ``keys``; ``what`` names the kind in
    the one-line refusal (e.g. "IQA" -> "not a MyRMB IQA checkpoint")."""
    path = require_file(path, "checkpoint")
    try:
        with warnings.catch_warnings():  # torch warns about a foreign pickle's protocol before refusing it
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(payload, dict) or "info_json" not in payload:
            raise KeyError("info_json")
        info = json.loads(payload["info_json"])
        missing = [k for k in keys if k not in payload]
        if missing:
            raise KeyError(", ".join(missing))
    except Exception as exc:  # a damaged, truncated or foreign file
        raise MyRMBError(f"{path}: not a MyRMB {what} checkpoint ({_why(exc)})") from None
    if not isinstance(info, dict) or info.get("format") != fmt:
        got = info.get("format") if isinstance(info, dict) else None
        raise MyRMBError(f"{path}: checkpoint format {got!r}, expected {fmt!r}")
    return info, payload


def _why(exc: Exception) -> str:
    """What a failed ``read`` says about the file: torch's own message on a file that is no archive
    of tensors is advice to unpickle it (``weights_only=False``), which is the wrong advice here."""
    if isinstance(exc, EOFError):
        return "empty or truncated"
    if isinstance(exc, RuntimeError) and "zip archive" in str(exc):
        return "a damaged or truncated torch archive"
    if isinstance(exc, pickle.UnpicklingError):
        return "not a torch.save file of tensors and plain values"
    if isinstance(exc, KeyError):
        return f"no {exc.args[0] if exc.args else 'info_json'} in it"
    msg = " ".join(str(exc).split())[:160]
    return f"{type(exc).__name__}: {msg}"


def recorded_config(path: Path, what: str, make: Callable[[], T]) -> T:
    """``make()`` (the model config built from a checkpoint's ``info["config"]``), turning a record this
    toolkit cannot build (an unknown field, a wrong type or value) into the one-line refusal."""
    try:
        return make()
    except (TypeError, ValueError, KeyError, MyRMBError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise MyRMBError(
            f"{path}: its recorded {what} model is not one this toolkit builds ({msg})"
        ) from None


def load_weights(path: Path, what: str, load: Callable[[], T]) -> T:
    """``load()`` (a ``load_state_dict`` of weights read from ``path``), turning the mismatch of a file
    that passed ``read`` but was written for another architecture into the one-line refusal."""
    try:
        return load()
    except (RuntimeError, KeyError, ValueError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise MyRMBError(f"{path}: its weights do not fit this toolkit's {what} model ({msg})") from None
