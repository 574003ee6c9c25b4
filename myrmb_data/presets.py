"""Build presets: every number a build depends on, in one place. Look one up with ``get_preset(name)``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from myrmb_data.distortions import BUILTIN_TYPES, MAX_LEVEL
from myrmb_data.errors import MyRMBError

# The ResNet-18's base width of every model (``policy.resnet18_gn``): the paper's 64, whose pooled
# feature has 8 x 64 = 512 channels.
PAPER_WIDTH = 64
# The default build's judges are ResNet-18s of half that width. Measured on the 2-core AVX2 CPU (fp32),
# each a default build from an empty cache (issue 18): width 64 took 60 min, 32 took 26 min 3 s and 16
# 12 min 22 s. At 32 the judges are as competent as at 64 (accuracy 0.984, every recall >= 0.98; MAE
# 0.085 against the median action's 0.209) and a label means more per sample (low level: Spearman of ED
# with the rise of the action error 0.475 against 0.380; high level: AUC for right-to-wrong 0.976
# against 0.952). At 16 the low-level judge is worse (MAE 0.101, Spearman 0.413) and the high level's
# worst cell costs 16 accuracy points, not 22.
JUDGE_WIDTH = 32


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
    width: int = PAPER_WIDTH  # the ResNet-18s' base width (``policy.resnet18_gn``)


# The precision of the judges' training and the label embeddings by default. fp32 gives the same dataset on
# every CPU (with ``kernels.pin``); ``bf16`` (or ``auto``: bf16 where the CPU or GPU computes it in
# hardware) is an opt-in for speed, recorded in the file: on a CPU with AMX it halved the labelling time
# (418 + 229 s against 820 + 453 s) and moved no baseline's test SRCC or PLCC by more than 0.0006
# (``benchmarks/label_precision.py``), but its judges and labels are another dataset's.
LABEL_PRECISION = "fp32"


@dataclass(frozen=True)
class Preset:
    name: str
    n_high: int  # reference samples per task
    n_low: int
    types: tuple[str, ...] = BUILTIN_TYPES
    levels: tuple[int, ...] = tuple(range(1, MAX_LEVEL + 1))
    split: tuple[float, float, float] = (0.6, 0.2, 0.2)  # train / val / test, by reference
    # AdamW, batch 32, one-cycle schedule with peak lr 1e-3, on clean samples rendered once, deeply
    # supervised (``policy.ViewReadouts``). Measured on the 2-core CPU (world version 4): without the
    # readouts and the MLP-input LayerNorm, 600 steps taught the high level everything but Perturb
    # (recall 0.00); with them, step 200 of a 1,000-step run already had accuracy 0.89 and Perturb
    # recall 0.91 (issue 18). Fewer steps do not keep the judges competent: 300 (world version 5, width 64, a
    # default build otherwise unchanged) gave accuracy 0.822 with Perturb recall 0.26 against 0.979 and
    # 0.99 at 500, and a low-level MAE of 0.097 against 0.083.
    policy_high: PolicyTraining = field(
        default_factory=lambda: PolicyTraining(6000, 400, 500, 32, 1e-3, width=JUDGE_WIDTH)
    )
    policy_low: PolicyTraining = field(
        default_factory=lambda: PolicyTraining(5000, 400, 500, 32, 1e-3, width=JUDGE_WIDTH)
    )
    chunk: int = 16  # references processed together (memory is bounded by this, not by the dataset size)

    def count(self, task: str) -> int:
        return {"high": self.n_high, "low": self.n_low}[task]

    def policy(self, task: str) -> PolicyTraining:
        return {"high": self.policy_high, "low": self.policy_low}[task]

    def to_dict(self) -> dict:
        return asdict(self)


# Every model of the ``tiny`` presets (a smoke run: a few training steps, judges no better than chance)
# is a width-16 ResNet-18, a 16th of the paper's width's convolution work, so a tiny build and the test
# suite take seconds per model, not minutes.
TINY_WIDTH = 16

PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", 1192, 1000),
    "tiny": Preset(
        "tiny",
        10,
        10,
        policy_high=PolicyTraining(48, 24, 4, 8, 1e-3, width=TINY_WIDTH),
        policy_low=PolicyTraining(48, 24, 4, 8, 1e-3, width=TINY_WIDTH),
        chunk=4,
    ),
}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise MyRMBError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}") from None


# --- learned IQA training (``myrmb train-iqa``) ------------------------------------------------------


@dataclass(frozen=True)
class IQATraining:
    """How a learned IQA model is trained on a MyRMB build (train split; best val loss is kept)."""

    epochs: int
    batch: int
    lr: float
    weight_decay: float = 1e-4
    samples_per_epoch: int | None = None  # None: the whole train split each epoch; else a seeded subset
    val_samples: int | None = None  # None: the whole val split; else a fixed seeded subset
    bf16: bool = False  # bf16 autocast (CPU AMX / GPU); the paper's settings train in fp32
    width: int = PAPER_WIDTH  # the mviqa model's ResNet-18 base width (``policy.resnet18_gn``)

    def steps(self) -> int | None:
        """Optimiser steps of the whole run (a progress bar's total); None where it depends on the data."""
        return self.epochs * -(-self.samples_per_epoch // self.batch) if self.samples_per_epoch else None

    def to_dict(self) -> dict:
        return asdict(self)


# The paper (section on implementation details): 100 epochs; batch 128, lr 3e-4 high level; 256, 1e-3 low.
# ``cpu`` is sized to train in under 20 minutes on a 2-core CPU with AMX (27 high / 40 low samples/s at
# batch 32, bf16): batch 32 and lr 3e-4 for both; 6 epochs, each a fresh seeded subset of the train split
# (3,072 high / 4,096 low samples, about a sixth / a quarter of it); validation on a fixed subset.
# On a 2-core AVX2-only CPU it trains and validates in fp32 (measured 42 / 38 min while validation still
# ran in emulated bf16, about a third of that time; fp32 validation is 7.9x faster there).
IQA_PRESETS: dict[str, dict[str, IQATraining]] = {
    "paper": {"high": IQATraining(100, 128, 3e-4), "low": IQATraining(100, 256, 1e-3)},
    "cpu": {
        "high": IQATraining(6, 32, 3e-4, samples_per_epoch=3072, val_samples=768, bf16=True),
        "low": IQATraining(6, 32, 3e-4, samples_per_epoch=4096, val_samples=1024, bf16=True),
    },
    "tiny": {
        t: IQATraining(3, 8, 1e-3, samples_per_epoch=24, val_samples=16, width=TINY_WIDTH)
        for t in ("high", "low")
    },
}


def get_iqa_preset(name: str, task: str) -> IQATraining:
    try:
        return IQA_PRESETS[name][task]
    except KeyError:
        raise MyRMBError(f"unknown IQA preset {name!r}; valid presets: {', '.join(IQA_PRESETS)}") from None


# --- decision models of the confidence framework (``myrmb train-policy``, ``myrmb experiment``) -------


@dataclass(frozen=True)
class DecisionTraining:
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
    width: int = PAPER_WIDTH  # the decision model's ResNet-18 base width (``policy.resnet18_gn``)

    def steps(self) -> int | None:
        """Optimiser steps of the whole run (a progress bar's total); None where it depends on the data."""
        return self.epochs * -(-self.samples_per_epoch // self.batch) if self.samples_per_epoch else None

    def to_dict(self) -> dict:
        return asdict(self)


# The paper: 100 epochs; batch 128, lr 3e-4 high level; 256, 1e-3 low level (its implementation details).
# ``cpu`` is sized so that `myrmb experiment decision --seeds 3` (3 variants + the quality-embedding run,
# 2 tasks, 3 seeds: 24 trainings) runs in about an hour on a 2-core CPU, with decision models that learn
# from their inputs: ResNet-18s of width 16 (``DECISION_CPU_WIDTH``), 3 epochs of 3,200 samples, batch 32
# (300 steps), bf16 where the CPU has it; validation on 256 and test on 1,200 fixed samples. The previous
# ``cpu`` preset (width 64, 3 epochs of 640 samples: 60 steps) learnt nothing on the low level: every
# variant's MAE was worse than the median action's (0.214-0.220 against 0.189), so its comparison carried
# no information. Measured on the 2-core AVX2 CPU (fp32, default build f89ba0f2): the experiment took
# 58 min, and every run of every variant beat the input-blind predictor (accuracy 0.76-0.87 against the
# majority skill's 0.465, MAE 0.102-0.126 against the median action's 0.189; ``experiments/decision/``).
DECISION_CPU_WIDTH = 16
DECISION_PRESETS: dict[str, dict[str, DecisionTraining]] = {
    "paper": {"high": DecisionTraining(100, 128, 3e-4), "low": DecisionTraining(100, 256, 1e-3)},
    "cpu": {
        t: DecisionTraining(
            3,
            32,
            1e-3,
            samples_per_epoch=3200,
            val_samples=256,
            test_samples=1200,
            bf16=True,
            width=DECISION_CPU_WIDTH,
        )
        for t in ("high", "low")
    },
    "tiny": {
        t: DecisionTraining(
            2, 8, 1e-3, samples_per_epoch=16, val_samples=16, test_samples=24, width=TINY_WIDTH
        )
        for t in ("high", "low")
    },
}


def get_decision_preset(name: str, task: str) -> DecisionTraining:
    try:
        return DECISION_PRESETS[name][task]
    except KeyError:
        raise MyRMBError(f"unknown preset {name!r}; valid presets: {', '.join(DECISION_PRESETS)}") from None
