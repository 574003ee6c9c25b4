"""HDF5 image compression for per-sample reads: gzip (levels 1 and 4) against lzf and no compression.

Writes the same N views (the dataset's mix: references and all five distortion types), one per chunk,
then reads them back one at a time in random order, and prints size, write speed, random-read speed,
and whether two writes of the same data give the same bytes.

    python benchmarks/store.py [--samples 900]
"""

from __future__ import annotations

import argparse
import filecmp
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from myrmb_data import distortions as D
from myrmb_data.sources import get_source


def write(path: Path, imgs: np.ndarray, kw: dict) -> float:
    t = time.perf_counter()
    with h5py.File(path, "w") as f:
        ds = f.create_dataset(
            "x", shape=imgs.shape, dtype=np.uint8, chunks=(1, *imgs.shape[1:]), track_times=False, **kw
        )
        for i in range(len(imgs)):
            ds[i] = imgs[i]
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=900)
    args = ap.parse_args()
    refs = get_source("synthetic").references("high", range(args.samples // 6 + 1), 0, workers=2)
    base = refs.arrays["images/side"]
    parts = [base] + [
        D.distort(base, n, 3, 0, [("b", i, "side") for i in range(len(base))]).images for n in D.PAPER_TYPES
    ]
    imgs = np.concatenate(parts)[: args.samples]
    order = np.random.default_rng(0).permutation(len(imgs))
    with tempfile.TemporaryDirectory() as tmp:
        for label, kw in (
            ("none", {}),
            ("lzf", {"compression": "lzf"}),
            ("gzip-1", {"compression": "gzip", "compression_opts": 1}),
            ("gzip-4", {"compression": "gzip", "compression_opts": 4}),
        ):
            a, b = Path(tmp) / f"{label}-a.h5", Path(tmp) / f"{label}-b.h5"
            wt = write(a, imgs, kw)
            write(b, imgs, kw)
            same = filecmp.cmp(a, b, shallow=False)
            with h5py.File(a) as f:
                ds = f["x"]
                t = time.perf_counter()
                for i in order:
                    ds[int(i)]
                rt = time.perf_counter() - t
            print(
                f"store {label:<7} size {a.stat().st_size / imgs.nbytes:5.2f} of raw  "
                f"write {len(imgs) / wt:7.0f} img/s  random read {len(imgs) / rt:7.0f} img/s  "
                f"byte-identical rewrite {'yes' if same else 'NO'}"
            )


if __name__ == "__main__":
    main()
