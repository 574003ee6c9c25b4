"""MyRMB: image quality via robotic manipulation behaviours.

The entry points a user needs, importable from the package (each loaded on first use, so that
``import myrmb_data`` and the command line stay fast; none shares its name with a module)::

    import myrmb_data as mr
    mr.create_dataset("tiny.h5", preset="tiny")           # build a dataset file
    mr.validate("tiny.h5")                                # check it
    ds = mr.MyRMBDataset("tiny.h5", "high", "train", layout="chw-float")  # a torch Dataset
    aug = mr.MyRMBDistortion("gb", (1, 5), p=0.5)         # the build's distortions as a transform
    mr.corrupt(image, severity=3, corruption_name="jpeg")  # imagecorruptions' call
    mr.evaluate("tiny.h5", "high", method="psnr")         # score an IQA method against the labels
    mr.methods()                                          # every IQA method and whether it can run
    mr.export("tiny.h5", "hf", "tiny_hf")                 # Hugging Face / image-folder / LeRobot exports
    with mr.DatasetFile("tiny.h5") as f: f.index("low")   # read a build: rows, columns, images
    mr.judge_report("tiny.h5")                            # how competent the judge is, per sample
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

from myrmb_data.core import kernels as _kernels

__version__ = "0.3.0"

_kernels.pin()  # before torch starts: the same kernels, and so the same dataset, on every x86-64 CPU

_EXPORTS = {
    "create_dataset": "myrmb_data.build",
    "validate": "myrmb_data.store",
    "MyRMBDataset": "myrmb_data.store.dataset",
    "MyRMBDistortion": "myrmb_data.distortions.transforms",
    "corrupt": "myrmb_data.distortions.transforms",
    "get_corruption_names": "myrmb_data.distortions.transforms",
    "AlbuDistortion": "myrmb_data.distortions.albu",
    "evaluate": "myrmb_data.iqa.evaluate",
    "export": "myrmb_data.exports",
    "register_distortion": "myrmb_data.distortions",
    "register_method": "myrmb_data.iqa.registry",
    "Method": "myrmb_data.iqa.base",
    "MethodOptions": "myrmb_data.iqa.base",
    "EvalConfig": "myrmb_data.iqa.config",
    "MyRMBError": "myrmb_data.core.errors",
    "DatasetFile": "myrmb_data.store",
    "judge_report": "myrmb_data.stats.competence",
}
_RENAMED = {"methods": ("myrmb_data.iqa.registry", "describe_methods")}

__all__ = ["__version__", *_EXPORTS, *_RENAMED]


# Modules of toolkit 0.3's flat layout, now in the stage packages (docs/packages.md): the old names still
# import, with a DeprecationWarning, as the module itself (one module object, not a copy).
_MOVED = {
    **{m: f"core.{m}" for m in ("errors", "fileio", "seeding", "progress", "versions", "devices")},
    **{m: f"core.{m}" for m in ("kernels", "signals", "workers", "images", "checkpoints", "training")},
    **{m: f"tasks.{m}" for m in ("heads", "presets")},
    "recipes": "tasks.presets",
    "preview": "sources.preview",
    "transforms": "distortions.transforms",
    "albu": "distortions.albu",
    "policy": "judges.policy",
    "reference_policy": "judges.reference",
    "frozen": "judges.frozen",
    **{m: f"build.{m}" for m in ("execution", "distributed", "shards")},
    "references": "store.references",
    "dataset": "store.dataset",
    "compare": "store.compare",
    "criteria": "iqa.criteria",
    "judge": "stats.competence",
    "panel_harm": "stats.panel_harm",
    "store.stats": "stats",
    "confidence": "learning.confidence",
    "experiment": "learning.experiment",
    "card": "exports.card",
}


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``myrmb_data.<old name>`` and loads it as the module at its new home."""

    def find_spec(self, fullname, path=None, target=None):
        old = fullname.removeprefix("myrmb_data.")
        if fullname.startswith("myrmb_data.") and old in _MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return None

    def exec_module(self, module) -> None:
        new = "myrmb_data." + _MOVED[module.__name__.removeprefix("myrmb_data.")]
        warnings.warn(f"{module.__name__} is now {new}", DeprecationWarning, stacklevel=2)
        sys.modules[module.__name__] = importlib.import_module(new)  # what the import statement returns


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.append(_MovedModules())


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _RENAMED:
        module, attr = _RENAMED[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'myrmb_data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
