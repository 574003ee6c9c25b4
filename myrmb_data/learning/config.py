"""What a decision model of the framework is (``myrmb train-policy``): its task, its variant and
whether it takes the IQA model's embedding; each field with its help and choices (``core.config``),
from which the command's options are generated. Free of torch, so that the command line loads fast."""

from __future__ import annotations

from dataclasses import dataclass

from myrmb_data.core.config import check_settings, option
from myrmb_data.tasks import TASKS, task_help, task_spec

# baseline: the plain decision loss; quality: weighted by the IQA model's q^; confidence: weighted by
# the confidence generator trained by policy gradient (the paper's framework)
VARIANTS = ("baseline", "quality", "confidence")


@dataclass(frozen=True)
class DecisionConfig:
    task: str = option(help=task_help(), cli_default=next(iter(TASKS)), choices=lambda: tuple(TASKS))
    variant: str = option("baseline", "the framework's variant", choices=VARIANTS, cli_default="confidence")
    quality_embedding: bool = option(False, "concatenate the IQA model's embedding into the decision model")

    def __post_init__(self) -> None:
        task_spec(self.task)
        check_settings(self)

    @property
    def needs_iqa(self) -> bool:
        return self.variant != "baseline" or self.quality_embedding
