"""The MyRMB tasks: each one ``TaskSpec`` (its views and features, its decision head, its numbers in
every preset), registered in ``TASKS``.

The source interface, the HDF5 store, the policies, the Dataset and DATASET_CARD.md all read this table;
adding a task is one ``register_task`` here and a sampler for the synthetic world
(``sources.synthetic.world.register_sampler``).

Beside it: ``heads`` (a task's decision head), ``recipes`` (how each kind of model is trained) and
``presets`` (what a build of each preset holds).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from myrmb_data.tasks.heads import Categorical, Head, TanhGaussian
from myrmb_data.tasks.recipes import (
    DECISION_CPU_WIDTH,
    JUDGE_WIDTH,
    TINY_WIDTH,
    DecisionTraining,
    IQATraining,
    PolicyTraining,
)

IMAGE_SIZE = 128
HISTORY_LEN = 6
SKILLS = ("route", "pickup", "perturb", "go_next")  # skill id k; history token k + 1, 0 = padding
ACTION_NAMES = ("vx", "vy", "vz", "wz")
FUSIONS = ("mean", "concat")  # how a policy combines its views' features (``policy.MultiViewEncoder``)


@dataclass(frozen=True)
class Feature:
    name: str
    dtype: np.dtype
    shape: tuple[int, ...]  # per sample
    description: str


@dataclass(frozen=True)
class BuildNumbers:
    """A task's part of a build preset: how many references, and how its judge is trained."""

    references: int
    policy: PolicyTraining


@dataclass(frozen=True)
class TaskSpec:
    """What a task is: its inputs, its label, how a decision on it is made and judged, and its numbers.

    ``label`` is the expert's target; ``head`` the policy's decision head (``heads``: a categorical over
    classes, or a tanh-squashed Gaussian over an action), which also scores a decision per sample
    (``metric``: accuracy or mae); ``fusion`` is how the policy combines its views (Luo et al.: averaged
    at the high level, concatenated at the low level). ``build``, ``iqa`` and ``decision`` are the task's
    numbers in each preset of ``build-dataset``, ``train-iqa`` and ``train-policy`` / ``experiment``.
    """

    name: str
    views: tuple[str, ...]
    features: tuple[Feature, ...]  # non-image features; each view is an image feature too
    description: str
    label: str
    head: Head
    fusion: str  # "mean" or "concat"
    build: Mapping[str, BuildNumbers] = field(default_factory=dict)
    iqa: Mapping[str, IQATraining] = field(default_factory=dict)
    decision: Mapping[str, DecisionTraining] = field(default_factory=dict)

    def image_feature(self, view: str) -> Feature:
        return Feature(
            f"images/{view}", np.dtype(np.uint8), (IMAGE_SIZE, IMAGE_SIZE, 3), f"{view} camera, RGB"
        )

    @property
    def metric(self) -> str:
        return self.head.metric

    @property
    def higher_is_better(self) -> bool:
        return self.head.higher_is_better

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

    def build_numbers(self, preset: str) -> BuildNumbers:
        return self.preset_numbers("build", preset)

    def preset_numbers(self, kind: str, preset: str):
        """The task's numbers in preset ``preset`` of ``kind`` (build, iqa or decision)."""
        table = getattr(self, kind)
        if preset not in table:
            from myrmb_data.core.errors import MyRMBError

            valid = ", ".join(table) or "none"
            raise MyRMBError(f"unknown {kind} preset {preset!r} for task {self.name}; valid presets: {valid}")
        return table[preset]


_Z = Feature("z", np.dtype(np.float32), (), "end-effector (fingertip) height, metres")

