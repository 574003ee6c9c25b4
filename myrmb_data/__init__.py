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

from myrmb_data import kernels as _kernels

__version__ = "0.3.0"

_kernels.pin()  # before torch starts: the same kernels, and so the same dataset, on every x86-64 CPU

_EXPORTS = {
    "create_dataset": "myrmb_data.build",
    "validate": "myrmb_data.store",
    "MyRMBDataset": "myrmb_data.dataset",
    "MyRMBDistortion": "myrmb_data.transforms",
    "corrupt": "myrmb_data.transforms",
    "get_corruption_names": "myrmb_data.transforms",
    "AlbuDistortion": "myrmb_data.albu",
    "evaluate": "myrmb_data.iqa.evaluate",
    "export": "myrmb_data.exports",
    "register_distortion": "myrmb_data.distortions",
    "register_method": "myrmb_data.iqa.registry",
    "Method": "myrmb_data.iqa.base",
    "MethodOptions": "myrmb_data.iqa.base",
    "MyRMBError": "myrmb_data.errors",
    "DatasetFile": "myrmb_data.store",
    "judge_report": "myrmb_data.judge",
}
_RENAMED = {"methods": ("myrmb_data.iqa.registry", "describe_methods")}

__all__ = ["__version__", *_EXPORTS, *_RENAMED]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _RENAMED:
        module, attr = _RENAMED[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'myrmb_data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
