"""Pretrained weight files of the deep IQA methods: where they live, their checksums, and how to add them.

No weights are downloaded here. A file is looked up, in order, in ``--weights-dir`` (or
``$MYRMB_WEIGHTS``), then in the cache its ecosystem uses: the torch hub cache
``$TORCH_HOME/hub/checkpoints`` (torchvision, piq), ``$TORCH_HOME/hub/pyiqa`` (pyiqa's releases), and
the OpenAI CLIP cache ``~/.cache/clip``. A file is used only if its SHA-256 matches: in full where the
publisher gives one (OpenAI CLIP), or the 8-hex prefix that the canonical file name carries (torchvision,
pyiqa), the check ``torch.hub`` itself makes. A missing or mismatching file stops the method with one line
naming the file and the command that fixes it; there is never a fallback to random weights.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch

from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import file_sha256


@dataclass(frozen=True)
class WeightFile:
    key: str
    filename: str  # the canonical name
    cache: str  # "torch_hub", "pyiqa" or "clip"
    url: str
    sha256: str | None  # full digest, or the published prefix; None: the publisher gives none
    description: str


WEIGHTS: dict[str, WeightFile] = {
    w.key: w
    for w in (
        WeightFile(
            "alexnet",
            "alexnet-owt-7be5be79.pth",
            "torch_hub",
            "https://download.pytorch.org/models/alexnet-owt-7be5be79.pth",
            "7be5be79",
            "torchvision AlexNet, ImageNet (LPIPS alex backbone)",
        ),
        WeightFile(
            "vgg16",
            "vgg16-397923af.pth",
            "torch_hub",
            "https://download.pytorch.org/models/vgg16-397923af.pth",
            "397923af",
            "torchvision VGG16, ImageNet (LPIPS vgg and DISTS backbone)",
        ),
        WeightFile(
            "squeezenet1_1",
            "squeezenet1_1-b8a52dc0.pth",
            "torch_hub",
            "https://download.pytorch.org/models/squeezenet1_1-b8a52dc0.pth",
            "b8a52dc0",
            "torchvision SqueezeNet 1.1, ImageNet (LPIPS squeeze backbone)",
        ),
        WeightFile(
            "dists",
            "dists_weights.pt",
            "torch_hub",
            "https://github.com/photosynthesis-team/piq/releases/download/v0.4.1/dists_weights.pt",
            None,
            "DISTS alpha/beta layer weights, as piq releases them",
        ),
        WeightFile(
            "clip_rn50",
            "RN50.pt",
            "clip",
            "https://openaipublic.azureedge.net/clip/models/"
            "afeb0e10f9e5a86da6080e35cf09123aca3b358a0c3e3b6c78a7b63bc04b6762/RN50.pt",
            "afeb0e10f9e5a86da6080e35cf09123aca3b358a0c3e3b6c78a7b63bc04b6762",
            "OpenAI CLIP ResNet-50 (CLIP-IQA+ backbone)",
        ),
        WeightFile(
            "clipiqa_plus_prompts",
            "CLIP-IQA+_learned_prompts-603f3273.pth",
            "pyiqa",
            "https://github.com/chaofengc/IQA-PyTorch/releases/download/v0.1-weights/"
            "CLIP-IQA+_learned_prompts-603f3273.pth",
            "603f3273",
            "CLIP-IQA+ learned prompt context, as pyiqa releases it",
        ),
    )
}


def cache_dirs() -> dict[str, Path]:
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


def checksum_ok(w: WeightFile, path: Path) -> bool | None:
    """True or False; None where the publisher gives no checksum."""
    if w.sha256 is None:
        return None
    return file_sha256(path).startswith(w.sha256)


def locate(key: str, weights_dir: Path | None = None) -> Path:
    """The verified path of weight file ``key``, or a MyRMBError saying what is missing and how to fix it."""
    w = WEIGHTS[key]
    for path in search_path(w, weights_dir):
        if path.is_file():
            if checksum_ok(w, path) is False:
                raise MyRMBError(
                    f"{path}: SHA-256 does not match {w.sha256} ({w.description}); replace it with "
                    f"the file from {w.url}"
                )
            return path
    where = ", ".join(str(p.parent) for p in search_path(w, weights_dir))
    raise MyRMBError(
        f"missing weight file {w.filename} ({w.description}); download {w.url} and run "
        f"`myrmb weights import FILE` (looked in {where})"
    )


def status(weights_dir: Path | None = None) -> list[dict]:
    rows = []
    for w in WEIGHTS.values():
        found, state = None, "missing"
        for path in search_path(w, weights_dir):
            if path.is_file():
                found = path
                ok = checksum_ok(w, path)
                state = {True: "ok", False: "checksum mismatch", None: "present (no published checksum)"}[ok]
                break
        rows.append(
            {
                "key": w.key,
                "file": w.filename,
                "sha256": w.sha256,
                "state": state,
                "path": str(found or search_path(w, weights_dir)[-1]),
                "description": w.description,
            }
        )
    return rows


def import_files(paths: list[Path], weights_dir: Path | None = None) -> list[tuple[Path, Path]]:
    """Verify files downloaded elsewhere and copy each to its cache under its canonical name."""
    by_name = {w.filename: w for w in WEIGHTS.values()}
    done = []
    for src in map(Path, paths):
        if not src.is_file():
            raise MyRMBError(f"{src}: no such file")
        w = by_name.get(src.name)
        if w is None:
            digest = file_sha256(src)
            w = next((x for x in WEIGHTS.values() if x.sha256 and digest.startswith(x.sha256)), None)
        if w is None:
            raise MyRMBError(f"{src}: not a known weight file (known: {', '.join(sorted(by_name))})")
        if checksum_ok(w, src) is False:
            raise MyRMBError(f"{src}: SHA-256 does not match {w.sha256} expected for {w.filename}")
        dest_dir = Path(weights_dir) if weights_dir else cache_dirs()[w.cache]
        dest_dir.mkdir(parents=True, exist_ok=True)
        dest = dest_dir / w.filename
        tmp = dest.with_name(dest.name + ".partial")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dest)
        done.append((src, dest))
    return done
