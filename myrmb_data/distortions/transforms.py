"""MyRMB's distortions where users train: a torchvision-style transform and imagecorruptions' call.

Both run the build's own arithmetic (``distortions``): ``MyRMBDistortion(type, level, seed, key)`` with the
build's seed and key (``(task, ref_id, view)``) gives the stored distorted image byte for byte; without a
seed it draws fresh randomness from torch's generator on every call, as an augmentation does (a LeRobot
``image_transforms`` entry, a ``torchvision.transforms.v2.Compose`` step, an albumentations pipeline
through ``myrmb_data.distortions.albu.AlbuDistortion``).

Images may be torch tensors ((C, H, W) or (N, C, H, W), ``tv_tensors.Image`` kept), PIL images (RGB or L)
or numpy arrays ((H, W), (H, W, C), (C, H, W) or (N, H, W, C)), with 1 or 3 channels, uint8 or float in
[0, 1]; each comes back in its own type, layout and dtype. A float image is quantised to 8 bits first:
the distortions are defined on uint8 images, as the dataset stores them. A 1-channel image is distorted
as grey RGB and returned as its luma.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence

import numpy as np
import torch

from myrmb_data import distortions as D
from myrmb_data.core.errors import MyRMBError, MyRMBTypeError, MyRMBValueError
from myrmb_data.core.seeding import rng as make_rng

# imagecorruptions' names (Hendrycks and Dietterich, ICLR 2019) of the build's types: the same kind of
# distortion, at the paper's five levels (not Hendrycks' severities); the rest have no counterpart here
IMAGECORRUPTIONS_NAMES = {
    "gaussian_noise": "agn",
    "gaussian_blur": "gb",
    "motion_blur": "mb",
    "jpeg_compression": "jpeg",
}
# imagecorruptions' subsets (its ``get_corruption_names``), of which only the names above run here
IMAGECORRUPTIONS_SUBSETS = {
    "noise": ("gaussian_noise", "shot_noise", "impulse_noise"),
    "blur": ("defocus_blur", "glass_blur", "motion_blur", "zoom_blur"),
    "weather": ("snow", "frost", "fog", "brightness"),
    "digital": ("contrast", "elastic_transform", "pixelate", "jpeg_compression"),
    "validation": ("speckle_noise", "gaussian_blur", "spatter", "saturate"),
}
IMAGECORRUPTIONS_ALL = tuple(n for names in IMAGECORRUPTIONS_SUBSETS.values() for n in names)


def get_corruption_names(subset: str = "common") -> list[str]:
    """The distortion names ``corrupt`` takes, as imagecorruptions' ``get_corruption_names``:
    ``"common"`` the build's five, ``"all"`` every registered type (users' included); imagecorruptions'
    subsets (``"noise"``, ``"blur"``, ``"weather"``, ``"digital"``, ``"validation"``) give the names of
    theirs that have a counterpart here (``"blur"``: ``["motion_blur"]``; ``"weather"``: none)."""
    if subset == "common":  # the paper's five, whatever else is registered
        return list(D.PAPER_TYPES)
    if subset == "all":
        return list(D.DISTORTIONS)
    if subset in IMAGECORRUPTIONS_SUBSETS:
        return [n for n in IMAGECORRUPTIONS_SUBSETS[subset] if n in IMAGECORRUPTIONS_NAMES]
    valid = ", ".join(["common", "all", *IMAGECORRUPTIONS_SUBSETS])
    raise MyRMBValueError(f"unknown corruption subset {subset!r}; valid: {valid}")


def _our_name(name: str) -> str:
    """A type of ours for a name of ours or of imagecorruptions'; theirs without a counterpart is refused."""
    if name in IMAGECORRUPTIONS_NAMES:
        return IMAGECORRUPTIONS_NAMES[name]
    if name in IMAGECORRUPTIONS_ALL and name not in D.DISTORTIONS:
        pairs = ", ".join(f"{k} -> {v}" for k, v in IMAGECORRUPTIONS_NAMES.items())
        raise MyRMBValueError(
            f"corrupt: imagecorruptions' {name!r} has no counterpart in MyRMB; theirs that do: {pairs}; "
            f"ours: {', '.join(D.DISTORTIONS)}"
        )
    return name