# Judges: AdamW, batch 32, a one-cycle schedule with peak lr 1e-3, on clean samples rendered once, deeply
# supervised (``policy.ViewReadouts``, without which the high level never learnt Perturb); 500 steps, the
# fewest that keep them competent (docs/history.md).
_TINY_JUDGE = PolicyTraining(n_train=48, n_val=24, steps=4, batch=8, lr=1e-3, width=TINY_WIDTH)
# The learned IQA model. The paper: 100 epochs; batch 128, lr 3e-4 high level; 256, 1e-3 low. ``cpu`` is
# sized to train in under 20 minutes on a 2-core CPU with AMX (27 high / 40 low samples/s at batch 32,
# bf16): batch 32, lr 3e-4, 6 epochs, each a fresh seeded subset of the train split (about a sixth / a
# quarter of it), validation on a fixed subset.
_TINY_IQA = IQATraining(epochs=3, batch=8, lr=1e-3, samples_per_epoch=24, val_samples=16, width=TINY_WIDTH)
# Decision models of the confidence framework. The paper's numbers as above. ``cpu`` is sized so that
# ``myrmb experiment decision --seeds 3`` (24 trainings) runs in about an hour on a 2-core CPU with models
# that learn from their inputs: width-16 ResNet-18s, 3 epochs of 3,200 samples, batch 32 (300 steps);
# validation on 256 and test on 1,200 fixed samples (fewer steps at a larger width learnt nothing at the
# low level: docs/history.md, experiments/README.md).
_CPU_DECISION = DecisionTraining(
    epochs=3,
    batch=32,
    lr=1e-3,
    samples_per_epoch=3200,
    val_samples=256,
    test_samples=1200,
    bf16=True,
    width=DECISION_CPU_WIDTH,
)
_TINY_DECISION = DecisionTraining(
    epochs=2, batch=8, lr=1e-3, samples_per_epoch=16, val_samples=16, test_samples=24, width=TINY_WIDTH
)

TASKS: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec) -> TaskSpec:
    """Add a task to the registry (every build, reader and command then knows it); refuses a name in use
    and a spec whose label is not one of its features."""
    from myrmb_data.core.errors import MyRMBError

    if spec.name in TASKS:
        raise MyRMBError(f"task {spec.name!r} is already registered")
    if not spec.name.isidentifier() or not spec.views:
        raise MyRMBError(f"task {spec.name!r}: a task needs an identifier for a name and at least one view")
    if spec.label not in {f.name for f in spec.features}:
        raise MyRMBError(f"task {spec.name!r}: its label {spec.label!r} is not one of its features")
    if spec.fusion not in FUSIONS:
        raise MyRMBError(f"task {spec.name!r}: fusion must be {' or '.join(FUSIONS)}, got {spec.fusion!r}")
    TASKS[spec.name] = spec
    return spec


register_task(
    TaskSpec(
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
        head=Categorical(SKILLS, "skill"),
        fusion="mean",
        build={
            "paper": BuildNumbers(
                1192, PolicyTraining(n_train=6000, n_val=400, steps=500, batch=32, lr=1e-3, width=JUDGE_WIDTH)
            ),
            "tiny": BuildNumbers(10, _TINY_JUDGE),
        },
        iqa={
            "paper": IQATraining(epochs=100, batch=128, lr=3e-4),
            "cpu": IQATraining(
                epochs=6, batch=32, lr=3e-4, samples_per_epoch=3072, val_samples=768, bf16=True
            ),
            "tiny": _TINY_IQA,
        },
        decision={
            "paper": DecisionTraining(epochs=100, batch=128, lr=3e-4),
            "cpu": _CPU_DECISION,
            "tiny": _TINY_DECISION,
        },
    )
)
register_task(
    TaskSpec(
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
        head=TanhGaussian(ACTION_NAMES),
        fusion="concat",
        build={
            "paper": BuildNumbers(
                1000, PolicyTraining(n_train=5000, n_val=400, steps=500, batch=32, lr=1e-3, width=JUDGE_WIDTH)
            ),
            "tiny": BuildNumbers(10, _TINY_JUDGE),
        },
        iqa={
            "paper": IQATraining(epochs=100, batch=256, lr=1e-3),
            "cpu": IQATraining(
                epochs=6, batch=32, lr=3e-4, samples_per_epoch=4096, val_samples=1024, bf16=True
            ),
            "tiny": _TINY_IQA,
        },
        decision={
            "paper": DecisionTraining(epochs=100, batch=256, lr=1e-3),
            "cpu": _CPU_DECISION,
            "tiny": _TINY_DECISION,
        },
    )
)


def task_spec(name: str) -> TaskSpec:
    from myrmb_data.core.errors import MyRMBError

    try:
        return TASKS[name]
    except KeyError:
        raise MyRMBError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None
