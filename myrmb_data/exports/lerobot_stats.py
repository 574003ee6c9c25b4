"""LeRobot's feature statistics, computed as lerobot 0.4.4 computes them: per episode min, max, mean, std,
count and the quantiles of its 5,000-bin histogram rule, images per channel over the frames its
``sample_indices`` picks, aggregated over episodes as its ``aggregate_stats`` does (quantiles weighted by
count). One deliberate difference: lerobot 0.4.4 squares uint8 pixel values in
``RunningQuantileStats.update``, which overflows and makes its image std wrong; these are the true std.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES


class Stats:
    """LeRobot's statistics (``lerobot.datasets.compute_stats``, 0.4.4): per episode min, max, mean, std,
    count and quantiles from a 5,000-bin histogram over the episode's range, then aggregated over episodes
    (``aggregate_stats``: quantiles weighted by count); images per channel over every pixel in [0, 1],
    counted in frames. NaN values (the frames the judges did not label) are left out."""

    def __init__(self) -> None:
        self.episodes: dict[str, list[dict]] = {}
        self.current: dict[str, dict] = {}  # the episode being written's, for its row in meta/episodes

    def _add(self, key: str, stats: dict) -> None:
        self.episodes.setdefault(key, []).append(stats)
        self.current[key] = stats

    def episode_columns(self) -> dict[str, list]:
        """The current episode's stats as LeRobot's ``meta/episodes`` columns (``stats/<key>/<stat>``)."""
        cols = {
            f"stats/{key}/{name}": np.atleast_1d(np.asarray(v, np.float64))
            .reshape((3, 1, 1) if key.startswith("observation.images.") and name != "count" else (-1,))
            .tolist()
            for key, s in self.current.items()
            for name, v in s.items()
        }
        self.current = {}
        return cols

    def add_episode(self, key: str, values: np.ndarray, image: bool = False) -> None:
        if image:  # the frames LeRobot samples; the histogram of their uint8 values, per channel
            values = values[_sample_indices(len(values))]
            x = np.stack([np.bincount(values[..., c].ravel(), minlength=256) for c in range(3)], 1)
            s = _histogram_stats(np.tile(np.arange(256.0)[:, None], (1, 3)), x, len(values))
            self._add(key, {k: v if k == "count" else v / 255 for k, v in s.items()})
            return
        x = values.reshape(len(values), -1).astype(np.float64)
        x = x[~np.isnan(x).any(1)]
        if len(x):
            self._add(key, _histogram_stats(x, np.ones_like(x), len(x)))

    def to_json(self, image_keys: set[str]) -> dict:
        out = {}
        for key, eps in self.episodes.items():
            counts = np.array([e["count"] for e in eps], np.float64)
            total = counts.sum()
            mean = sum(e["mean"] * c for e, c in zip(eps, counts)) / total
            var = sum((e["std"] ** 2 + (e["mean"] - mean) ** 2) * c for e, c in zip(eps, counts)) / total
            agg = {
                "min": np.min([e["min"] for e in eps], 0),
                "max": np.max([e["max"] for e in eps], 0),
                "mean": mean,
                "std": np.sqrt(var),
            }
            for q in QUANTILES:
                agg[_qkey(q)] = sum(e[_qkey(q)] * c for e, c in zip(eps, counts)) / total
            shape = (3, 1, 1) if key in image_keys else (-1,)
            out[key] = {k: np.asarray(v).reshape(shape).tolist() for k, v in agg.items()}
            out[key]["count"] = [int(total)]
        return out


def _qkey(q: float) -> str:
    return f"q{int(q * 100):02d}"


BINS = 5000  # LeRobot's RunningQuantileStats


def _sample_indices(frames: int) -> np.ndarray:
    """The frames of an episode LeRobot's image stats read (``sample_indices``): all of them up to 500."""
    n = max(min(100, frames), min(int(frames**0.75), 10_000))
    return np.round(np.linspace(0, frames - 1, n)).astype(int)


def _histogram_stats(values: np.ndarray, weights: np.ndarray, count: int) -> dict:
    """One episode's stats of each column of ``values`` (rows x columns), each row counted ``weights``
    times, as LeRobot's ``get_feature_stats`` computes them (its quantiles from a histogram; with fewer
    than two rows, every quantile is the mean)."""
    w = weights.astype(np.float64)
    n = w.sum(0)
    mean = (values * w).sum(0) / n
    present = w > 0
    lo = np.where(present, values, np.inf).min(0)
    hi = np.where(present, values, -np.inf).max(0)
    s = {
        "min": lo,
        "max": hi,
        "mean": mean,
        "std": np.sqrt(np.maximum((values * values * w).sum(0) / n - mean * mean, 0)),
        "count": count,
    }
    for q in QUANTILES:
        s[_qkey(q)] = mean.copy()
    if n[0] < 2:
        return s
    for c in range(values.shape[1]):
        edges = np.linspace(lo[c] - 1e-10, hi[c] + 1e-10, BINS + 1)
        hist, _ = np.histogram(values[:, c], bins=edges, weights=w[:, c])
        cum = np.cumsum(hist)
        for q in QUANTILES:
            s[_qkey(q)][c] = _histogram_quantile(cum, edges, q * n[c])
    return s


def _histogram_quantile(cum: np.ndarray, edges: np.ndarray, target: float) -> float:
    idx = int(np.searchsorted(cum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cum):
        return float(edges[-1])
    inside = cum[idx] - cum[idx - 1]
    if inside == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - cum[idx - 1]) / inside * (edges[idx + 1] - edges[idx]))
