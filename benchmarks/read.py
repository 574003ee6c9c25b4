"""Random-access reading of high-level samples through MyRMBDataset and a DataLoader with 2 workers.

Goal (issue 4): at least 3,000 samples/s. The peer, in the same run, is the plain h5py approach of
reading every field of a sample from the file per item (no column caching).

    python benchmarks/read.py myrmb.h5 [--samples 6000] [--batch 64]
"""

from __future__ import annotations

import argparse
import time

import h5py
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from myrmb_data.store.dataset import MyRMBDataset


class NaiveDataset(Dataset):
    def __init__(self, path, keys):
        self.path, self.keys, self.f = path, keys, None
        with h5py.File(path) as f:
            self.n = len(f["high"]["z"])

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if self.f is None:
            self.f = h5py.File(self.path)
        g = self.f["high"]
        return {k: torch.from_numpy(np.asarray(g[k][i])) for k in self.keys}


def _rate(ds, n, batch) -> float:
    sampler = torch.utils.data.RandomSampler(ds, num_samples=n, generator=torch.Generator().manual_seed(0))
    loader = DataLoader(ds, batch_size=batch, sampler=sampler, num_workers=2, persistent_workers=False)
    t = time.perf_counter()
    seen = 0
    for b in loader:
        seen += len(b["z"])
    return seen / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()
    ours = MyRMBDataset(args.dataset, "high", split=None)
    keys = tuple(k for k in ours.keys if k not in ("sample_id", "distortion"))
    ours.keys = keys
    naive = NaiveDataset(args.dataset, keys)
    _rate(ours, 256, args.batch)  # warm the page cache
    r_ours = _rate(ours, args.samples, args.batch)
    r_naive = _rate(naive, args.samples, args.batch)
    print(
        f"read high MyRMBDataset  {r_ours:7.0f} samples/s  per-field h5py {r_naive:7.0f} samples/s  "
        f"ratio {r_ours / r_naive:5.2f}  (goal >= 3000 samples/s, 2 workers)"
    )


if __name__ == "__main__":
    main()
