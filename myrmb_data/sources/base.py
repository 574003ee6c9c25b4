"""The interface every reference source implements: batches of reference samples as named arrays."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.tasks import TaskSpec, task_spec

# Where each reference came from, stored beside it: the episode and the step inside it.
PROVENANCE = {"episode": np.dtype(np.int32), "step": np.dtype(np.int32)}


@dataclass
class ReferenceBatch:
    """N reference samples of one task: ``arrays`` maps each feature name of the task to an (N, ...) array."""

    task: str
    arrays: dict[str, np.ndarray]
    provenance: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def spec(self) -> TaskSpec:
        return task_spec(self.task)

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def check(self, origin: str = "reference batch") -> ReferenceBatch:
        """Raise MyRMBError unless every feature is present with its dtype and shape."""
        n = len(self)
        for feat in self.spec.all_features:
            if feat.name not in self.arrays:
                raise MyRMBError(f"{origin}: missing feature {feat.name!r}")
            a = self.arrays[feat.name]
            if a.dtype != feat.dtype or a.shape != (n, *feat.shape):
                raise MyRMBError(
                    f"{origin}: feature {feat.name!r} has dtype {a.dtype} shape {a.shape}, "
                    f"expected {feat.dtype} shape {(n, *feat.shape)}"
                )
        for key, dtype in PROVENANCE.items():
            if key in self.provenance and (
                self.provenance[key].dtype != dtype or len(self.provenance[key]) != n
            ):
                raise MyRMBError(f"{origin}: provenance {key!r} must be {dtype} of length {n}")
        return self

    @staticmethod
    def concat(batches: Sequence[ReferenceBatch]) -> ReferenceBatch:
        task = batches[0].task
        arrays = {k: np.concatenate([b.arrays[k] for b in batches]) for k in batches[0].arrays}
        prov = {k: np.concatenate([b.provenance[k] for b in batches]) for k in batches[0].provenance}
        return ReferenceBatch(task, arrays, prov)


@dataclass
class Episode:
    """One source episode, every frame in step order: what the LeRobot export writes as a demonstration.

    ``arrays`` maps each feature of the task to a (T, ...) array, frame t being step t of the episode
    (the ``step`` a reference records); frame t is at ``t / fps`` seconds, and ``timing`` says what that
    time means."""

    task: str
    episode: int
    arrays: dict[str, np.ndarray]
    fps: int
    timing: str

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))


class ReferenceSource(Protocol):
    """A source of reference samples. Sample ``i`` must depend only on (seed, task, stream, i).

    ``stream`` separates disjoint pools: "reference" for the dataset's references, "policy" for the
    clean data the frozen reference policies are trained on.
    """

    name: str

    def describe(self) -> dict[str, str]:
        """What the source is, for the file attributes and the card."""
        ...

    def references(
        self,
        task: str,
        indices: Sequence[int],
        seed: int,
        stream: str = "reference",
        workers: int = 1,
        progress=None,
    ) -> ReferenceBatch: ...


def episodes_of(source) -> Callable[..., Episode]:
    """``source.episode`` (task, episode, seed, stream -> ``Episode``): the whole episodes a source can
    give; one error line for a source that gives sampled frames only."""
    if not callable(getattr(source, "episode", None)):
        raise MyRMBError(
            f"source {getattr(source, 'name', source)!r} gives sampled frames only, not whole episodes "
            "(the synthetic world renders them)"
        )
    return source.episode
