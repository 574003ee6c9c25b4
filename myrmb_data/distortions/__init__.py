"""The distortion suite: five types x five levels, one parameter table, a registry, seeded per sample.

Every distorted image is ``uint8 -> float32 -> uint8``: the distortion runs in float32 (or in the codec,
for JPEG), and the result is clipped to [0, 255], rounded half to even, then cast, in that order.

Randomness (the noise field, the motion direction) comes from a generator seeded by
(dataset seed, type, level, *key) where the key names the sample and view, e.g. ``("high", ref_id, "side")``,
so one distorted image can be regenerated alone, in any process, in any batch.

The table (levels 1 mild but visible .. 5 severe) and its justification are in DATASET_CARD.md, which
prints ``table_markdown()``. Where users train on them: ``transforms`` (a torchvision-style transform
and imagecorruptions' call) and ``albu`` (an albumentations transform).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import simplejpeg

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.images import check_images
from myrmb_data.core.seeding import rng as make_rng

# One image (H, W, 3) uint8, its level's parameters and its own generator -> (image, sampled parameters).
DistortFn = Callable[
    [np.ndarray, Mapping[str, float], np.random.Generator], tuple[np.ndarray, dict[str, float]]
]
# Optional faster path over (N, H, W, 3) with one generator per image; must equal DistortFn image by image.
BatchFn = Callable[
    [np.ndarray, Mapping[str, float], Sequence[np.random.Generator]],
    tuple[np.ndarray, list[dict[str, float]]],
]

JPEG_SUBSAMPLING = "4:2:0"
JPEG_SUBSAMPLING_CODE = "420"  # simplejpeg's name for it
MOTION_ANGLE_RANGE = (0.0, 180.0)  # degrees; a line kernel is symmetric, so this covers every direction
# What a dataset file can hold: a type's name in NAME_BYTES ASCII bytes, levels 1..MAX_LEVEL (0 marks
# the references). ``register_distortion`` refuses a type that does not fit, rather than the file
# truncating its name or ``validate`` refusing its build afterwards.
NAME_BYTES = 8
MAX_LEVEL = 5


@dataclass(frozen=True)
class Distortion:
    """A registered distortion type: its per-image function and its parameter table, one dict per level."""

    name: str
    fn: DistortFn
    levels: tuple[Mapping[str, float], ...]
    description: str = ""
    batch_fn: BatchFn | None = None
    sampled: tuple[str, ...] = ()  # parameters drawn per image (not in the level table), e.g. an angle

    @property
    def param_names(self) -> tuple[str, ...]:
        """Every parameter an image of this type may record: the level table's, then the sampled ones.
        The dataset stores each as ``params/<name>``."""
        return tuple(dict.fromkeys([*(k for lv in self.levels for k in lv), *self.sampled]))

    def params(self, level: int) -> Mapping[str, float]:
        if not (isinstance(level, (int, np.integer)) and 1 <= level <= len(self.levels)):
            raise MyRMBError(f"distortion {self.name!r}: level {level!r} is outside 1..{len(self.levels)}")
        return self.levels[int(level) - 1]


DISTORTIONS: dict[str, Distortion] = {}


def register_distortion(
    name: str,
    fn: DistortFn,
    levels: Sequence[Mapping[str, float]],
    description: str = "",
    replace: bool = False,
    batch_fn: BatchFn | None = None,
    sampled: Sequence[str] = (),
) -> Distortion:
    """Add a distortion type. ``fn(image, params, rng)`` returns the distorted uint8 image and the
    parameters it used (fixed and sampled); ``levels`` holds one parameter dict per level, ``sampled``
    names the parameters it draws per image. A build stores every one of them (``params/<name>``).
    ``batch_fn(images, params, rngs)``, if given, is a faster path that must give the same bytes."""
    if not name or not name.isidentifier() or not name.isascii():
        raise MyRMBError(f"distortion name {name!r} must be a non-empty ASCII identifier")
    if len(name) > NAME_BYTES:
        raise MyRMBError(f"distortion name {name!r} is longer than the {NAME_BYTES} bytes a dataset stores")
    if name in DISTORTIONS and not replace:
        raise MyRMBError(f"distortion {name!r} is already registered (pass replace=True)")
    if not 1 <= len(levels) <= MAX_LEVEL:
        raise MyRMBError(f"distortion {name!r} has {len(levels)} levels; a dataset holds 1 to {MAX_LEVEL}")
    spec = Distortion(name, fn, tuple(dict(lv) for lv in levels), description, batch_fn, tuple(sampled))
    for p in spec.param_names:
        if not p.isidentifier():
            raise MyRMBError(f"distortion {name!r}: parameter name {p!r} must be an identifier")
    DISTORTIONS[name] = spec
    return spec


def get_distortion(name: str) -> Distortion:
    try:
        return DISTORTIONS[name]
    except KeyError:
        raise MyRMBError(f"unknown distortion type {name!r}; valid types: {', '.join(DISTORTIONS)}") from None


# --- primitives on one image ------------------------------------------------------------------------


def to_uint8(x: np.ndarray) -> np.ndarray:
    """The fixed order: clip to [0, 255], round half to even, cast."""
    np.clip(x, 0.0, 255.0, out=x)
    np.rint(x, out=x)
    return x.astype(np.uint8)


def add_gaussian_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Additive white Gaussian noise, ``sigma`` as a fraction of the full range 255, i.i.d. per channel.

    The field comes from OpenCV's ``randn`` (3x faster than numpy's here), seeded from ``rng``; it is
    drawn on a one-channel view because ``randn`` on a 3-channel array fills only the first channel.
    """
    x = np.empty((img.shape[0], img.shape[1] * img.shape[2]), np.float32)
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    cv2.randn(x, 0.0, sigma * 255.0)
    x = x.reshape(img.shape)
    x += img
    return to_uint8(x)


