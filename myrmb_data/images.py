"""The one check of an image batch the toolkit's functions take: (N, H, W, 3) uint8 RGB."""

from __future__ import annotations

import numpy as np

from myrmb_data.errors import MyRMBError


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
