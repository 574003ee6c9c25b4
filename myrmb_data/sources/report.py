"""How much of a source's labels can be guessed without the images.

A reference source is only useful for an image-quality dataset if its labels need the images. These
non-visual baselines are fitted on one half of the samples and scored on the other half.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from myrmb_data.tasks import ACTION_NAMES, SKILLS


def _quantile_bins(z_fit: np.ndarray, n_bins: int) -> np.ndarray:
    return np.unique(np.quantile(z_fit, np.linspace(0, 1, n_bins + 1)[1:-1]))


def skill_distribution(skill: np.ndarray) -> dict[str, float]:
    counts = np.bincount(skill.astype(int), minlength=len(SKILLS))
    return {name: float(c / max(1, len(skill))) for name, c in zip(SKILLS, counts)}


def majority_baseline_accuracy(
    history: np.ndarray, z: np.ndarray, skill: np.ndarray, n_bins: int = 5
) -> float:
    """Accuracy of the majority skill per (history, binned z), fitted on the first half, on the second.

    A key never seen in the fitting half backs off to shorter history suffixes (6, 3, 2, 1 tokens),
    first with and then without the z bin, and last to the overall majority.
    """
    half = len(skill) // 2
    zb = np.digitize(z, _quantile_bins(z[:half], n_bins))
    keys = [(k, with_z) for k in (6, 3, 2, 1) for with_z in (True, False)]

    def key(h: np.ndarray, b: int, k: int, with_z: bool) -> tuple:
        return (k, tuple(h[-k:]), b if with_z else None)

    tables: dict[tuple, Counter] = defaultdict(Counter)
    for h, b, s in zip(history[:half], zb[:half], skill[:half]):
        for k, with_z in keys:
            tables[key(h, int(b), k, with_z)][int(s)] += 1
    overall = Counter(int(s) for s in skill[:half]).most_common(1)[0][0]
    hits = 0
    for h, b, s in zip(history[half:], zb[half:], skill[half:]):
        guess = overall
        for k, with_z in keys:
            table = tables.get(key(h, int(b), k, with_z))
            if table:
                guess = table.most_common(1)[0][0]
                break
        hits += guess == int(s)
    return hits / max(1, len(skill) - half)


def z_action_r2(z: np.ndarray, action: np.ndarray, n_bins: int = 20) -> dict[str, float]:
    """Held-out R^2 of each action component predicted from z alone (mean per z quantile bin)."""
    half = len(z) // 2
    bins = _quantile_bins(z[:half], n_bins)
    zb = np.digitize(z, bins)
    out = {}
    for j, name in enumerate(ACTION_NAMES):
        y_fit = action[:half, j]
        means = np.array(
            [
                y_fit[zb[:half] == b].mean() if np.any(zb[:half] == b) else y_fit.mean()
                for b in range(len(bins) + 1)
            ]
        )
        y = action[half:, j]
        pred = means[zb[half:]]
        out[name] = float(1.0 - np.sum((y - pred) ** 2) / max(1e-12, np.sum((y - y.mean()) ** 2)))
    return out


def report(high: dict[str, np.ndarray] | None, low: dict[str, np.ndarray] | None) -> dict:
    out: dict = {}
    if high is not None:
        out["high"] = {
            "n": int(len(high["skill"])),
            "skill_distribution": skill_distribution(high["skill"]),
            "majority_baseline_accuracy": majority_baseline_accuracy(
                high["history"], high["z"], high["skill"]
            ),
        }
    if low is not None:
        out["low"] = {"n": int(len(low["z"])), "z_r2": z_action_r2(low["z"], low["action"])}
    return out


def format_report(rep: dict) -> list[str]:
    """The report as the lines ``myrmb source-report`` prints."""
    lines = []
    if "high" in rep:
        h = rep["high"]
        lines.append(f"high-level, {h['n']} samples")
        lines += [f"  {name:<8} {100 * share:5.1f} %" for name, share in h["skill_distribution"].items()]
        lines.append(
            "  majority skill per (history, binned z), held-out accuracy: "
            f"{100 * h['majority_baseline_accuracy']:.1f} %"
        )
    if "low" in rep:
        lo = rep["low"]
        lines.append(f"low-level, {lo['n']} samples: held-out R^2 of each action component from z alone")
        lines += [f"  {name:<3} {r2:+.3f}" for name, r2 in lo["z_r2"].items()]
    return lines


def source_report(source, count: int, seed: int, stage=None) -> dict:
    """The report over ``count`` samples per task of a source (images not rendered where it can skip
    them); ``stage`` (``progress.StageTimer.stage``) shows each task's sampling."""
    from myrmb_data.core.progress import no_stage

    kw = {"render_images": False} if source.name == "synthetic" else {}
    arrays = {}
    for task in ("high", "low"):
        with (stage or no_stage)(f"sample {task}", count) as step:
            arrays[task] = source.references(task, range(count), seed, progress=step, **kw).arrays
    return report(arrays["high"], arrays["low"])
