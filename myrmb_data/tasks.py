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
    """What a task is: its inputs, its label, and how a decision on it is judged.

    ``label`` is the expert's target; the policy's ``head`` is a categorical over the skills or a
    tanh-squashed Gaussian over the action; ``metric`` is how a decision is scored per sample (accuracy:
    1 if the skill is right; mae: mean absolute action error), ``higher_is_better`` its direction;
    ``fusion`` is how the policy combines its views (Luo et al.: averaged at the high level,
    concatenated at the low level).
    """

    name: str
    views: tuple[str, ...]
    features: tuple[Feature, ...]  # non-image features; each view is an image feature too
    description: str
    label: str
    head: str  # "categorical" or "tanh-gaussian"
    metric: str  # "accuracy" or "mae"
    higher_is_better: bool
    fusion: str  # "mean" or "concat"

    def image_feature(self, view: str) -> Feature:
        return Feature(
            f"images/{view}", np.dtype(np.uint8), (IMAGE_SIZE, IMAGE_SIZE, 3), f"{view} camera, RGB"
        )

    @property
    def metric_label(self) -> str:
        return f"frozen-policy {'accuracy' if self.metric == 'accuracy' else self.metric.upper()}"

    @property
    def harm_label(self) -> str:
        return f"{self.metric_label.split()[-1]} {'drop' if self.higher_is_better else 'rise'}"

    @property
    def input_names(self) -> tuple[str, ...]:
        """The non-image inputs of the task's policy: every feature but the label."""
        return tuple(f.name for f in self.features if f.name != self.label)

    def harm(self, reference, value):
        """How much worse ``value`` is than ``reference`` in the metric (positive = worse)."""
        return reference - value if self.higher_is_better else value - reference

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
        label="skill",
        head="categorical",
        metric="accuracy",
        higher_is_better=True,
        fusion="mean",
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
        label="action",
        head="tanh-gaussian",
        metric="mae",
        higher_is_better=False,
        fusion="concat",
    ),
}


def task_spec(name: str) -> TaskSpec:
    from myrmb_data.errors import MyRMBError

    try:
        return TASKS[name]
    except KeyError:
        raise MyRMBError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None