def _from_0_255(image: object, what: str) -> object:
    """imagecorruptions' range: an integer image, or a float one with values above 1, in 0..255 becomes
    uint8 (its result is uint8, as imagecorruptions returns); anything else passes on unchanged."""
    if not isinstance(image, np.ndarray) or image.dtype == np.uint8 or image.size == 0:
        return image
    if np.issubdtype(image.dtype, np.integer):
        lo, hi = int(image.min()), int(image.max())
    elif np.issubdtype(image.dtype, np.floating) and np.isfinite(image).all() and image.max() > 1:
        lo, hi = float(image.min()), float(image.max())
    else:
        return image
    if lo < 0 or hi > 255:
        raise MyRMBValueError(
            f"{what}: an image must lie in 0..255 (or, if float, in [0, 1]), found {lo:g}..{hi:g}"
        )
    return np.asarray(image).round().astype(np.uint8)


def _as_rgb_uint8(image: np.ndarray, what: str) -> tuple[np.ndarray, tuple]:
    """(N, H, W, 3) uint8 from an (H, W), (H, W, C), (C, H, W) or (N, H, W, C) array with C in {1, 3},
    and what ``_restore`` needs to give the result the input's layout and dtype back."""
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3, 4):
        shape = getattr(image, "shape", None)
        raise MyRMBTypeError(
            f"{what}: expected an image array (H, W[, C]) or (N, H, W, C), got shape {shape}"
        )
    layout = "hw" if image.ndim == 2 else "nhwc" if image.ndim == 4 else "hwc"
    if layout == "hwc" and image.shape[-1] not in (1, 3) and image.shape[0] in (1, 3):
        layout = "chw"  # numpy images are HWC; CHW only where the last axis cannot be channels
    if layout == "hw":
        arr = image[None, ..., None]
    elif layout == "chw":
        arr = image.transpose(1, 2, 0)[None]
    else:
        arr = image[None] if layout == "hwc" else image
    if arr.shape[-1] not in (1, 3):
        raise MyRMBValueError(f"{what}: expected 1 or 3 channels, got shape {image.shape}")
    if 0 in arr.shape:
        raise MyRMBValueError(f"{what}: the image is empty (shape {image.shape})")
    if arr.dtype == np.uint8:
        u8 = arr
    elif np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all():
            raise MyRMBValueError(f"{what}: the float image has NaN or infinite values")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0 or hi > 1:
            raise MyRMBValueError(
                f"{what}: a float image must lie in [0, 1], found {lo:g}..{hi:g} (for 0..255 values, "
                "pass uint8 or divide by 255)"
            )
        u8 = (arr * 255).round().astype(np.uint8)
    else:
        raise MyRMBTypeError(f"{what}: expected uint8 or float images, got {arr.dtype}")
    channels = arr.shape[-1]
    rgb = np.repeat(u8, 3, axis=-1) if channels == 1 else u8
    return np.ascontiguousarray(rgb), (layout, channels, image.dtype)


