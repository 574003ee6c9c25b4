"""Pretrained weight files of the deep IQA methods: where they live, their checksums, and how to add them.

No weights are downloaded here. A file is looked up, in order, in ``--weights-dir`` (or
``$MYRMB_WEIGHTS``), then in the cache its ecosystem uses: the torch hub cache
``$TORCH_HOME/hub/checkpoints`` (torchvision, piq), ``$TORCH_HOME/hub/pyiqa`` (pyiqa's releases), and
the OpenAI CLIP cache ``~/.cache/clip``. A file is used only if its SHA-256 matches: in full where the
publisher's value is known (OpenAI CLIP, torchvision's VGG16), or the 8-hex prefix that the canonical file
name carries (torchvision, pyiqa), the check ``torch.hub`` itself makes. ``myrmb weights import`` also pins
the file's full SHA-256 in ``myrmb-weights.sha256.json`` beside it, and every use checks the file against
that pin, so a file swapped after import is caught; a file with no published checksum (piq's DISTS
weights) is used only once imported. A missing or mismatching file stops the method with one line naming
the file and the command that fixes it; there is never a fallback to random weights.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import (
    atomic_target,
    check_folder,
    file_sha256,
    make_folder,
    read_json,
    require_file,
)
from myrmb_data.iqa.base import WeightFile

# Every weight file a registered method loads (the built-ins' are declared with them, ``iqa.builtins``).
WEIGHTS: dict[str, WeightFile] = {}


def register_weight_file(w: WeightFile) -> WeightFile:
    """Make a weight file known (``weights status``, ``weights import``, ``locate``): a method brings its
    own (``Method.weight_files``); a key already known with other facts is refused."""
    if WEIGHTS.get(w.key, w) != w:
        raise MyRMBError(f"weight file {w.key!r} is already registered with other facts")
    if any(o.filename == w.filename and o.key != w.key for o in WEIGHTS.values()):
        raise MyRMBError(f"weight file {w.filename!r} is already registered under another key")
    WEIGHTS[w.key] = w
    return w


def cache_dirs() -> dict[str, Path]:
    import torch  # here: listing what a method needs should not load torch

    hub = Path(torch.hub.get_dir())  # honours $TORCH_HOME
    clip = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "clip"
    return {"torch_hub": hub / "checkpoints", "pyiqa": hub / "pyiqa", "clip": clip}


def search_path(w: WeightFile, weights_dir: Path | None = None) -> list[Path]:
    dirs = []
    extra = weights_dir or os.environ.get("MYRMB_WEIGHTS")
    if extra:
        dirs.append(Path(extra))
    dirs.append(cache_dirs()[w.cache])
    return [d / w.filename for d in dirs]


PINS = "myrmb-weights.sha256.json"  # beside the files: filename -> full SHA-256 recorded at import


def _pins(folder: Path) -> dict[str, str]:
    path = folder / PINS
    if not path.is_file():
        return {}
    try:
        pins = read_json(path, "checksum record")
    except MyRMBError:
        raise MyRMBError(f"{path}: damaged checksum record; re-import the weight files") from None
    if not isinstance(pins, dict):
        raise MyRMBError(f"{path}: damaged checksum record; re-import the weight files")
    return pins


def record_pin(folder: Path, filename: str, digest: str) -> None:
    pins = {**_pins(folder), filename: digest}
    with atomic_target(folder / PINS, force=True) as tmp:
        tmp.write_text(json.dumps(pins, indent=1, sort_keys=True) + "\n")


def checksum_ok(w: WeightFile, path: Path, digest: str | None = None) -> bool | None:
    """True or False against the published checksum (in full, or its prefix); None where none is."""
    if w.sha256 is None:
        return None
    digest = digest or file_sha256(path)
    return digest == w.sha256 if len(w.sha256) == 64 else digest.startswith(w.sha256)


def file_state(w: WeightFile, path: Path) -> str:
    """``ok``, or why the file at ``path`` must not be used."""
    digest = file_sha256(path)
    if checksum_ok(w, path, digest) is False:
        return "checksum mismatch"
    pinned = _pins(path.parent).get(w.filename)
    if pinned is None:
        return "ok" if w.sha256 is not None else "not imported (no published checksum)"
    return "ok" if pinned == digest else "changed since import"


def locate(key: str, weights_dir: Path | None = None) -> Path:
    """The verified path of weight file ``key``, or a MyRMBError saying what is missing and how to fix it."""
    w = WEIGHTS[key]
    for path in search_path(w, weights_dir):
        if path.is_file():
            state = file_state(w, path)
            if state == "ok":
                return path
            fix = {
                "checksum mismatch": f"its SHA-256 does not match {w.sha256}; replace it with the file "
                f"from {w.url}",
                "not imported (no published checksum)": "its publisher gives no checksum; install it with "
                "`myrmb weights import FILE`, which records its SHA-256",
                "changed since import": f"its SHA-256 differs from the one recorded in {path.parent / PINS} "
                "when it was imported; import it again",
            }[state]
            raise MyRMBError(f"{path}: {fix} ({w.description})")
    where = ", ".join(str(p.parent) for p in search_path(w, weights_dir))
    raise MyRMBError(
        f"missing weight file {w.filename} ({w.description}); download {w.url} and run "
        f"`myrmb weights import FILE` (looked in {where})"
    )


USABLE = ("ok",)  # states of ``status`` a method can use


def status(weights_dir: Path | None = None) -> list[dict]:
    rows = []
    for w in WEIGHTS.values():
        found, state = None, "missing"
        for path in search_path(w, weights_dir):
            if path.is_file():
                found, state = path, file_state(w, path)
                break
        rows.append(
            {
                "key": w.key,
                "file": w.filename,
                "sha256": w.sha256,
                "url": w.url,
                "state": state,
                "path": str(found or search_path(w, weights_dir)[-1]),
                "description": w.description,
            }
        )
    return rows


def _check_content(w: WeightFile, src: Path) -> None:
    """A file whose publisher gives no checksum must at least be the tensors its method reads."""
    import torch

    try:
        state = torch.load(src, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds (UnpicklingError, RuntimeError, EOFError, ...)
        raise MyRMBError(
            f"{src}: not a PyTorch weight file ({type(exc).__name__}); expected {w.url}"
        ) from None
    if not isinstance(state, dict) or not all(
        isinstance(state.get(k), torch.Tensor) and tuple(state[k].shape) == shape for k, shape in w.tensors
    ):
        want = ", ".join(f"{k} {shape}" for k, shape in w.tensors)
        raise MyRMBError(f"{src}: does not hold the tensors of {w.filename} ({want}); expected {w.url}")


def import_files(paths: list[Path], weights_dir: Path | None = None) -> list[tuple[Path, Path]]:
    """Verify files downloaded elsewhere and copy each to its cache under its canonical name. Every file
    and every destination folder is checked before the first is copied."""
    by_name = {w.filename: w for w in WEIGHTS.values()}
    plan = []
    for src in map(Path, paths):
        require_file(src)
        w = by_name.get(src.name)
        if w is None:
            digest = file_sha256(src)
            w = next((x for x in WEIGHTS.values() if x.sha256 and digest.startswith(x.sha256)), None)
        if w is None:
            raise MyRMBError(f"{src}: not a known weight file (known: {', '.join(sorted(by_name))})")
        dest_dir = Path(weights_dir) if weights_dir else cache_dirs()[w.cache]
        check_folder(dest_dir, [], force=True, create=False)  # every destination before any checksum
        plan.append((src, w, dest_dir))
    for src, w, _ in plan:
        if checksum_ok(w, src) is False:
            raise MyRMBError(f"{src}: SHA-256 does not match {w.sha256} expected for {w.filename}")
        if w.tensors:
            _check_content(w, src)
    done = []
    for src, w, dest_dir in plan:
        make_folder(dest_dir)
        dest = dest_dir / w.filename
        with atomic_target(dest, force=True, inputs=[src]) as tmp:
            shutil.copyfile(src, tmp)
        record_pin(dest_dir, w.filename, file_sha256(dest))
        done.append((src, dest))
    return done
