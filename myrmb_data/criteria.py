"""Agreement criteria between predicted and ground-truth quality: PLCC, SRCC, KRCC and RMSE.

The correlations are scipy.stats' (Pearson, Spearman with average ranks for ties, Kendall's tau-b);
RMSE is between the normalised prediction and ``q``. ``fit="logistic4"`` first maps the prediction through
the VQEG four-parameter logistic (VQEG FR-TV Phase II, 2003) fitted to ``q``, as is usual before PLCC and
RMSE; SRCC and KRCC are rank criteria and are unchanged by a monotonic map.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np
from scipy import optimize, stats

from myrmb_data import seeding
from myrmb_data.errors import MyRMBError

CRITERIA = ("plcc", "srcc", "krcc", "rmse")
LOWER_IS_BETTER = ("rmse",)  # the criteria where a smaller number is better agreement
RANKED_BY = "srcc"  # the paper's headline criterion: tables and the board sort by it
FITS = ("none", "logistic4")


def logistic4(x: np.ndarray, b1: float, b2: float, b3: float, b4: float) -> np.ndarray:
    """VQEG's 4-parameter logistic: (b1 - b2) / (1 + exp(-(x - b3) / |b4|)) + b2."""
    return (b1 - b2) / (1.0 + np.exp(-(x - b3) / (abs(b4) + 1e-12))) + b2


def fit_logistic4(pred: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``pred`` mapped through the logistic fitted to ``q`` by least squares."""
    p0 = [float(q.max()), float(q.min()), float(np.median(pred)), float(pred.std() + 1e-6)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            params, _ = optimize.curve_fit(logistic4, pred, q, p0=p0, maxfev=20000)
        except RuntimeError:  # no convergence: keep the identity (documented, rare)
            return pred
    return logistic4(pred, *params)


def criteria(pred: np.ndarray, q: np.ndarray, fit: str = "none") -> dict[str, float]:
    """PLCC, SRCC, KRCC and RMSE of ``pred`` (already normalised, higher = better) against ``q``."""
    pred, q = np.asarray(pred, np.float64), np.asarray(q, np.float64)
    if fit not in FITS:
        raise MyRMBError(f"unknown fit {fit!r}; valid: {', '.join(FITS)}")
    if pred.shape != q.shape or pred.ndim != 1 or len(pred) < 3:
        raise MyRMBError(f"criteria need two 1-D arrays of one length >= 3, got {pred.shape} and {q.shape}")
    fitted = fit_logistic4(pred, q) if fit == "logistic4" else pred
    return {
        "plcc": float(stats.pearsonr(fitted, q).statistic),
        "srcc": float(stats.spearmanr(pred, q).statistic),
        "krcc": float(stats.kendalltau(pred, q).statistic),
        "rmse": float(np.sqrt(np.mean((fitted - q) ** 2))),
    }


NORMALISATIONS = ("paper", "minmax")


def normalise(scores: np.ndarray, higher_is_better: bool, unit_scale: bool, mode: str = "paper"):
    """(prediction on the labels' scale, what was applied: "none" or "minmax").

    ``paper`` (the default): scores already on the labels' [0, 1] scale with higher = better quality
    (``unit_scale``; the paper's SSIM, CLIP-IQA+ and learned q-hat) are used as they are, every other
    method's are min-max normalised over the evaluated samples and flipped if lower is better (the paper's
    equations for PSNR, LPIPS and DISTS). ``minmax`` min-max normalises every method. The correlations do
    not depend on it; RMSE does."""
    if mode not in NORMALISATIONS:
        raise MyRMBError(f"unknown normalisation {mode!r}; valid: {', '.join(NORMALISATIONS)}")
    if mode == "paper" and unit_scale and higher_is_better:
        return np.asarray(scores, np.float64), "none"
    return minmax(scores, higher_is_better), "minmax"


def minmax(scores: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """The paper's normalisation: min-max to [0, 1] over the evaluated samples, flipped if lower is better."""
    s = np.asarray(scores, np.float64)
    lo, hi = s.min(), s.max()
    if hi == lo:
        return np.full_like(s, 0.5)
    n = (s - lo) / (hi - lo)
    return n if higher_is_better else 1.0 - n


def bootstrap(
    pred: np.ndarray,
    q: np.ndarray,
    groups: np.ndarray,
    n: int = 1000,
    seed: int = 0,
    fit: str = "none",
    level: float = 0.95,
    progress: Callable[[int], None] | None = None,
) -> dict[str, tuple[float, float]]:
    """Percentile intervals of each criterion, resampling whole references (``groups``) with replacement."""
    gen = seeding.rng(seed, "bootstrap")
    uniq, inverse = np.unique(groups, return_inverse=True)
    members: Sequence[np.ndarray] = [np.flatnonzero(inverse == g) for g in range(len(uniq))]
    draws = {c: [] for c in CRITERIA}
    for _ in range(n):
        pick = gen.integers(0, len(uniq), len(uniq))
        idx = np.concatenate([members[g] for g in pick])
        res = criteria(pred[idx], q[idx], fit)
        for c in CRITERIA:
            draws[c].append(res[c])
        if progress:
            progress(1)
    a = (1 - level) / 2
    return {c: (float(np.quantile(v, a)), float(np.quantile(v, 1 - a))) for c, v in draws.items()}
