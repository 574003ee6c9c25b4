"""The IQA method registry: a name maps to its implementation and its facts (pyiqa's habit). What a
method is (``Method``, ``MethodOptions``, the scorer protocols) is ``iqa.base``'s; re-exported here.

A method is full-reference (``fr``: scores each view against the same view of its reference) or
no-reference (``nr``: scores each view alone); ``higher_is_better`` says which way its raw score runs,
``weights`` names the files it needs (``myrmb weights status``), and ``scope`` says whether it scores
each view (pooled over the views afterwards) or whole multi-view samples (the learned models).
"""

from __future__ import annotations

from pathlib import Path

from myrmb_data.core.errors import MyRMBError, install_hint
from myrmb_data.iqa.base import Method, MethodOptions
from myrmb_data.iqa.builtins import BUILTINS
from myrmb_data.iqa.weights import register_weight_file

METHODS: dict[str, Method] = {}


def register_method(method: Method, replace: bool = False) -> Method:
    """Add an IQA method to the registry (as the built-ins are added); ``myrmb eval-iqa --method NAME``
    and ``myrmb methods`` then know it. A name already taken is refused unless ``replace``."""
    if method.kind not in ("fr", "nr"):
        raise MyRMBError(f"method {method.name!r}: kind must be 'fr' or 'nr', got {method.kind!r}")
    if method.name in METHODS and not replace:
        raise MyRMBError(f"method {method.name!r} is already registered")
    for w in method.weight_files:
        register_weight_file(w)
    METHODS[method.name] = method
    return method


STATES = ("ready", "needs weights", "needs a checkpoint", "needs an extra", "cannot run at this resolution")


def describe_methods(weights_dir: Path | None = None) -> list[dict]:
    """Every registered method with its facts, its weight files and its ``state`` here (``STATES``),
    with ``needs``: what it lacks, in words (the files and where they go, the checkpoint, the extra)."""
    import importlib.util

    from myrmb_data.iqa.weights import status

    files = {r["key"]: r for r in status(weights_dir)}
    rows = []
    for m in [*METHODS.values(), *_pyiqa_methods()]:
        weights = [files[k] for k in m.weights(MethodOptions(weights_dir=weights_dir))]
        missing_extra = m.requires is not None and importlib.util.find_spec(m.requires[0]) is None
        state, needs = _state(m, weights, missing_extra)
        rows.append(
            {
                "name": m.name,
                "kind": m.kind,
                "higher_is_better": m.higher_is_better,
                "scope": m.scope,
                "description": m.description,
                "extra": m.requires[1] if m.requires else None,
                "extra_installed": not missing_extra,
                "weights": weights,
                "weights_fetched_by": "pyiqa"
                if state == "needs weights" and m.name.startswith("pyiqa:")
                else None,
                "state": state,
                "needs": needs,
                "ready": state == "ready",
            }
        )
    if importlib.util.find_spec("pyiqa") is None:  # one row saying how to get pyiqa's metrics
        rows.append(
            {
                "name": "pyiqa:NAME",
                "kind": "fr or nr",
                "higher_is_better": None,
                "scope": "view",
                "description": "any pyiqa metric by name",
                "extra": "pyiqa",
                "extra_installed": False,
                "weights": [],
                "weights_fetched_by": "pyiqa",
                "state": "needs an extra",
                "needs": install_hint("pyiqa"),
                "ready": False,
            }
        )
    return rows


def _state(m: Method, weights: list[dict], missing_extra: bool) -> tuple[str, str]:
    """(one of ``STATES``, what the method still needs, in words)."""
    from myrmb_data.iqa.weights import USABLE
    from myrmb_data.tasks import IMAGE_SIZE

    if missing_extra:
        return "needs an extra", install_hint(m.requires[1])
    if m.checkpoint:
        return "needs a checkpoint", "a model from `myrmb train-iqa`, given by --checkpoint (one per task)"
    if m.name.startswith("pyiqa:"):
        from myrmb_data.iqa.external import MIN_SIDE, WEIGHT_FREE, pyiqa_caches

        metric = m.name[len("pyiqa:") :]
        if metric not in WEIGHT_FREE:
            return "needs weights", (
                f"the files pyiqa fetches on first use, into {' or '.join(pyiqa_caches())}; the toolkit "
                f"downloads none (`myrmb eval-iqa --method {m.name}` names the first it lacks)"
            )
        if MIN_SIDE.get(metric, 0) > IMAGE_SIZE:
            return "cannot run at this resolution", (
                f"views of at least {MIN_SIDE[metric]} px a side; the dataset's are {IMAGE_SIZE}x{IMAGE_SIZE}"
            )
        return "ready", ""
    lacking = [w for w in weights if w["state"] not in USABLE]
    if lacking:
        where = "; ".join(f"{w['file']} in {Path(w['path']).parent} ({w['state']})" for w in lacking)
        return "needs weights", f"{where}: fetch where you have a network, then `myrmb weights import FILE`"
    return "ready", ""


def methods_summary(rows: list[dict]) -> str:
    """One line: how many methods, and how many are in each state."""
    counts = {s: sum(r["state"] == s for r in rows) for s in STATES}
    parts = [f"{n} {s.replace('needs', 'need') if n > 1 else s}" for s, n in counts.items() if n]
    return f"{len(rows)} methods: " + ", ".join(parts)


def _pyiqa_methods() -> list[Method]:
    """pyiqa's metrics as methods, where pyiqa is installed."""
    import importlib.util

    if importlib.util.find_spec("pyiqa") is None:
        return []
    from myrmb_data.iqa.external import configs, make_method

    return [make_method(f"pyiqa:{name}") for name in configs()]


def get_method(name: str) -> Method:
    """A registered method, or ``pyiqa:NAME`` (any pyiqa metric, with the ``pyiqa`` extra)."""
    if name.startswith("pyiqa:"):
        from myrmb_data.iqa.external import make_method

        return make_method(name)
    try:
        return METHODS[name]
    except KeyError:
        raise MyRMBError(
            f"unknown method {name!r}; valid methods: {', '.join(METHODS)}, or pyiqa:NAME"
        ) from None


for _method in BUILTINS:
    register_method(_method)


def method_line(m: dict) -> str:
    """One ``describe_methods`` record as the line ``myrmb methods`` and ``weights status`` print."""
    kind = {"fr": "full-reference", "nr": "no-reference"}.get(m["kind"], m["kind"])
    better = {True: "higher is better", False: "lower is better", None: "direction per metric"}[
        m["higher_is_better"]
    ]
    state = m["state"] + (f": {m['needs']}" if m["needs"] else "")
    return f"{m['name']:<9} {kind}, {better}, {state}"
