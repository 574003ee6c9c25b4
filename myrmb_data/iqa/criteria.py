"""Agreement criteria between predicted and ground-truth quality: PLCC, SRCC, KRCC and RMSE.

The correlations are scipy.stats' (Pearson, Spearman with average ranks for ties, Kendall's tau-b);
RMSE is between the normalised prediction and ``q``. ``fit="logistic4"`` first maps the prediction through
the VQEG four-parameter logistic (VQEG FR-TV Phase II, 2003) fitted to ``q``, as is usual before PLCC and
RMSE; SRCC and KRCC are rank criteria and are unchanged by a monotonic map.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
from scipy import optimize, stats

from myrmb_data.core import seeding
from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.base import FITS, NORMALISATIONS

CRITERIA = ("plcc", "srcc", "krcc", "rmse")
LOWER_IS_BETTER = ("rmse",)  # the criteria where a smaller number is better agreement
RANKED_BY = "srcc"  # the paper's headline criterion: tables and the board sort by it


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
    """Percentile intervals of each criterion, resampling whole references (``groups``) with replacement.

    A resample holds each row as often as its reference was drawn, so without a fitted mapping its
    PLCC, SRCC and RMSE are those of the rows weighted by that count (``resample_criteria``: the values
    scipy gives the concatenated resample, to rounding), computed for many draws at once; its KRCC is
    scipy's on the resample. With ``fit="logistic4"`` each resample is fitted and scored alone."""
    pred, q = np.asarray(pred, np.float64), np.asarray(q, np.float64)
    gen = seeding.rng(seed, "bootstrap")
    uniq, inverse = np.unique(groups, return_inverse=True)
    picks = np.stack([gen.integers(0, len(uniq), len(uniq)) for _ in range(n)]) if n else np.zeros((0, 0))
    draws = {c: [] for c in CRITERIA}
    for a in range(0, n, BOOTSTRAP_BLOCK):
        counts = np.stack([np.bincount(p, minlength=len(uniq)) for p in picks[a : a + BOOTSTRAP_BLOCK]])
        weights = counts[:, inverse]  # (draws, rows): how often each row is in each resample
        if fit == "none":
            res = resample_criteria(pred, q, weights)
        else:
            rows = [np.repeat(np.arange(len(q)), w) for w in weights]
            res = {c: [criteria(pred[r], q[r], fit)[c] for r in rows] for c in CRITERIA}
        for c in CRITERIA:
            draws[c].extend(float(v) for v in res[c])
        if progress:
            progress(len(weights))
    lo = (1 - level) / 2
    return {c: (float(np.quantile(v, lo)), float(np.quantile(v, 1 - lo))) for c, v in draws.items()}


BOOTSTRAP_BLOCK = 100  # resamples computed together (memory: rows x this many float64)


def resample_criteria(pred: np.ndarray, q: np.ndarray, weights: np.ndarray) -> dict[str, np.ndarray]:
    """PLCC, SRCC, KRCC and RMSE of ``pred`` against ``q`` in each resample that holds row i
    ``weights[d, i]`` times (no fitted mapping)."""
    with np.errstate(invalid="ignore", divide="ignore"):  # a constant resample: nan, as scipy gives
        plcc = weighted_pearson(pred, q, weights)
        srcc = weighted_pearson(weighted_ranks(pred, weights), weighted_ranks(q, weights), weights)
    rows = np.arange(len(q))
    krcc = [stats.kendalltau(pred[r], q[r]).statistic for r in (np.repeat(rows, w) for w in weights)]
    mse = (weights * (pred - q) ** 2).sum(1) / weights.sum(1)
    return {
        "plcc": plcc,
        "srcc": srcc,
        "krcc": np.array(krcc),
        "rmse": np.sqrt(mse),
    }


def weighted_ranks(x: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per resample (a row of ``weights``: how often each element of ``x`` is in it), each element's
    average rank among the resample's values: scipy.stats.rankdata of the resample, element by element."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    tie = np.cumsum(np.r_[True, xs[1:] != xs[:-1]]) - 1  # sorted position -> its run of equal values
    tied = np.zeros((len(weights), tie[-1] + 1))
    np.add.at(tied.T, tie, weights[:, order].T)  # each run's count in each resample
    below = np.cumsum(tied, axis=1) - tied
    ranks = np.empty(weights.shape)
    ranks[:, order] = below[:, tie] + (tied[:, tie] + 1) / 2
    return ranks


def weighted_pearson(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Pearson's r of ``a`` and ``b`` (elements, or one row per resample) in each weighted resample."""
    total = weights.sum(1, keepdims=True)
    da = a - (weights * a).sum(1, keepdims=True) / total
    db = b - (weights * b).sum(1, keepdims=True) / total
    return (weights * da * db).sum(1) / np.sqrt((weights * da * da).sum(1) * (weights * db * db).sum(1))
