"""How each kind of model is trained: the dataclasses a preset fills in (``presets`` names the build
presets, ``tasks`` holds each task's numbers in them) and the model widths they refer to."""

from __future__ import annotations

from dataclasses import asdict, dataclass

# The ResNet-18's base width of every model (``policy.resnet18_gn``): the paper's 64, whose pooled
# feature has 8 x 64 = 512 channels.
PAPER_WIDTH = 64
# The default build's judges are ResNet-18s of half that width: as competent as the full width, at less
# than half its cost, and the narrowest whose low-level judge keeps its accuracy (docs/history.md).
JUDGE_WIDTH = 32
# Every model of the ``tiny`` presets (a smoke run: a few training steps, judges no better than chance)
# is a width-16 ResNet-18, a 16th of the paper's width's convolution work, so a tiny build and the test
# suite take seconds per model, not minutes.
TINY_WIDTH = 16
DECISION_CPU_WIDTH = 16  # the ``cpu`` decision preset's models (``tasks``: why)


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
    width: int = PAPER_WIDTH  # the mviqa model's ResNet-18 base width (``policy.resnet18_gn``)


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
    width: int = PAPER_WIDTH  # the decision model's ResNet-18 base width (``policy.resnet18_gn``)
