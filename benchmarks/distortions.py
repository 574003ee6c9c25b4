"""Distortion speed: this suite against albumentations and imagecorruptions on the same 128x128 images.

Goals (issue 3): at least 1.0x albumentations on every type, at least 3x imagecorruptions, and the full
139,400 images of a default build (29,800 x 3 + 25,000 x 2 views) distorted in under 60 s on 2 cores.

    pip install albumentations        # benchmark-only peers, never runtime dependencies
    pip install --no-deps imagecorruptions  # it asks for opencv-python, which clashes with headless
    python benchmarks/distortions.py [--images 512] [--repeats 3] [--workers 2] [--skip-full]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import types
from concurrent.futures import ProcessPoolExecutor
from importlib import resources

import numpy as np

from myrmb_data import distortions as D
from myrmb_data.sources import get_source

LEVEL = 3
N_FULL = 29_800 * 3 + 25_000 * 2


def _best(fn, repeats: int) -> float:
    fn()  # warm-up
    return min(_timed(fn) for _ in range(repeats))


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _ours(name: str, imgs: np.ndarray):
    keys = [("bench", i, "side") for i in range(len(imgs))]
    return lambda: D.distort(imgs, name, LEVEL, 0, keys)


def _albumentations(name: str, imgs: np.ndarray):
    import albumentations as A

    p = D.get_distortion(name).params(LEVEL)
    if name == "agn":
        t = A.GaussNoise(std_range=(p["noise_sigma"], p["noise_sigma"]), mean_range=(0, 0), p=1.0)
    elif name == "gb":
        k = D.gaussian_kernel_size(p["blur_sigma"])
        t = A.GaussianBlur(blur_limit=(k, k), sigma_limit=(p["blur_sigma"], p["blur_sigma"]), p=1.0)
    elif name == "mb":
        k = int(p["motion_length"]) | 1
        t = A.MotionBlur(blur_limit=(k, k), p=1.0)
    elif name == "jpeg":
        q = int(p["jpeg_quality"])
        t = A.ImageCompression(quality_range=(q, q), p=1.0)
    else:
        return None
    t.set_random_seed(0)
    return lambda: [t(image=img)["image"] for img in imgs]


def _imagecorruptions(name: str, imgs: np.ndarray):
    corr = {"agn": "gaussian_noise", "mb": "motion_blur", "jpeg": "jpeg_compression"}.get(name)
    if corr is None:
        return None
    if "pkg_resources" not in sys.modules:
        try:
            import pkg_resources  # noqa: F401
        except ImportError:  # setuptools >= 81 dropped it; imagecorruptions only uses resource_filename
            shim = types.ModuleType("pkg_resources")
            shim.resource_filename = lambda pkg, name: str(resources.files(pkg).joinpath(name))
            sys.modules["pkg_resources"] = shim
    from imagecorruptions import corrupt

    return lambda: [corrupt(img, corruption_name=corr, severity=LEVEL) for img in imgs]


def _full_chunk(args):
    imgs, start, count = args
    n = len(imgs)
    done = 0
    i = start
    while done < count:
        m = min(256, count - done)
        idx = (np.arange(i, i + m)) % n
        name = D.PAPER_TYPES[(i // 256) % 5]
        level = 1 + (i // 1280) % 5
        D.distort(imgs[idx], name, level, 0, [("full", int(j), "v") for j in range(i, i + m)])
        done += m
        i += m
    return done


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--skip-full", action="store_true")
    args = ap.parse_args()
    batch = get_source("synthetic").references("high", range(args.images // 3 + 1), 0, workers=args.workers)
    imgs = np.concatenate([batch.arrays[f"images/{v}"] for v in batch.spec.views])[: args.images]
    n = len(imgs)
    print(f"{n} images of 128x128, level {LEVEL}, best of {args.repeats}, one process")
    for name in D.PAPER_TYPES:
        ours = n / _best(_ours(name, imgs), args.repeats)
        line = f"distort {name:<5} ours {ours:8.0f} img/s"
        for peer, make in (("albumentations", _albumentations), ("imagecorruptions", _imagecorruptions)):
            try:
                fn = make(name, imgs)
            except ImportError:
                line += f"  {peer} not installed"
                continue
            if fn is None:
                continue
            other = n / _best(fn, args.repeats)
            line += f"  {peer} {other:8.0f} img/s  ratio {ours / other:5.2f}"
        print(line)
    if args.skip_full:
        return
    per = -(-N_FULL // args.workers)
    t = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [(imgs, w * per, min(per, N_FULL - w * per)) for w in range(args.workers)]
        total = sum(pool.map(_full_chunk, jobs))
    dt = time.perf_counter() - t
    print(
        f"distort full build  {total} images  {dt:6.1f} s  {total / dt:8.0f} img/s  "
        f"workers={args.workers}  (goal < 60 s)"
    )


if __name__ == "__main__":
    main()
