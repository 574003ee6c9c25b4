"""The two MyRMB tasks and the features of their reference samples, stated once.

The source interface, the HDF5 store, the Dataset and DATASET_CARD.md all read this table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE_SIZE = 128
HISTORY_LEN = 6
SKILLS = ("route", "pickup", "perturb", "go_next")  # skill id k; history token k + 1, 0 = padding
ACTION_NAMES = ("vx", "vy", "vz", "wz")


@dataclass(frozen=True)
class Feature:
    name: str
    dtype: np.dtype
    shape: tuple[int, ...]  # per sample
    description: str


@dataclass(frozen=True)
class TaskSpec:
    name: str
    views: tuple[str, ...]
    features: tuple[Feature, ...]  # non-image features; each view is an image feature too
    description: str

    def image_feature(self, view: str) -> Feature:
        return Feature(
            f"images/{view}", np.dtype(np.uint8), (IMAGE_SIZE, IMAGE_SIZE, 3), f"{view} camera, RGB"
        )

    @property
    def all_features(self) -> tuple[Feature, ...]:
        return tuple(self.image_feature(v) for v in self.views) + self.features


_Z = Feature("z", np.dtype(np.float32), (), "end-effector (fingertip) height, metres")

TASKS: dict[str, TaskSpec] = {
    "high": TaskSpec(
        "high",
        ("side", "wrist45", "wrist225"),
        (
            _Z,
            Feature(
                "history",
                np.dtype(np.int8),
                (HISTORY_LEN,),
                "last six executed skills, oldest first: 0 padding, k+1 skill k",
            ),
            Feature(
                "skill", np.dtype(np.int8), (), "expert's skill: 0 Route, 1 Pickup, 2 Perturb, 3 Go Next"
            ),
        ),
        "high-level skill selection",
    ),
    "low": TaskSpec(
        "low",
        ("wrist45", "wrist225"),
        (
            _Z,
            Feature(
                "action", np.dtype(np.float32), (4,), "expert action [vx, vy, vz, wz], tool frame, in [-1, 1]"
            ),
        ),
        "low-level cable routing",
    ),
}


def task_spec(name: str) -> TaskSpec:
    from myrmb_data.errors import MyRMBError

    try:
        return TASKS[name]
    except KeyError:
        raise MyRMBError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None
