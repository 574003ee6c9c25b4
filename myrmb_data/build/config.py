"""What a build is given: ``BuildConfig``, checked once when it is made (the command line, the Python
API and every shard of a Dask build make the same one)."""

from __future__ import annotations

from dataclasses import dataclass

from myrmb_data.core.devices import resolve_precision
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.store import COMPRESSIONS, DEFAULT_COMPRESSION, MAX_JUDGES
from myrmb_data.tasks.presets import LABEL_PRECISION, Preset

MAX_LABEL_THREADS = 256  # more than the cores only to reproduce a file labelled on a larger machine


@dataclass(frozen=True)
class BuildConfig:
    source: str
    preset: Preset
    seed: int = 0
    # of the judges' training and the label embeddings; ``auto`` is resolved for ``device``
    precision: str = LABEL_PRECISION
    compression: str = DEFAULT_COMPRESSION  # of the images in the file
    label_threads: int = 2  # torch threads of the label embeddings (their last bits depend on it)
    trust_pickle: bool = False  # allow sources whose files are pickles (luo-raw)
    device: str = "cpu"  # policy training and label embeddings (recorded as ``label_device``)
    # per task: judges of seeds seed .. seed + judges - 1 (None: the preset's); >1 labels by the panel
    judges: int | None = None
    # train every judge (or take it from the cache) even where a shipped judge was trained for it
    train_judges: bool = False

    def __post_init__(self) -> None:
        if self.judges is None:
            object.__setattr__(self, "judges", self.preset.judges)
        # resolved once, here, so that every shard and the file record the precision actually used
        object.__setattr__(self, "precision", resolve_precision(self.precision, self.device))
        if self.compression not in COMPRESSIONS:
            raise MyRMBError(f"unknown compression {self.compression!r}; valid: {', '.join(COMPRESSIONS)}")
        if not 1 <= self.label_threads <= MAX_LABEL_THREADS:  # torch.set_num_threads(10**5) segfaults
            raise MyRMBError(
                f"{setting('label_threads')} must be 1..{MAX_LABEL_THREADS}, got {self.label_threads}"
            )
        if not 1 <= self.judges <= MAX_JUDGES:
            raise MyRMBError(f"{setting('judges')} must be 1..{MAX_JUDGES}, got {self.judges}")

    @property
    def per_reference(self) -> int:
        return 1 + len(self.preset.types) * len(self.preset.levels)
