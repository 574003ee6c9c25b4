"""The reference bootstrap of ``eval-iqa`` (``criteria.bootstrap``): its batched form against the same
resamples scored one by one with scipy, at a tiny build's test split and the default build's.

    python benchmarks/bootstrap.py [--draws 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import stats

from myrmb_data.core import seeding
from myrmb_data.iqa.criteria import bootstrap


def per_draw(pred: np.ndarray, q: np.ndarray, groups: np.ndarray, n: int) -> None:
    """Each resample concatenated and scored by scipy: what ``bootstrap`` computed before."""
    gen = seeding.rng(0, "bootstrap")
    uniq = np.unique(groups)
    members = [np.flatnonzero(groups == g) for g in uniq]
    for _ in range(n):
        idx = np.concatenate([members[g] for g in gen.integers(0, len(uniq), len(uniq))])
        p, t = pred[idx], q[idx]
        stats.pearsonr(p, t), stats.spearmanr(p, t), stats.kendalltau(p, t), np.sqrt(np.mean((p - t) ** 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=1000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    # rows, references: a tiny build's test split (2 references x 25) and the default's (about 238 x 25)
    for refs in (2, 238):
        groups = np.repeat(np.arange(refs), 25)
        q = rng.random(len(groups))
        pred = q + 0.5 * rng.random(len(groups))
        t = time.perf_counter()
        per_draw(pred, q, groups, args.draws)
        scipy_s = time.perf_counter() - t
        t = time.perf_counter()
        bootstrap(pred, q, groups, n=args.draws)
        ours = time.perf_counter() - t
        print(
            f"{len(groups):5d} rows, {args.draws} resamples: one by one {scipy_s:6.2f} s, "
            f"batched {ours:6.2f} s ({scipy_s / ours:.1f}x)"
        )


if __name__ == "__main__":
    main()
