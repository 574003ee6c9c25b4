"""The presets: one table, ``PRESETS``, whose entry for a preset holds everything it sets, for every task.

A preset names the size of a run. For a build (``build-dataset --preset``): its distortions, levels,
split, chunk and judges per task, and for each task how many references and how its judge is trained.
For the trainings on a build (``train-iqa``, ``train-policy``, ``experiment --preset``): how each task's
learned IQA model and decision models are trained. ``cpu`` sets only the trainings; it builds nothing.

A task added later (``tasks.register_task(spec, numbers=...)``) brings its row of each preset it runs in.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from myrmb_data.core.errors import MyRMBError
from myrmb_data.distortions import MAX_LEVEL, PAPER_TYPES

# The precision of the judges' training and the label embeddings by default. fp32 gives the same dataset on
# every CPU (with ``kernels.pin``); ``bf16`` (or ``auto``: bf16 where the CPU or GPU computes it in
# hardware) is an opt-in for speed, recorded in the file, whose judges and labels are another dataset's
# (``benchmarks/label_precision.py`` measures what it moves).
LABEL_PRECISION = "fp32"

# The ResNet-18's base width of every model (``judges.policy.resnet18_gn``): the paper's 64, whose pooled
# feature has 8 x 64 = 512 channels.
PAPER_WIDTH = 64

# The default build's judges are ResNet-18s of half that width: as competent as the full width, at less
# than half its cost, and the narrowest whose low-level judge keeps its accuracy (docs/history.md).
JUDGE_WIDTH = 32
# Every model of the ``tiny`` preset (a smoke run: a few training steps, judges no better than chance) is
# a width-16 ResNet-18, a 16th of the paper's width's convolution work, so a tiny build and the test suite
# take seconds per model, not minutes.
TINY_WIDTH = 16
# The widest ResNet-18 built from a recorded config: 4x the paper's, 16x its weights (about 180 M per view),
# so that an edited checkpoint cannot ask for more memory than a machine has.
MAX_WIDTH = 256


def check_width(width: object) -> None:
    """A ResNet-18 base width is a whole number of channels from 1 to ``MAX_WIDTH`` whose every layer
    (``width`` x 1, 2, 4, 8 channels) GroupNorm can split: below 32 channels, or a multiple of 32."""
    if isinstance(width, bool) or not isinstance(width, int) or not 1 <= width <= MAX_WIDTH:
        raise ValueError(f"width must be a whole number from 1 to {MAX_WIDTH}, got {width!r}")
    bad = [c for c in (width, 2 * width, 4 * width, 8 * width) if c >= 32 and c % 32]
    if bad:
        raise ValueError(f"width {width}: a {bad[0]}-channel layer is neither below 32 nor a multiple of 32")


DECISION_CPU_WIDTH = 16  # the ``cpu`` decision models: wider ones learnt nothing in 300 steps (below)


@dataclass(frozen=True)
class PolicyTraining:
    """How a reference policy is trained on clean data of its own (the source's "policy" stream)."""

    n_train: int  # clean samples rendered for training (separate from the references)
    n_val: int  # clean held-out samples, for the accuracy / MAE the checkpoint records
    steps: int
    batch: int
    lr: float
    weight_decay: float = 1e-4
    # bf16 autocast: an explicit opt-in (``build-dataset --precision bf16``), since a judge trained in bf16
    # is another judge; fp32 by default, so that the default build is the same on every CPU.
    bf16: bool = False
    width: int = PAPER_WIDTH  # the ResNet-18s' base width (``judges.policy.resnet18_gn``)


class _EpochTraining:
    """What an epoch-based training (the learned IQA model's, a decision model's) derives from its fields."""

    epochs: int
    batch: int
    samples_per_epoch: int | None

    def steps(self) -> int | None:
        """Optimiser steps of the whole run (a progress bar's total); None where it depends on the data."""
        return self.epochs * -(-self.samples_per_epoch // self.batch) if self.samples_per_epoch else None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class IQATraining(_EpochTraining):
    """How a learned IQA model is trained on a MyRMB build (train split; best val loss is kept)."""

    epochs: int
    batch: int
    lr: float
    weight_decay: float = 1e-4
    samples_per_epoch: int | None = None  # None: the whole train split each epoch; else a seeded subset
    val_samples: int | None = None  # None: the whole val split; else a fixed seeded subset
    bf16: bool = False  # bf16 autocast (CPU AMX / GPU); the paper's settings train in fp32
    width: int = PAPER_WIDTH  # the mviqa model's ResNet-18 base width (``judges.policy.resnet18_gn``)


@dataclass(frozen=True)
class DecisionTraining(_EpochTraining):
    """How a decision model (and its confidence generator) is trained on the distorted train split."""

    epochs: int
    batch: int
    lr: float
    generator_lr: float = 1e-3
    weight_decay: float = 1e-4
    samples_per_epoch: int | None = None  # None: the whole train split each epoch
    val_samples: int | None = None  # fixed seeded subsets; None: the whole split
    test_samples: int | None = None
    bf16: bool = False
    width: int = PAPER_WIDTH  # the decision model's ResNet-18 base width (``judges.policy.resnet18_gn``)


@dataclass(frozen=True)
class ShippedJudge:
    """A judge this project trained once and ships (``judges.frozen``): pinned by its file's SHA-256."""

    seed: int
    key: str  # ``judges.reference.description_key`` of the configuration it was trained from
    sha256: str  # of the shipped file
    fp32_sha256: str  # of the checkpoint ``myrmb train-reference-policy`` wrote, before ``freeze``


@dataclass(frozen=True)
class TaskNumbers:
    """One task's row of a preset. A preset builds where every task has ``references`` and ``judge``."""

    references: int | None = None  # reference samples of the task in a build
    judge: PolicyTraining | None = None  # how the task's judge is trained in a build
    iqa: IQATraining | None = None  # the learned IQA model (``train-iqa``)
    decision: DecisionTraining | None = None  # the decision models (``train-policy`` / ``experiment``)
    shipped: tuple[ShippedJudge, ...] = ()  # the judges that ship for this build (``judges.frozen``)


KINDS = {"build": "references", "iqa": "iqa", "decision": "decision"}  # a kind of run -> the field it needs


@dataclass(frozen=True)
class Preset:
    name: str
    tasks: dict[str, TaskNumbers] = field(default_factory=dict)  # task name -> its row
    types: tuple[str, ...] = PAPER_TYPES
    levels: tuple[int, ...] = tuple(range(1, MAX_LEVEL + 1))
    split: tuple[float, float, float] = (0.6, 0.2, 0.2)  # train / val / test, by reference
    chunk: int = 16  # references processed together (memory is bounded by this, not by the dataset size)
    judges: int = 1  # judges per task of a build by default (the paper preset: the shipped panel's 3)

    def numbers(self, task: str, kind: str):
        """``task``'s numbers for a run of ``kind`` (build, iqa or decision) under this preset."""
        row = self.tasks.get(task)
        value = None if row is None else getattr(row, KINDS[kind])
        if value is None:
            valid = ", ".join(names(kind, task)) or "none"
            raise MyRMBError(f"unknown {kind} preset {self.name!r} for task {task}; valid presets: {valid}")
        return value

    def count(self, task: str) -> int:
        """Reference samples of ``task`` in a build of this preset."""
        return self.numbers(task, "build")

    def policy(self, task: str) -> PolicyTraining:
        """How ``task``'s judge is trained in a build of this preset."""
        self.numbers(task, "build")
        return self.tasks[task].judge

    def to_dict(self) -> dict:
        """What a build records of its preset (the file's ``config`` attribute)."""
        built = [t for t, row in self.tasks.items() if row.references is not None]
        return {
            "name": self.name,
            "types": list(self.types),
            "levels": list(self.levels),
            "split": list(self.split),
            "chunk": self.chunk,
            "judges": self.judges,
            "references": {t: self.count(t) for t in built},
            "policy": {t: asdict(self.policy(t)) for t in built},
        }


PRESETS: dict[str, Preset] = {}


def register_preset(preset: Preset) -> Preset:
    if preset.name in PRESETS:
        raise MyRMBError(f"preset {preset.name!r} is already registered")
    PRESETS[preset.name] = preset
    return preset


def add_task_numbers(task: str, numbers: dict[str, TaskNumbers]) -> None:
    """A new task's row of each preset it runs in (``register_task(spec, numbers=...)``)."""
    unknown = [p for p in numbers if p not in PRESETS]
    if unknown:
        raise MyRMBError(f"task {task!r}: unknown presets {', '.join(unknown)}; valid: {', '.join(PRESETS)}")
    for name, row in numbers.items():
        PRESETS[name].tasks[task] = row


def names(kind: str, task: str | None = None) -> tuple[str, ...]:
    """The presets that can run ``kind`` (for ``task``, or for every task that has a row in any)."""

    def runs(p: Preset) -> bool:
        tasks = [task] if task else list(p.tasks)
        rows = [p.tasks.get(t, TaskNumbers()) for t in tasks]
        return bool(rows) and all(getattr(row, KINDS[kind]) is not None for row in rows)

    return tuple(name for name, p in PRESETS.items() if runs(p))


def get_preset(name: str) -> Preset:
    """A build preset."""
    if name not in names("build"):
        raise MyRMBError(f"unknown preset {name!r}; valid presets: {', '.join(names('build'))}")
    return PRESETS[name]


def get_iqa_preset(name: str, task: str) -> IQATraining:
    """How the learned IQA model of ``task`` is trained under ``myrmb train-iqa --preset name``."""
    return PRESETS.get(name, Preset(name)).numbers(task, "iqa")  # an unknown name: its refusal


def get_decision_preset(name: str, task: str) -> DecisionTraining:
    """How ``task``'s decision models are trained under ``train-policy`` / ``experiment --preset name``."""
    return PRESETS.get(name, Preset(name)).numbers(task, "decision")


def samples(preset: Preset) -> int:
    """Samples of a build of ``preset``: every reference and its distorted versions."""
    return sum(preset.count(t) for t in preset.tasks) * (1 + len(preset.types) * len(preset.levels))


# --- the table ------------------------------------------------------------------------------------------
# Judges: AdamW, batch 32, a one-cycle schedule with peak lr 1e-3, on clean samples rendered once, deeply
# supervised (``judges.policy.ViewReadouts``, without which the high level never learnt Perturb); 500 steps,
# the fewest that keep them competent (docs/history.md).
_TINY_JUDGE = PolicyTraining(n_train=48, n_val=24, steps=4, batch=8, lr=1e-3, width=TINY_WIDTH)
# The learned IQA model. The paper: 100 epochs; batch 128, lr 3e-4 high level; 256, 1e-3 low. ``cpu`` is
# sized to train in under 20 minutes on a 2-core CPU with AMX (bf16): batch 32, lr 3e-4, 6 epochs, each a
# fresh seeded subset of the train split (about a sixth / a quarter of it), validation on a fixed subset.
_CPU_IQA = IQATraining(epochs=6, batch=32, lr=3e-4, samples_per_epoch=3072, val_samples=768, bf16=True)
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
_PAPER_JUDGE = PolicyTraining(n_train=6000, n_val=400, steps=500, batch=32, lr=1e-3, width=JUDGE_WIDTH)

# The shipped panel, version 1 (``judges.frozen.PANEL_VERSION``): three width-32 judges per task of the
# default build (synthetic world, paper preset, seed 0: seeds 0, 1, 2), each trained by ``myrmb
# train-reference-policy --seed S`` on 2 threads with the kernels pinned to AVX2 (``judges/make.sh``), on a
# 2-core AMD EPYC (AVX2, no AVX-512), 2026-12-23.
# Judge 0 of each task is the single judge of toolkit 0.2's default build (its fp32 SHA-256 is that one).
_SHIPPED = {
    "high": (
        ShippedJudge(
            0,
            "e25511cb023577b6",
            "b45b7e7f3a4e8ac62af5a3fef0dd6469d142fa12e7d33d95b762644db7673815",
            "2eabb1c912e82365d0f78007893c6a773f498f30ec941a725741de422f2897aa",
        ),
        ShippedJudge(
            1,
            "61e2c3d2018d6dc3",
            "47928f209d81fe90041028420acc3c386f878935c678a0819fa86ed14ee03a70",
            "2d62076718f5988dd13db517841c39dadb0db3a02534a9f5e66b58235327e030",
        ),
        ShippedJudge(
            2,
            "1b3e51656e576576",
            "a2bdd200836ab75205e9b1107f286bb3625b37af22f897bf557953e1fb261f76",
            "23d321890bf62ac0d23c3b8a63fb9565f20530bcc633da5e77352d8cd1ef4ee8",
        ),
    ),
    "low": (
        ShippedJudge(
            0,
            "efe77df95578e5de",
            "1eed66b49612e5d6456460232883a0a8c526696c7436757cd0b8c584be9446dd",
            "e5e6c7d518f1cb6596b24a23963712b13071f354c5c6c9d456408685251a43a8",
        ),
        ShippedJudge(
            1,
            "09a1b61d35c5536d",
            "3a3359ca39cd3317b2b51e2b023348bafa0ba728c0810dd062f5ca98609ef878",
            "50ce1c761c9dc1252a9022051268347b6643a3b57e1e148036a06dd1c554c2b7",
        ),
        ShippedJudge(
            2,
            "3a38afa9e680a3af",
            "d2405420ea955b74cd030b0d6f92732f26ff3b49eb3187833900d553b4529ea3",
            "2a0dc2c0b0ef4a8c2ffda848015e9c2b1a91781d266a722a7abff5f59d71521e",
        ),
    ),
}

register_preset(
    Preset(
        "paper",
        judges=3,
        tasks={
            "high": TaskNumbers(
                references=1192,
                judge=_PAPER_JUDGE,
                iqa=IQATraining(epochs=100, batch=128, lr=3e-4),
                decision=DecisionTraining(epochs=100, batch=128, lr=3e-4),
                shipped=_SHIPPED["high"],
            ),
            "low": TaskNumbers(
                references=1000,
                judge=replace(_PAPER_JUDGE, n_train=5000),
                iqa=IQATraining(epochs=100, batch=256, lr=1e-3),
                decision=DecisionTraining(epochs=100, batch=256, lr=1e-3),
                shipped=_SHIPPED["low"],
            ),
        },
    )
)
register_preset(
    Preset(
        "cpu",
        tasks={
            "high": TaskNumbers(
                iqa=IQATraining(
                    epochs=6, batch=32, lr=3e-4, samples_per_epoch=3072, val_samples=768, bf16=True
                ),
                decision=_CPU_DECISION,
            ),
            "low": TaskNumbers(
                iqa=IQATraining(
                    epochs=6, batch=32, lr=3e-4, samples_per_epoch=4096, val_samples=1024, bf16=True
                ),
                decision=_CPU_DECISION,
            ),
        },
    )
)
register_preset(
    Preset(
        "tiny",
        chunk=4,
        tasks={
            task: TaskNumbers(references=10, judge=_TINY_JUDGE, iqa=_TINY_IQA, decision=_TINY_DECISION)
            for task in ("high", "low")
        },
    )
)

# The names the command line offers (``cli.options``), of the built-in tasks' presets.
BUILD_PRESETS = names("build")
IQA_PRESETS = names("iqa")
DECISION_PRESETS = names("decision")
