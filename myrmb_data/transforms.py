"""MyRMB's distortions where users train: a torchvision-style transform and an imagecorruptions-style call.

Both run the build's own arithmetic (``distortions``): ``MyRMBDistortion(type, level, seed, key)`` with the
build's seed and key (``(task, ref_id, view)``) gives the stored distorted image byte for byte; without a
seed it draws fresh randomness on every call, as an augmentation does (a LeRobot ``image_transforms``
entry, a ``torchvision.transforms.Compose`` step).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import torch

from myrmb_data import distortions as D
from myrmb_data.errors import MyRMBError
from myrmb_data.images import check_images


def corrupt(image: np.ndarray, type: str, level: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """One (H, W, 3) uint8 RGB image distorted by ``type`` at ``level`` (1..5), imagecorruptions' call
    shape (``corrupt(image, corruption_name=..., severity=...)``); ``rng`` gives the random draws
    (noise field, motion angle), a fresh generator by default."""
    spec = D.get_distortion(type)
    params = spec.params(level)
    check_images(image[None] if isinstance(image, np.ndarray) else image, "corrupt: image")
    out, _ = spec.fn(image, params, rng if rng is not None else np.random.default_rng())
    return out


class MyRMBDistortion(torch.nn.Module):
    """Distort (C, H, W) or (N, C, H, W) RGB tensors, uint8 or float in [0, 1], as the build does.

    A float input is quantised to 8 bits first (the distortions are defined on uint8 images, and the
    dataset stores uint8), and comes back as float in [0, 1] of the same dtype.

    Args:
        type: a registered distortion type (``agn``, ``gb``, ``mb``, ``jpeg``, ``md`` or a user's).
        level: 1 (mild) .. 5 (severe).
        seed: None draws fresh randomness on every call; a seed makes the draws reproducible.
        key: with ``seed``, the build's key of the image, ``(task, ref_id, view)``: the output equals the
            dataset's distorted image. With a seed and no key, call i of this transform uses key ``(i,)``
            (image j of a batch: ``(i, j)``).
    """

    def __init__(
        self, type: str, level: int, seed: int | None = None, key: Sequence[int | str] | None = None
    ) -> None:
        super().__init__()
        D.get_distortion(type).params(level)  # an unknown type or level is refused here
        if key is not None and seed is None:
            raise MyRMBError("MyRMBDistortion: a key names a build's draw and needs the build's seed")
        self.type, self.level, self.seed = type, int(level), seed
        self.key = tuple(key) if key is not None else None
        self._calls = itertools.count()

    def extra_repr(self) -> str:
        return f"type={self.type!r}, level={self.level}, seed={self.seed}, key={self.key}"

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        if not isinstance(img, torch.Tensor) or img.ndim not in (3, 4) or img.shape[-3] != 3:
            shape = getattr(img, "shape", None)
            raise MyRMBError(f"MyRMBDistortion: expected a (C, H, W) or (N, C, H, W) RGB tensor, got {shape}")
        batch = img if img.ndim == 4 else img[None]
        if batch.dtype == torch.uint8:
            u8 = batch
        elif batch.is_floating_point():
            u8 = (batch.detach().float().clamp(0, 1) * 255).round().to(torch.uint8)
        else:
            raise MyRMBError(f"MyRMBDistortion: expected uint8 or float images, got {batch.dtype}")
        hwc = np.ascontiguousarray(u8.permute(0, 2, 3, 1).cpu().numpy())
        out = self._distort(hwc)
        res = torch.from_numpy(out).permute(0, 3, 1, 2).to(img.device)
        res = (res.float() / 255).to(img.dtype) if img.is_floating_point() else res.contiguous()
        return res if img.ndim == 4 else res[0]

    def _distort(self, images: np.ndarray) -> np.ndarray:
        if self.seed is None:
            return np.stack([corrupt(x, self.type, self.level) for x in images])
        if self.key is not None:
            keys = [self.key] if len(images) == 1 else [(*self.key, j) for j in range(len(images))]
        else:
            call = next(self._calls)
            keys = [(call,)] if len(images) == 1 else [(call, j) for j in range(len(images))]
        return D.distort(images, self.type, self.level, seed=self.seed, keys=keys).images