def _level(value: object, what: str) -> int:
    """A distortion level as an int; a float, a string or a bool is a ``TypeError`` naming ``what``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise MyRMBTypeError(f"{what} must be an int (1..5), or a pair (lo, hi) of ints, got {value!r}")
    return int(value)


def _restore(rgb: np.ndarray, how: tuple) -> np.ndarray:
    layout, channels, dtype = how
    out = rgb
    if channels == 1:  # ITU-R 601 luma, as PIL's convert("L") and OpenCV's RGB2GRAY
        out = (rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).round()
        out = out.clip(0, 255).astype(np.uint8)[..., None]
    if np.issubdtype(dtype, np.floating):
        out = (out.astype(np.float32) / 255).astype(dtype)
    if layout == "hw":
        return out[0, ..., 0]
    if layout == "hwc":
        return out[0]
    if layout == "chw":
        return np.ascontiguousarray(out[0].transpose(2, 0, 1))
    return out


def corrupt(
    image: np.ndarray,
    severity: int = 1,
    corruption_name: str | None = None,
    corruption_number: int = -1,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """One image distorted as the build does, with imagecorruptions' call
    (``corrupt(image, severity=3, corruption_name="gb")``; ``corruption_number`` indexes
    ``get_corruption_names("all")`` when no name is given).

    ``corruption_name`` is one of ours or one of imagecorruptions' that has a counterpart here
    (``IMAGECORRUPTIONS_NAMES``: ``gaussian_noise`` is ``agn``, at our levels). ``image`` is an (H, W)
    or (H, W, C) numpy array, 1 or 3 channels: uint8, float in [0, 1] (the result keeps its dtype), or any
    other integer or float image in 0..255 (the result is uint8, as imagecorruptions returns). ``rng``
    gives the random draws (noise field, motion angle), a fresh generator by default;
    ``distortions.image_rng(seed, name, level, key)`` reproduces a build's image.
    The earlier call ``corrupt(image, name, level, rng)`` still works, with a DeprecationWarning.
    """
    if isinstance(severity, str):  # corrupt(image, type, level, rng): the call before 0.3
        warnings.warn(
            "corrupt(image, type, level, rng) is deprecated; use corrupt(image, severity=level, "
            "corruption_name=type, rng=rng)",
            DeprecationWarning,
            stacklevel=2,
        )
        legacy_rng = rng if isinstance(corruption_number, (int, np.integer)) else corruption_number
        severity, corruption_name, corruption_number, rng = corruption_name, severity, -1, legacy_rng
    if corruption_name is None:
        names = get_corruption_names("all")
        if not 0 <= corruption_number < len(names):
            raise MyRMBError(f"corrupt: give corruption_name, or corruption_number in 0..{len(names) - 1}")
        corruption_name = names[corruption_number]
    spec = D.get_distortion(_our_name(corruption_name))
    params = spec.params(_level(severity, "corrupt: severity"))
    rgb, how = _as_rgb_uint8(_from_0_255(image, "corrupt: image"), "corrupt: image")
    if rgb.shape[0] != 1:
        raise MyRMBError(f"corrupt: one image at a time, got shape {image.shape}")
    out, _ = spec.fn(rgb[0], params, rng if rng is not None else np.random.default_rng())
    return _restore(out[None], how)


class MyRMBDistortion(torch.nn.Module):
    """Distort images as the build does; a torchvision-style transform for any image type (module doc).

    Args:
        type: a registered distortion type (``agn``, ``gb``, ``mb``, ``jpeg``, ``md`` or a user's).
        level: 1 (mild) .. 5 (severe), or a range ``(lo, hi)`` to draw each image's level from.
        seed: None draws fresh randomness on every call from torch's generator (``torch.manual_seed``
            repeats it, a DataLoader worker draws its own); a seed makes the draws reproducible.
        key: with ``seed``, the build's key of the image, ``(task, ref_id, view)``: the output equals the
            dataset's distorted image. With a seed and no key, call i of this transform uses key ``(i,)``
            (image j of a batch: ``(i, j)``); inside a DataLoader worker the key also holds the worker's
            seed (``get_worker_info().seed``, another one per worker and per epoch, fixed by
            ``torch.manual_seed``), so no two workers or epochs repeat a draw.
        p: the probability that an image is distorted at all (the others pass unchanged).
    """

    def __init__(
        self,
        type: str,
        level: int | tuple[int, int] = 3,
        seed: int | None = None,
        key: Sequence[int | str] | None = None,
        p: float = 1.0,
    ) -> None:
        super().__init__()
        spec = D.get_distortion(type)
        if isinstance(level, (tuple, list)) and len(level) == 2:
            lo, hi = (_level(v, "MyRMBDistortion: level") for v in level)
        else:
            lo = hi = _level(level, "MyRMBDistortion: level")
        for v in (lo, hi):
            if not 1 <= v <= len(spec.levels):
                raise MyRMBValueError(
                    f"MyRMBDistortion: level {v} of {type!r} is outside 1..{len(spec.levels)}"
                )
        if lo > hi:
            raise MyRMBValueError(f"MyRMBDistortion: level range ({lo}, {hi}) is empty")
        if isinstance(p, bool) or not isinstance(p, (int, float, np.floating, np.integer)):
            raise MyRMBTypeError(f"MyRMBDistortion: p must be a number in [0, 1], got {p!r}")
        if not 0.0 <= p <= 1.0:
            raise MyRMBValueError(f"MyRMBDistortion: p must be in [0, 1], got {p}")
        if key is not None and (seed is None or lo != hi or p != 1.0):
            raise MyRMBError(
                "MyRMBDistortion: a key names a build's draw: it needs the build's seed, one level and p=1"
            )
        self.type, self.levels, self.seed, self.p = type, (int(lo), int(hi)), seed, float(p)
        self.key = tuple(key) if key is not None else None
        self._calls = itertools.count()

    @property
    def level(self) -> int | tuple[int, int]:
        lo, hi = self.levels
        return lo if lo == hi else self.levels

    def extra_repr(self) -> str:
        return f"type={self.type!r}, level={self.level}, seed={self.seed}, key={self.key}, p={self.p}"

    def forward(self, img):
        from PIL import Image as PILImage

        if isinstance(img, PILImage.Image):
            if img.mode not in ("RGB", "L"):
                raise MyRMBError(f"MyRMBDistortion: expected an RGB or L PIL image, got mode {img.mode}")
            out = self._distort_array(np.asarray(img))
            return PILImage.fromarray(out)  # (H, W) -> L, (H, W, 3) -> RGB
        if isinstance(img, np.ndarray):
            return self._distort_array(img)
        if not isinstance(img, torch.Tensor) or img.ndim not in (3, 4) or img.shape[-3] not in (1, 3):
            shape = getattr(img, "shape", None)
            raise MyRMBError(
                f"MyRMBDistortion: expected a (C, H, W) or (N, C, H, W) tensor with 1 or 3 channels, "
                f"a PIL image or an ndarray, got {type(img).__name__} {shape}"
            )
        if not (img.dtype == torch.uint8 or img.is_floating_point()):
            raise MyRMBError(f"MyRMBDistortion: expected uint8 or float images, got {img.dtype}")
        batch = (img.detach() if img.ndim == 4 else img.detach()[None]).permute(0, 2, 3, 1).cpu()
        nhwc = (batch.float() if img.is_floating_point() else batch).numpy()
        out = torch.from_numpy(self._distort_array(nhwc)).permute(0, 3, 1, 2).to(img.device, img.dtype)
        out = out.contiguous() if img.ndim == 4 else out[0].contiguous()
        from torchvision import tv_tensors

        return tv_tensors.wrap(out, like=img) if isinstance(img, tv_tensors.TVTensor) else out

    def _distort_array(self, image: np.ndarray) -> np.ndarray:
        rgb, how = _as_rgb_uint8(image, "MyRMBDistortion")
        return _restore(self._distort(rgb), how)

    def _keys(self, n: int) -> list[tuple]:
        if self.key is not None:
            return [self.key] if n == 1 else [(*self.key, j) for j in range(n)]
        call = next(self._calls)
        info = torch.utils.data.get_worker_info()
        head = (call,) if info is None else ("worker", int(info.seed), call)
        return [head] if n == 1 else [(*head, j) for j in range(n)]

    def _distort(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> the same, each image drawn its level and whether it is distorted."""
        n = len(images)
        if self.seed is None:  # torch's generator, as torchvision's random transforms draw
            choice, keys = np.random.default_rng(int(torch.randint(0, 2**62, ()).item())), None
        else:
            keys = self._keys(n)
            choice = make_rng(self.seed, "transform-choice", *keys[0])
        levels = choice.integers(self.levels[0], self.levels[1] + 1, n)
        apply = choice.random(n) < self.p if self.p < 1.0 else np.ones(n, bool)
        out = images.copy()
        for lv in np.unique(levels[apply]):
            rows = np.flatnonzero(apply & (levels == lv))
            if keys is None:  # fresh draws: one image at a time, imagecorruptions' call
                for i in rows:
                    out[i] = corrupt(images[i], severity=int(lv), corruption_name=self.type, rng=choice)
            else:
                picked = [keys[i] for i in rows]
                out[rows] = D.distort(images[rows], self.type, int(lv), seed=self.seed, keys=picked).images
        return out
