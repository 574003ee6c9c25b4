"""What an evaluation is given: ``EvalConfig``, what is scored on one task and how its scores meet the
labels, with the ``MethodOptions`` of how a method runs (``iqa.base``); and ``IQAConfig``, a learned
IQA model. Each field carries its help and its choices, taken
from their owners (``core.config``): ``myrmb eval-iqa``'s options are generated from these dataclasses
and ``evaluate(dataset, task, cfg)`` takes the one object, so a new setting is one field here."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from myrmb_data.core.config import check_settings, option
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.iqa.base import FITS, NORMALISATIONS, VIEW_POOLS, MethodOptions
from myrmb_data.iqa.builtins import BUILTINS
from myrmb_data.store import SPLITS
from myrmb_data.tasks import TASKS, task_help, task_spec
from myrmb_data.tasks.presets import PAPER_WIDTH, check_width

ALL_SPLITS = "all"
METHOD_HELP = (
    f"an IQA method: a built-in ({', '.join(m.name for m in BUILTINS if not m.checkpoint)}), learned (with "
    "--checkpoint) or pyiqa:NAME (any pyiqa metric); `myrmb methods --ready` lists what runs here"
)
NORMALISATION_HELP = (
    "scores onto the labels' scale for RMSE: paper (min-max only where a method's scores are not already "
    "in [0, 1], higher better) or minmax (every method)"
)


@dataclass(frozen=True)
class EvalConfig:
    """What ``evaluate`` scores on one task (a method, or a predictions file) and how: the split, the
    views' pooling, the fit before PLCC and RMSE, the normalisation, the bootstrap, the labels."""

    method: str | None = option(None, METHOD_HELP)
    predictions: Path | None = option(None, "CSV sample_id,score of an external method")
    # the predictions' direction (a method's own is declared with it)
    higher_is_better: bool = option(
        True, "with --predictions: lower = better", flag="--lower-is-better", negate=True
    )
    split: str | None = option("test", "the split to score", choices=(*SPLITS, ALL_SPLITS))
    opts: MethodOptions = field(default_factory=MethodOptions)
    view_pool: str = option("mean", "pool the views' scores", choices=VIEW_POOLS, label="view pool")
    fit: str = option("none", "the fit before PLCC and RMSE", choices=FITS)
    normalisation: str = option("paper", NORMALISATION_HELP, choices=NORMALISATIONS, flag="--normalise")
    n_boot: int = option(
        1000, "bootstrap resamples over references (0: none)", minimum=0, maximum=100_000, flag="--bootstrap"
    )
    include_references: bool = option(False, "score the references too")
    labels: Path | None = option(
        None, "score against these labels (task,sample_id,q; `myrmb judge-agreement --out`)"
    )

    def __post_init__(self) -> None:
        if self.split is None:  # None and "all" are the same: every split
            object.__setattr__(self, "split", ALL_SPLITS)
        check_settings(self)
        if (self.method is None) == (self.predictions is None):
            raise MyRMBError(f"give exactly one of {setting('method')} and {setting('predictions')}")

    @property
    def rows_split(self) -> str | None:
        """The split whose rows are scored; None: every split."""
        return None if self.split == ALL_SPLITS else self.split


MODELS = ("mviqa", "clipiqa+")  # the learned IQA models (``iqa.learned``)


@dataclass(frozen=True)
class IQAConfig:
    """A learned IQA model: which one, for which task, on which inputs (``myrmb train-iqa``)."""

    task: str = option(help=task_help(), cli_default=next(iter(TASKS)), choices=lambda: tuple(TASKS))
    model: str = option(
        "mviqa", "mviqa (the paper's model) or clipiqa+ (fine-tune)", choices=MODELS, label="IQA model"
    )
    multimodal: bool = option(False, "also feed z (and the skill history)")
    # mviqa's ResNet-18 base width; ``train_iqa`` takes it from the preset
    width: int = option(PAPER_WIDTH, "mviqa's ResNet-18 base width", cli=False)

    def __post_init__(self) -> None:
        task_spec(self.task)
        check_settings(self)
        if self.model == "clipiqa+" and self.multimodal:
            raise MyRMBError(f"{setting('multimodal', True)} applies to the mviqa model only, not clipiqa+")
        check_width(self.width)

    @property
    def views(self) -> tuple[str, ...]:
        return task_spec(self.task).views

    @property
    def input_keys(self) -> tuple[str, ...]:
        keys = tuple(f"images/{v}" for v in self.views)
        if self.multimodal:
            keys += task_spec(self.task).input_names  # z and, at the high level, the skill history
        return keys

    def to_dict(self) -> dict:
        return asdict(self)
