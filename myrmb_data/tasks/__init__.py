"""The MyRMB tasks: each one ``TaskSpec`` (its views and features, its label, its decision head),
registered in ``TASKS`` with its row of each preset (``presets.PRESETS``).

The source interface, the HDF5 store, the policies, the Dataset and DATASET_CARD.md all read this table;
adding a task is one ``register_task`` here and a sampler for the synthetic world
(``sources.synthetic.world.register_sampler``).

Beside it: ``heads`` (a task's decision head) and ``presets`` (the one preset table: what a build of
each preset holds, and how each kind of model is trained in it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.tasks.heads import Categorical, Head, TanhGaussian
from myrmb_data.tasks.presets import PRESETS, TaskNumbers, add_task_numbers

IMAGE_SIZE = 128
HISTORY_LEN = 6
SKILLS = ("route", "pickup", "perturb", "go_next")  # skill id k; history token k + 1, 0 = padding
ACTION_NAMES = ("vx", "vy", "vz", "wz")
FUSIONS = ("mean", "concat")  # how a policy combines its views' features (``judges.policy.MultiViewEncoder``)


@dataclass(frozen=True)
class Dense:
    """A policy reads a float input through one linear layer to ``dim`` features."""

    dim: int


@dataclass(frozen=True)
class Tokens:
    """A policy reads an integer input as tokens 0 .. ``vocabulary`` - 1, each embedded in ``dim``
    features, concatenated."""

    vocabulary: int
    dim: int


@dataclass(frozen=True)
class Feature:
    name: str
    dtype: np.dtype
    shape: tuple[int, ...]  # per sample
    description: str
    # how a policy reads it, for every non-image feature but the label (``judges.policy.Policy``)
    encoding: Dense | Tokens | None = None


@dataclass(frozen=True)
class TaskSpec:
    """What a task is: its inputs, its label, and how a decision on it is made and judged.

    ``label`` is the expert's target; ``head`` the policy's decision head (``heads``: a categorical over
    classes, or a tanh-squashed Gaussian over an action), which also scores a decision per sample
    (``metric``: accuracy or mae); ``fusion`` is how the policy combines its views (Luo et al.: averaged
    at the high level, concatenated at the low level).
    """

    name: str
    views: tuple[str, ...]
    features: tuple[Feature, ...]  # non-image features; each view is an image feature too
    description: str
    label: str
    head: Head
    fusion: str  # "mean" or "concat"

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
    def inputs(self) -> tuple[Feature, ...]:
        """The non-image inputs of the task's policy: every feature but the label, each with its
        ``encoding``."""
        return tuple(f for f in self.features if f.name != self.label)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.inputs)

    def harm(self, reference, value):
        """How much worse ``value`` is than ``reference`` in the metric (positive = worse)."""
        return reference - value if self.higher_is_better else value - reference

    @property
    def all_features(self) -> tuple[Feature, ...]:
        return tuple(self.image_feature(v) for v in self.views) + self.features


# Luo et al.: z -> Dense(64)
_Z = Feature("z", np.dtype(np.float32), (), "end-effector (fingertip) height, metres", Dense(64))

TASKS: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec, numbers: dict[str, TaskNumbers] | None = None) -> TaskSpec:
    """Add a task to the registry (every build, reader and command then knows it), with its row of each
    preset it runs in (``numbers``: preset name -> ``TaskNumbers``; the built-in tasks' rows are in the
    preset table itself); refuses a name in use and a spec whose label is not one of its features."""
    if spec.name in TASKS:
        raise MyRMBError(f"task {spec.name!r} is already registered")
    if not spec.name.isidentifier() or not spec.views:
        raise MyRMBError(f"task {spec.name!r}: a task needs an identifier for a name and at least one view")
    if spec.label not in {f.name for f in spec.features}:
        raise MyRMBError(f"task {spec.name!r}: its label {spec.label!r} is not one of its features")
    unread = [f.name for f in spec.inputs if not isinstance(f.encoding, (Dense, Tokens))]
    if unread:
        raise MyRMBError(
            f"task {spec.name!r}: its inputs {', '.join(unread)} have no encoding (Dense or Tokens): "
            "a policy would not read them"
        )
    if spec.fusion not in FUSIONS:
        raise MyRMBError(f"task {spec.name!r}: fusion must be {' or '.join(FUSIONS)}, got {spec.fusion!r}")
    add_task_numbers(spec.name, numbers or {})
    TASKS[spec.name] = spec
    return spec


def unregister_task(name: str) -> None:
    """Remove a task added by ``register_task``, with its rows of the presets."""
    TASKS.pop(name, None)
    for preset in PRESETS.values():
        preset.tasks.pop(name, None)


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
                Tokens(len(SKILLS) + 1, 4),  # Luo et al.: Embedding(5, 4), flattened to 24
            ),
            Feature(
                "skill", np.dtype(np.int8), (), "expert's skill: 0 Route, 1 Pickup, 2 Perturb, 3 Go Next"
            ),
        ),
        "high-level skill selection",
        label="skill",
        head=Categorical(SKILLS, "skill"),
        fusion="mean",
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
    )
)


def task_help() -> str:
    """The tasks as a command line's help lists them."""
    return " or ".join(f"{t} ({spec.description})" for t, spec in TASKS.items())


def task_spec(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise MyRMBError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None
