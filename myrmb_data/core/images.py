"""The image batch the toolkit's functions take, (N, H, W, 3) uint8 RGB: its one check, and its one
conversion to the (N, 3, H, W) float tensors in [0, 1] that the IQA networks take."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from myrmb_data.core.errors import MyRMBError

if TYPE_CHECKING:
    import torch


def check_images(images: np.ndarray, what: str = "images") -> np.ndarray:
    """``images`` unchanged if it is a uint8 (N, H, W, 3) array; else one MyRMBError naming ``what``."""
    if (
        not isinstance(images, np.ndarray)
        or images.dtype != np.uint8
        or images.ndim != 4
        or images.shape[-1] != 3
    ):
        shape = getattr(images, "shape", None)
        dtype = getattr(images, "dtype", type(images).__name__)
        raise MyRMBError(
            f"{what}: expected a uint8 array of shape (N, H, W, 3), got shape {shape} dtype {dtype}"
        )
    return images


def to_unit(images: np.ndarray, device: str = "cpu") -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32 in [0, 1], on ``device``."""
    import torch  # this module is imported where torch is not needed

    return torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float().div_(255.0)
