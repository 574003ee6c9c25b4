"""How much of a source's labels can be guessed without the images.

A reference source is only useful for an image-quality dataset if its labels need the images. These
non-visual baselines are fitted on one half of the samples and scored on the other half.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from myrmb_data.tasks import ACTION_NAMES, SKILLS, TASKS, Dense, Tokens, task_spec
from myrmb_data.tasks.heads import Categorical


def _quantile_bins(z_fit: np.ndarray, n_bins: int) -> np.ndarray:
    return np.unique(np.quantile(z_fit, np.linspace(0, 1, n_bins + 1)[1:-1]))


def class_shares(labels: np.ndarray, classes: tuple[str, ...] = SKILLS) -> dict[str, float]:
    """The share of each class among ``labels`` (class ids)."""
    counts = np.bincount(labels.astype(int), minlength=len(classes))
    return {name: float(c / max(1, len(labels))) for name, c in zip(classes, counts)}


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


def z_action_r2(
    z: np.ndarray, action: np.ndarray, n_bins: int = 20, names: tuple[str, ...] = ACTION_NAMES
) -> dict[str, float]:
    """Held-out R^2 of each action component predicted from z alone (mean per z quantile bin)."""
    half = len(z) // 2
    bins = _quantile_bins(z[:half], n_bins)
    zb = np.digitize(z, bins)
    out = {}
    for j, name in enumerate(names):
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


def _categorical(spec, a: dict[str, np.ndarray]) -> dict:
    """The label's class shares, and the held-out accuracy of the majority class per key of the
    non-image inputs (the first token input's suffixes, the first float input's bins; the skill
    history and z at the high level)."""
    tokens = [f.name for f in spec.inputs if isinstance(f.encoding, Tokens)]
    floats = [f.name for f in spec.inputs if isinstance(f.encoding, Dense) and f.shape == ()]
    label = a[spec.label]
    n = len(label)
    history = a[tokens[0]] if tokens else np.zeros((n, 1), np.int8)
    z = a[floats[0]] if floats else np.zeros(n, np.float32)
    return {
        "n": int(n),
        f"{spec.label}_distribution": class_shares(label, spec.head.classes),
        "majority_baseline_accuracy": majority_baseline_accuracy(history, z, label),
    }


def _action(spec, a: dict[str, np.ndarray]) -> dict:
    """Per scalar float input, the held-out R^2 of each action component predicted from it alone."""
    out: dict = {"n": int(len(a[spec.label]))}
    for f in spec.inputs:
        if isinstance(f.encoding, Dense) and f.shape == ():
            out[f"{f.name}_r2"] = z_action_r2(a[f.name], a[spec.label], names=spec.head.names)
    return out


def report(arrays: dict[str, dict[str, np.ndarray]]) -> dict:
    """The non-visual baselines of each task's samples (``arrays``: task -> its references' fields)."""
    out: dict = {}
    for task, a in arrays.items():
        spec = task_spec(task)
        out[task] = (_categorical if isinstance(spec.head, Categorical) else _action)(spec, a)
    return out


def format_report(rep: dict) -> list[str]:
    """The report as the lines ``myrmb source-report`` prints."""
    lines = []
    for task, r in rep.items():
        spec = task_spec(task)
        lines.append(f"{task}: {spec.description}, {r['n']} samples")
        if isinstance(spec.head, Categorical):
            shares = r[f"{spec.label}_distribution"]
            lines += [f"  {name:<8} {100 * share:5.1f} %" for name, share in shares.items()]
            inputs = ", ".join(spec.input_names)
            lines.append(
                f"  majority {spec.label} per ({inputs}), held-out accuracy: "
                f"{100 * r['majority_baseline_accuracy']:.1f} %"
            )
        for key, r2 in r.items():
            if key.endswith("_r2"):
                lines.append(f"  held-out R^2 of each {spec.label} component from {key[:-3]} alone")
                lines += [f"  {name:<3} {v:+.3f}" for name, v in r2.items()]
    return lines


def source_tasks(source) -> tuple[str, ...]:
    """The tasks a source gives: those it names (``tasks``: a real source may give one), else all."""
    return tuple(getattr(source, "tasks", None) or TASKS)


def source_report(source, count: int, seed: int, stage=None) -> dict:
    """The report over ``count`` samples of each task the source gives (images not rendered where it
    can skip them); ``stage`` (``progress.StageTimer.stage``) shows each task's sampling."""
    from myrmb_data.core.progress import no_stage

    kw = {"render_images": False} if source.name == "synthetic" else {}
    arrays = {}
    for task in source_tasks(source):
        with (stage or no_stage)(f"sample {task}", count) as step:
            arrays[task] = source.references(task, range(count), seed, progress=step, **kw).arrays
    return report(arrays)