def gaussian_kernel_size(sigma: float) -> int:
    """Odd kernel size covering +-3 sigma."""
    return 2 * math.ceil(3.0 * sigma) + 1


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (OpenCV's kernel, reflect-101 borders); rounded to nearest by OpenCV."""
    k = cv2.getGaussianKernel(gaussian_kernel_size(sigma), sigma)
    return cv2.sepFilter2D(img, -1, k, k, borderType=cv2.BORDER_REFLECT_101)


def motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    """A normalised line kernel through the centre at ``angle_deg`` that covers ``length`` pixels.

    The line is integrated over its length (8 samples per pixel, each given to the pixel it falls in),
    so at 0 degrees a length of L gives L equal weights, and any real length works. The kernel is
    sparse, which OpenCV's ``filter2D`` exploits.
    """
    n = max(1, math.ceil(length * 8))
    t = ((np.arange(n) + 0.5) / n - 0.5) * length
    a = math.radians(angle_deg)
    dx, dy = np.rint(t * math.cos(a)).astype(int), np.rint(-t * math.sin(a)).astype(int)
    r = int(max(np.abs(dx).max(), np.abs(dy).max()))
    k = 2 * r + 1
    ker = np.bincount((dy + r) * k + dx + r, minlength=k * k).reshape(k, k)
    return (ker / n).astype(np.float32)


def motion_blur(img: np.ndarray, length: float, angle_deg: float) -> np.ndarray:
    """Linear motion blur (constant velocity during the exposure)."""
    out = cv2.filter2D(
        img.astype(np.float32), -1, motion_kernel(length, angle_deg), borderType=cv2.BORDER_REFLECT_101
    )
    return to_uint8(out)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """JPEG encode and decode one image with simplejpeg (libjpeg-turbo): baseline, 4:2:0 chroma
    subsampling, accurate integer DCT, and box (non-fancy) chroma upsampling in the decoder."""
    buf = simplejpeg.encode_jpeg(
        img, quality=int(quality), colorspace="RGB", colorsubsampling=JPEG_SUBSAMPLING_CODE, fastdct=False
    )
    return simplejpeg.decode_jpeg(buf, colorspace="RGB", fastdct=False, fastupsample=True)


JPEG_MCU = 16  # pixels: the 4:2:0 coding unit
JPEG_GRID = 8  # images per side of a tiled encode


def jpeg_batch(images: np.ndarray, quality: int) -> np.ndarray:
    """``jpeg`` on each image of (N, H, W, 3), byte for byte, but faster.

    JPEG codes 16x16 units independently, and box chroma upsampling never reads across them, so when H
    and W are multiples of 16, images tiled into one picture code exactly as each image alone. One codec
    call per 8 x 8 tiles saves the per-call set-up that dominates at 128x128 (a square mosaic decodes
    faster than a tall strip).
    """
    n, h, w, c = images.shape
    if h % JPEG_MCU or w % JPEG_MCU:
        return np.stack([jpeg(img, quality) for img in images]) if n else images.copy()
    g = JPEG_GRID
    out = np.empty_like(images)
    for a in range(0, n, g * g):
        part = images[a : a + g * g]
        full, rem = divmod(len(part), g)
        mosaic = np.empty((full + (rem > 0), h, g, w, c), np.uint8)
        grid = mosaic.transpose(0, 2, 1, 3, 4)  # a view: (row, column, h, w, c)
        grid[:full] = part[: full * g].reshape(full, g, h, w, c)
        if rem:
            grid[full, :rem] = part[full * g :]
            grid[full, rem:] = 0  # blank tiles pad the last row
        coded = jpeg(mosaic.reshape(-1, g * w, c), quality).reshape(mosaic.shape).transpose(0, 2, 1, 3, 4)
        dst = out[a : a + len(part)]
        dst[: full * g].reshape(full, g, h, w, c)[...] = coded[:full]
        if rem:
            dst[full * g :] = coded[full, :rem]
    return out


def jpeg_encoder() -> str:
    """The JPEG codec and its settings, for the file attributes."""
    return f"simplejpeg {simplejpeg.__version__} (libjpeg-turbo), quality q, {JPEG_SUBSAMPLING}, baseline"


# --- the five built-in types -------------------------------------------------------------------------


def _agn(img, p, rng):
    return add_gaussian_noise(img, p["noise_sigma"], rng), {"noise_sigma": p["noise_sigma"]}


def _gb(img, p, rng):
    return gaussian_blur(img, p["blur_sigma"]), {"blur_sigma": p["blur_sigma"]}


def _angle(rng: np.random.Generator) -> float:
    return float(rng.uniform(*MOTION_ANGLE_RANGE))


def _mb(img, p, rng):
    angle = _angle(rng)
    return motion_blur(img, p["motion_length"], angle), {
        "motion_length": p["motion_length"],
        "motion_angle": angle,
    }


def _jpeg(img, p, rng):
    return jpeg(img, int(p["jpeg_quality"])), {"jpeg_quality": p["jpeg_quality"]}


def _jpeg_batch(images, p, rngs):
    return jpeg_batch(images, int(p["jpeg_quality"])), [{"jpeg_quality": p["jpeg_quality"]}] * len(images)


def _md_sensor(img, p, rng):
    angle = _angle(rng)
    x = gaussian_blur(img, p["blur_sigma"])
    x = motion_blur(x, p["motion_length"], angle)
    return add_gaussian_noise(x, p["noise_sigma"], rng), {**p, "motion_angle": angle}


def _md(img, p, rng):
    """A camera's chain: optics (defocus), motion during exposure, sensor noise, then compression."""
    x, used = _md_sensor(img, p, rng)
    return jpeg(x, int(p["jpeg_quality"])), used


def _md_batch(images, p, rngs):
    x = np.empty_like(images)
    used = []
    for i, (img, rng) in enumerate(zip(images, rngs)):
        x[i], u = _md_sensor(img, p, rng)
        used.append(u)
    return jpeg_batch(x, int(p["jpeg_quality"])), used


# Levels 1..5 for 128 x 128 images (the justification is in DATASET_CARD.md).
AGN_SIGMA = (0.04, 0.08, 0.12, 0.18, 0.26)  # fraction of 255
GB_SIGMA = (0.6, 1.1, 1.7, 2.3, 3.4)  # pixels
MB_LENGTH = (3.0, 5.0, 9.0, 13.0, 17.0)  # pixels
JPEG_QUALITY = (45, 30, 18, 10, 6)
# md runs all four at reduced strength so that level 5 stays comparable to the single types' level 5.
MD_SCALE = 0.5
MD_JPEG_QUALITY = (70, 50, 35, 22, 12)

register_distortion("agn", _agn, [{"noise_sigma": s} for s in AGN_SIGMA], "additive Gaussian noise")
register_distortion("gb", _gb, [{"blur_sigma": s} for s in GB_SIGMA], "Gaussian blur")
register_distortion(
    "mb", _mb, [{"motion_length": n} for n in MB_LENGTH], "motion blur", sampled=("motion_angle",)
)
register_distortion(
    "jpeg", _jpeg, [{"jpeg_quality": q} for q in JPEG_QUALITY], "JPEG compression", batch_fn=_jpeg_batch
)
register_distortion(
    "md",
    _md,
    [
        {
            "blur_sigma": MD_SCALE * b,
            "motion_length": MD_SCALE * m,
            "noise_sigma": MD_SCALE * s,
            "jpeg_quality": q,
        }
        for b, m, s, q in zip(GB_SIGMA, MB_LENGTH, AGN_SIGMA, MD_JPEG_QUALITY)
    ],
    "multiple: Gaussian blur, motion blur, Gaussian noise, JPEG, in that order",
    batch_fn=_md_batch,
    sampled=("motion_angle",),
)
# the paper's five types, in its order: the paper preset's (a new built-in joins no published build)
PAPER_TYPES = ("agn", "gb", "mb", "jpeg", "md")


# --- the batched API -----------------------------------------------------------------------------------


@dataclass
class DistortedBatch:
    images: np.ndarray  # (N, H, W, 3) uint8
    params: dict[str, np.ndarray]  # name -> (N,) float32, NaN where an image did not use the parameter


class _LazyRng:
    """Stands in for the image's generator and builds it on first use (blur and JPEG never draw)."""

    __slots__ = ("_ids", "_rng")

    def __init__(self, ids: tuple) -> None:
        self._ids = ids
        self._rng: np.random.Generator | None = None

    def __getattr__(self, attr: str):
        if self._rng is None:
            self._rng = make_rng(*self._ids)
        return getattr(self._rng, attr)


def image_rng(seed: int, name: str, level: int, key: Sequence[int | str]) -> np.random.Generator:
    """The generator of one image: seeded by (dataset seed, type, level, *key)."""
    return _LazyRng((seed, "distortion", name, int(level), *key))  # type: ignore[return-value]


def distort(
    images: np.ndarray, name: str, level: int, seed: int, keys: Sequence[Sequence[int | str]]
) -> DistortedBatch:
    """Distort each image of ``images`` (N, H, W, 3) uint8 by type ``name`` at ``level``.

    ``keys[i]`` names image i (for example ``("high", ref_id, "side")``); with ``seed``, it fixes the
    random draws, so the result for an image does not depend on the batch it is in.
    """
    spec = get_distortion(name)
    params = spec.params(level)
    check_images(images)
    if len(keys) != len(images):
        raise MyRMBError(f"distort: {len(images)} images but {len(keys)} keys")
    rngs = [image_rng(seed, name, level, key) for key in keys]
    if spec.batch_fn is not None:
        out, sampled_all = spec.batch_fn(images, params, rngs)
    else:
        out = np.empty_like(images)
        sampled_all = []
        for i, (img, r) in enumerate(zip(images, rngs)):
            res, sampled = spec.fn(img, params, r)
            if res.dtype != np.uint8 or res.shape != img.shape:
                raise MyRMBError(
                    f"distortion {name!r} returned {res.dtype} {res.shape}, expected uint8 {img.shape}"
                )
            out[i] = res
            sampled_all.append(sampled)
    used: dict[str, np.ndarray] = {}
    declared = set(spec.param_names)
    for i, sampled in enumerate(sampled_all):
        for p, v in sampled.items():
            if p not in declared:
                raise MyRMBError(
                    f"distortion {name!r} recorded parameter {p!r}, which it does not declare "
                    f"(levels or sampled: {', '.join(spec.param_names)})"
                )
            if p not in used:
                used[p] = np.full(len(images), np.nan, np.float32)
            used[p][i] = v
    return DistortedBatch(out, used)


def param_names(types: Sequence[str]) -> tuple[str, ...]:
    """The parameters a build of ``types`` stores, in a fixed order (the types' order, then each one's)."""
    return tuple(dict.fromkeys(p for t in types for p in get_distortion(t).param_names))


def table_markdown() -> str:
    """The parameter table as Markdown, for DATASET_CARD.md."""
    names = sorted({p for d in DISTORTIONS.values() for lv in d.levels for p in lv})
    head = "| type | level | " + " | ".join(names) + " |"
    rule = "|" + " --- |" * (len(names) + 2)
    rows = [head, rule]
    for d in DISTORTIONS.values():
        for i, lv in enumerate(d.levels, 1):
            cells = [f"{lv[n]:g}" if n in lv else "" for n in names]
            rows.append(f"| {d.name} | {i} | " + " | ".join(cells) + " |")
    rows.append("")
    rows.append(
        f"`motion_angle` is drawn uniformly in [{MOTION_ANGLE_RANGE[0]:g}, {MOTION_ANGLE_RANGE[1]:g}) "
        f"degrees per image; `md` applies blur, motion, noise, then JPEG. JPEG: {jpeg_encoder()}."
    )
    return "\n".join(rows)
