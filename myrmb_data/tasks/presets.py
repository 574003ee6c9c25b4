"""Build presets: what a build of each size holds (its distortions, levels, split and chunk), looked up
with ``get_preset(name)``; each task's numbers in a preset (references, judge training, the learned IQA
model's and the decision models' training) are the task's own (``tasks.TaskSpec``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from myrmb_data.core.errors import MyRMBError
from myrmb_data.distortions import MAX_LEVEL, PAPER_TYPES
from myrmb_data.tasks import TASKS, task_spec
from myrmb_data.tasks.recipes import (  # noqa: F401  (re-exported: the names callers know presets by)
    DECISION_CPU_WIDTH,
    JUDGE_WIDTH,
    PAPER_WIDTH,
    TINY_WIDTH,
    DecisionTraining,
    IQATraining,
    PolicyTraining,
)

# The precision of the judges' training and the label embeddings by default. fp32 gives the same dataset on
# every CPU (with ``kernels.pin``); ``bf16`` (or ``auto``: bf16 where the CPU or GPU computes it in
# hardware) is an opt-in for speed, recorded in the file, whose judges and labels are another dataset's
# (``benchmarks/label_precision.py`` measures what it moves).
LABEL_PRECISION = "fp32"


@dataclass(frozen=True)
class Preset:
    name: str
    types: tuple[str, ...] = PAPER_TYPES
    levels: tuple[int, ...] = tuple(range(1, MAX_LEVEL + 1))
    split: tuple[float, float, float] = (0.6, 0.2, 0.2)  # train / val / test, by reference
    chunk: int = 16  # references processed together (memory is bounded by this, not by the dataset size)
    judges: int = 1  # judges per task of a build by default (the paper preset: the shipped panel's 3)

    def count(self, task: str) -> int:
        """Reference samples of ``task`` in a build of this preset."""
        return task_spec(task).build_numbers(self.name).references

    def policy(self, task: str) -> PolicyTraining:
        """How ``task``'s judge is trained in a build of this preset."""
        return task_spec(task).build_numbers(self.name).policy

    def to_dict(self) -> dict:
        return {
            **asdict(self),
            "references": {t: self.count(t) for t in TASKS},
            "policy": {t: asdict(self.policy(t)) for t in TASKS},
        }


PRESETS: dict[str, Preset] = {"paper": Preset("paper", judges=3), "tiny": Preset("tiny", chunk=4)}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise MyRMBError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}") from None


# The presets of ``train-iqa`` and of ``train-policy`` / ``experiment``: every task has its numbers in each.
IQA_PRESETS = ("paper", "cpu", "tiny")
DECISION_PRESETS = ("paper", "cpu", "tiny")


def get_iqa_preset(name: str, task: str) -> IQATraining:
    """How the learned IQA model of ``task`` is trained under ``myrmb train-iqa --preset name``."""
    return task_spec(task).preset_numbers("iqa", name)


def get_decision_preset(name: str, task: str) -> DecisionTraining:
    """How ``task``'s decision models are trained under ``train-policy`` / ``experiment --preset name``."""
    return task_spec(task).preset_numbers("decision", name)
