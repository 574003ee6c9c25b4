"""The IQA method registry: a name maps to its implementation and its facts (pyiqa's habit). What a
method is (``Method``, ``MethodOptions``, the scorer protocols) is ``iqa.base``'s; re-exported here.

A method is full-reference (``fr``: scores each view against the same view of its reference) or
no-reference (``nr``: scores each view alone); ``higher_is_better`` says which way its raw score runs,
``weights`` names the files it needs (``myrmb weights status``), and ``scope`` says whether it scores
each view (pooled over the views afterwards) or whole multi-view samples (the learned models).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from myrmb_data.errors import MyRMBError, install_hint
from myrmb_data.iqa.base import PIQ_FR, Citation, Method, MethodOptions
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


def describe_methods(weights_dir: Path | None = None) -> list[dict]:
    """Every registered method with its facts, its weight files and whether it can run here."""
    import importlib.util

    from myrmb_data.iqa.weights import USABLE, status

    files = {r["key"]: r for r in status(weights_dir)}
    rows = []
    for m in [*METHODS.values(), *_pyiqa_methods()]:
        keys = m.weights(MethodOptions(weights_dir=weights_dir))
        missing_extra = m.requires is not None and importlib.util.find_spec(m.requires[0]) is None
        via_pyiqa = m.name.startswith("pyiqa:")
        # a pyiqa metric is ready where it loads no weight file (pyiqa would download the others)
        weight_free = not via_pyiqa or m.name[len("pyiqa:") :] in _pyiqa_weight_free()
        rows.append(
            {
                "name": m.name,
                "kind": m.kind,
                "higher_is_better": m.higher_is_better,
                "scope": m.scope,
                "description": m.description,
                "extra": m.requires[1] if m.requires else None,
                "extra_installed": not missing_extra,
                "weights": [files[k] for k in keys],
                "weights_fetched_by": "pyiqa" if via_pyiqa and not weight_free else None,
                "ready": not missing_extra and weight_free and all(files[k]["state"] in USABLE for k in keys),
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
                "ready": False,
            }
        )
    return rows


def _pyiqa_weight_free() -> frozenset[str]:
    from myrmb_data.iqa.external import WEIGHT_FREE

    return WEIGHT_FREE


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


def _classic():
    from myrmb_data.iqa import classic

    return classic


def _deep():
    from myrmb_data.iqa import deep

    return deep


def _learned():
    from myrmb_data.iqa import learned

    return learned


class _Classic:
    def __init__(self, fn) -> None:
        self.fn = fn

    def score_group(self, ref: np.ndarray, dist: np.ndarray) -> np.ndarray:
        return self.fn(ref, dist)


def _lpips_weights(opts: MethodOptions) -> tuple[str, ...]:
    from myrmb_data.iqa.deep import LPIPS_BACKBONES

    if opts.net not in LPIPS_BACKBONES:
        raise MyRMBError(f"unknown LPIPS net {opts.net!r}; valid: {', '.join(LPIPS_BACKBONES)}")
    return (LPIPS_BACKBONES[opts.net][0],)


# Who made each built-in method and where it is described (a leaderboard entry shows it); ``code`` is the
# implementation the toolkit runs, empty where it is the toolkit's own (PSNR, SSIM: ``iqa.classic``).
PIQ = "https://github.com/photosynthesis-team/piq"
CITATIONS: dict[str, Citation] = {
    "psnr": Citation(title="PSNR", authors=("(classical)",), architecture="hand-crafted (pixel MSE)"),
    "ssim": Citation(
        title="SSIM",
        authors=("Z. Wang", "A. C. Bovik", "H. R. Sheikh", "E. P. Simoncelli"),
        paper="https://doi.org/10.1109/TIP.2003.819861",
        venue="IEEE TIP 2004",
        architecture="hand-crafted (structural similarity)",
    ),
    "gmsd": Citation(
        title="GMSD (piq)",
        authors=("W. Xue", "L. Zhang", "X. Mou", "A. C. Bovik"),
        paper="https://doi.org/10.1109/TIP.2013.2293423",
        venue="IEEE TIP 2014",
        architecture="hand-crafted (gradient magnitude similarity deviation)",
        code=PIQ,
    ),
    "haarpsi": Citation(
        title="HaarPSI (piq)",
        authors=("R. Reisenhofer", "S. Bosse", "G. Kutyniok", "T. Wiegand"),
        paper="https://doi.org/10.1016/j.image.2017.11.001",
        venue="Signal Processing: Image Communication 2018",
        architecture="hand-crafted (Haar wavelet similarity)",
        code=PIQ,
    ),
    "vif": Citation(
        title="VIF (piq)",
        authors=("H. R. Sheikh", "A. C. Bovik"),
        paper="https://doi.org/10.1109/TIP.2005.859378",
        venue="IEEE TIP 2006",
        architecture="hand-crafted (visual information fidelity)",
        code=PIQ,
    ),
    "fsim": Citation(
        title="FSIM (piq)",
        authors=("L. Zhang", "L. Zhang", "X. Mou", "D. Zhang"),
        paper="https://doi.org/10.1109/TIP.2011.2109730",
        venue="IEEE TIP 2011",
        architecture="hand-crafted (feature similarity)",
        code=PIQ,
    ),
    "lpips": Citation(
        title="LPIPS (alex)",
        authors=("R. Zhang", "P. Isola", "A. A. Efros", "E. Shechtman", "O. Wang"),
        paper="https://arxiv.org/abs/1801.03924",
        venue="CVPR 2018",
        architecture="AlexNet features + learned linear weights",
        code="https://github.com/richzhang/PerceptualSimilarity",
    ),
    "dists": Citation(
        title="DISTS",
        authors=("K. Ding", "K. Ma", "S. Wang", "E. P. Simoncelli"),
        paper="https://arxiv.org/abs/2004.07728",
        venue="IEEE TPAMI 2022",
        architecture="VGG16 features + learned structure/texture weights",
        code=PIQ,
    ),
    "clipiqa+": Citation(
        title="CLIP-IQA+",
        authors=("J. Wang", "K. C. K. Chan", "C. C. Loy"),
        paper="https://arxiv.org/abs/2207.12396",
        venue="AAAI 2023",
        architecture="CLIP ResNet-50 + learned prompts",
        code="https://github.com/IceClear/CLIP-IQA",
    ),
    "learned": Citation(
        title="MyRMB multi-view IQA",
        authors=("MyRMB toolkit",),
        architecture="ResNet-18 (GroupNorm) per view, features concatenated, MLP",
    ),
}


# The built-in methods. Implementations are imported when a method is made, so that listing the registry
# (``myrmb methods``, the CLI's help) does not import torch.
BUILTINS: tuple[Method, ...] = (
    Method(
        "psnr",
        "fr",
        True,
        lambda o: _Classic(_classic().psnr),
        description="peak signal-to-noise ratio over RGB, dB",
        cite=CITATIONS["psnr"],
    ),
    Method(
        "ssim",
        "fr",
        True,
        lambda o: _Classic(_classic().ssim),
        description="SSIM, 11x11 Gaussian (sigma 1.5), per RGB channel, valid region",
        cite=CITATIONS["ssim"],
        unit_scale=True,
    ),
    Method(
        "lpips",
        "fr",
        False,
        lambda o: _deep().LPIPSScorer(o.net, o.weights_dir, o.device),
        weights=_lpips_weights,
        description="LPIPS v0.1 (lpips package), AlexNet by default",
        cite=CITATIONS["lpips"],
        options=("net",),
    ),
    Method(
        "dists",
        "fr",
        False,
        lambda o: _deep().DISTSScorer(o.weights_dir, o.device),
        weights=lambda o: ("vgg16", "dists"),
        description="DISTS (piq)",
        cite=CITATIONS["dists"],
    ),
    Method(
        "clipiqa+",
        "nr",
        True,
        lambda o: _deep().CLIPIQAScorer(o.weights_dir, o.device),
        weights=lambda o: ("clip_rn50", "clipiqa_plus_prompts"),
        description="CLIP-IQA+ (RN50, pyiqa's prompts)",
        cite=CITATIONS["clipiqa+"],
        requires=("open_clip", "clip"),
        unit_scale=True,
    ),
    Method(
        "learned",
        "nr",
        True,
        lambda o: _learned().LearnedScorer(o.checkpoint, o.weights_dir, o.device),
        description="a model trained by `myrmb train-iqa` (mviqa or fine-tuned clipiqa+), --checkpoint",
        cite=CITATIONS["learned"],
        scope="sample",
        unit_scale=True,
        checkpoint=True,
    ),
    *(
        Method(
            name,
            "fr",
            hib,
            lambda o, n=name: _deep().PiqScorer(n, o.device),
            description=f"piq.{fn} (extra baseline)",
            unit_scale=unit,
            cite=CITATIONS[name],
        )
        for name, (fn, hib, unit) in PIQ_FR.items()
    ),
)
for _method in BUILTINS:
    register_method(_method)


def method_line(m: dict) -> str:
    """One ``describe_methods`` record as the line ``myrmb methods`` and ``weights status`` print."""
    kind = {"fr": "full-reference", "nr": "no-reference"}.get(m["kind"], m["kind"])
    better = {True: "higher is better", False: "lower is better", None: "direction per metric"}[
        m["higher_is_better"]
    ]
    if not m["extra_installed"]:
        state = f"needs {install_hint(m['extra'])}"
    elif m["weights_fetched_by"]:
        state = f"needs weights that {m['weights_fetched_by']} downloads on first use (none here)"
    elif not m["weights"]:
        state = "no weights needed"
    else:
        state = "ready" if m["ready"] else "weights missing"
    return f"{m['name']:<9} {kind}, {better}, {state}"
