"""What a build is given: ``BuildConfig``, checked once when it is made (the command line, the Python
API and every shard of a Dask build make the same one). Each field carries its help and choices
(``core.config``): ``myrmb build-dataset``'s options are generated from it and the file records it."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

from myrmb_data.core.config import check_device, check_settings, option
from myrmb_data.core.devices import DEVICE_HELP, PRECISIONS, resolve_precision
from myrmb_data.store import COMPRESSIONS, DEFAULT_COMPRESSION, MAX_JUDGES
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import BUILD_PRESETS, LABEL_PRECISION, PRESETS, Preset, get_preset, samples

MAX_LABEL_THREADS = 256  # more than the cores only to reproduce a file labelled on a larger machine
SOURCE_HELP = "synthetic (synthetic:v6: another world version), luo-raw:PATH, rlds:PATH, or " + ",".join(
    f"{t}=SPEC" for t in TASKS
)
PRESET_HELP = "; ".join(f"{p}: {samples(PRESETS[p]):,} samples" for p in BUILD_PRESETS)
PRECISION_HELP = (
    "of the judges' training and the labels: fp32 (the same dataset on every CPU), bf16, or auto "
    "(bf16 where the hardware has it); bf16 and auto build another dataset"
)
JUDGES_HELP = (
    "judges per task, of seeds SEED..SEED+K-1 (default: the preset's, paper 3, tiny 1; with checkpoints "
    "given, as many as given); with K > 1 the label is the panel's (each judge's ED over its spread, "
    "averaged) and every judge's ED is stored"
)
TRAIN_JUDGES_HELP = (
    "train the judges (or take them from the cache) even where the shipped judges were trained for this "
    "build (myrmb weights status lists them)"
)


@dataclass(frozen=True)
class BuildConfig:
    """A build's configuration; ``preset`` is a ``Preset`` or its name."""

    source: str = option(help=SOURCE_HELP, cli_default="synthetic")
    preset: Preset = option(help=PRESET_HELP, choices=BUILD_PRESETS, cli_default="paper")
    seed: int = option(0, "dataset seed", minimum=0)
    # of the judges' training and the label embeddings; ``auto`` is resolved for ``device``
    precision: str = option(LABEL_PRECISION, PRECISION_HELP, choices=PRECISIONS)
    compression: str = option(DEFAULT_COMPRESSION, "image compression", choices=tuple(COMPRESSIONS))
    # their last bits depend on it (recorded)
    label_threads: int = option(
        2, "torch threads of the label embeddings", minimum=1, maximum=MAX_LABEL_THREADS
    )
    trust_pickle: bool = option(False, "allow pickled source files (luo-raw): they can run code")
    # of the policies' training and the label embeddings (recorded as ``label_device``)
    device: str = option("cpu", DEVICE_HELP, cli_default="auto", check=check_device)
    # per task: judges of seeds seed .. seed + judges - 1; None: as many as the checkpoints given to
    # the build, else the preset's (``panel``); more than one labels by the panel
    judges: int | None = option(None, JUDGES_HELP, minimum=1, maximum=MAX_JUDGES)
    train_judges: bool = option(False, TRAIN_JUDGES_HELP)

    def __post_init__(self) -> None:
        if isinstance(self.preset, str):
            object.__setattr__(self, "preset", get_preset(self.preset))
        check_settings(self)
        # resolved once, here, so that every shard and the file record the precision actually used
        object.__setattr__(self, "precision", resolve_precision(self.precision, self.device))

    def sized(self, given: Iterable[int]) -> BuildConfig:
        """This config with its panel's size set: ``judges``, else as large as the most checkpoints
        given for a task (``given``: how many for each), else the preset's."""
        if self.judges is not None:
            return self
        most = max(given, default=0)
        return replace(self, judges=most or self.preset.judges)

    @property
    def panel(self) -> int:
        """Judges per task: ``judges``, or the preset's."""
        return self.judges if self.judges is not None else self.preset.judges

    @property
    def per_reference(self) -> int:
        return 1 + len(self.preset.types) * len(self.preset.levels)
