"""Weight-free full-reference metrics on uint8 RGB images, computed with OpenCV on the CPU.

Both take ``ref`` (H, W, 3) or (N, H, W, 3) and ``dist`` (N, H, W, 3), uint8, data range 255, and
return one float64 score per distorted image.
"""

from __future__ import annotations

import cv2
import numpy as np

from myrmb_data.core.images import check_images

SSIM_WINDOW, SSIM_SIGMA, SSIM_K1, SSIM_K2 = 11, 1.5, 0.01, 0.03
_GAUSS = cv2.getGaussianKernel(SSIM_WINDOW, SSIM_SIGMA).astype(np.float32)


def _pairs(ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
    check_images(dist, "dist")
    if ref.ndim == 3:
        ref = ref[None]
    check_images(ref, "ref")
    if ref.shape[1:] != dist.shape[1:] or len(ref) not in (1, len(dist)):
        raise ValueError(f"ref {ref.shape} and dist {dist.shape} do not pair up")
    return ref


def psnr(ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Peak signal-to-noise ratio in dB over all pixels and channels: 10 log10(255^2 / MSE).

    Identical images give +inf. Range (0, inf], higher is better.
    """
    ref = _pairs(ref, dist)
    diff = dist.astype(np.float64) - ref.astype(np.float64)
    mse = np.mean(diff.reshape(len(dist), -1) ** 2, axis=1)
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(255.0**2 / mse)


def _blur(x: np.ndarray) -> np.ndarray:
    return cv2.sepFilter2D(x, -1, _GAUSS, _GAUSS, borderType=cv2.BORDER_REFLECT_101)


def _moments(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = img.astype(np.float32) * np.float32(1 / 255)
    mu = _blur(x)
    return x, mu, _blur(x * x) - mu * mu


def ssim(ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Structural similarity (Wang, Bovik, Sheikh, Simoncelli, IEEE TIP 13(4), 2004).

    The variant of the paper's reference code and of piq's default at this size: an 11x11 Gaussian window
    (sigma 1.5), K1 = 0.01, K2 = 0.03, data range 255 (computed on [0, 1]), each RGB channel separately,
    the SSIM map averaged over the valid region (where the whole window lies inside the image) and then
    over the channels; no down-sampling (the paper's rule gives a factor of 1 below 384 px). It agrees with
    ``piq.ssim(downsample=True)`` and with scikit-image's ``structural_similarity(gaussian_weights=True,
    sigma=1.5, use_sample_covariance=False, data_range=255, channel_axis=-1)`` to 1e-4 (tests check both).
    Range [-1, 1], higher is better.
    """
    ref = _pairs(ref, dist)
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    r = SSIM_WINDOW // 2
    out = np.empty(len(dist))
    cached = _moments(ref[0]) if len(ref) == 1 else None
    for i, d in enumerate(dist):
        x, mx, sxx = cached if cached is not None else _moments(ref[i])
        y, my, syy = _moments(d)
        sxy = _blur(x * y) - mx * my
        num = (2 * mx * my + c1) * (2 * sxy + c2)
        den = (mx * mx + my * my + c1) * (sxx + syy + c2)
        out[i] = float(np.mean((num / den)[r:-r, r:-r], dtype=np.float64))
    return out


class PairScorer:
    """A full-reference method over a function of this module (``psnr``, ``ssim``), by name."""

    def __init__(self, fn: str) -> None:
        self.fn = {"psnr": psnr, "ssim": ssim}[fn]

    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        return self.fn(ref, dist)
