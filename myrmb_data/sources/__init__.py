"""Reference sources, looked up by a spec string: ``get_source("synthetic")``.

- ``synthetic``: the embedded cable-routing world (the default; no download); ``synthetic:v6`` picks a
  version of the world other than the default build's;
- ``luo-raw:PATH``: Luo et al.'s release (pickles: needs ``trust_pickle``), both tasks;
- ``rlds:PATH``: the Open X-Embodiment RLDS copy, low level only;
- ``high=SPEC,low=SPEC``: a source per task, e.g. ``high=luo-raw:/data/luo,low=rlds:/data/oxe``.
"""

from __future__ import annotations

from collections.abc import Sequence

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.sources.base import Episode, ReferenceBatch, ReferenceSource, episodes_of
from myrmb_data.tasks import TASKS


def _synthetic(arg: str | None, trust_pickle: bool = False) -> ReferenceSource:
    from myrmb_data.sources.synthetic import SyntheticSource

    return SyntheticSource(arg) if arg else SyntheticSource()


def _luo(arg: str | None, trust_pickle: bool = False) -> ReferenceSource:
    from myrmb_data.sources.luo import LuoRawSource

    return LuoRawSource(arg, trust_pickle)


def _rlds(arg: str | None, trust_pickle: bool = False) -> ReferenceSource:
    from myrmb_data.sources.rlds import RLDSSource

    return RLDSSource(arg, trust_pickle)


SOURCES = {"synthetic": _synthetic, "luo-raw": _luo, "rlds": _rlds}


class PerTaskSource:
    """One source per task (``high=SPEC,low=SPEC``)."""

    name = "per-task"

    def __init__(self, sources: dict[str, ReferenceSource]) -> None:
        self.sources = sources

    def describe(self) -> dict[str, str]:
        return {"source": "per-task", **{t: str(s.describe()) for t, s in self.sources.items()}}

    def references(
        self,
        task: str,
        indices: Sequence[int],
        seed: int,
        stream: str = "reference",
        workers: int = 1,
        progress=None,
    ) -> ReferenceBatch:
        if task not in self.sources:
            raise MyRMBError(f"{setting('source')} gives no source for the {task}-level task")
        return self.sources[task].references(task, indices, seed, stream, workers, progress)

    def episode(self, task: str, episode: int, seed: int, stream: str = "reference") -> Episode:
        if task not in self.sources:
            raise MyRMBError(f"the source gives nothing for the {task}-level task")
        return episodes_of(self.sources[task])(task, episode, seed, stream)


def get_source(spec: str = "synthetic", trust_pickle: bool = False) -> ReferenceSource:
    """The source named by ``spec``: ``NAME``, ``NAME:PATH`` or ``high=SPEC,low=SPEC``."""
    if "=" in spec.split(":", 1)[0]:
        parts = {}
        for item in spec.split(","):
            task, _, sub = item.partition("=")
            if task not in TASKS or not sub:
                raise MyRMBError(f"{setting('source', repr(spec))}: per-task form is high=SPEC,low=SPEC")
            parts[task] = get_source(sub, trust_pickle)
        return PerTaskSource(parts)
    name, _, arg = spec.partition(":")
    if name not in SOURCES:
        raise MyRMBError(f"unknown source {name!r}; valid sources: {', '.join(SOURCES)}")
    return SOURCES[name](arg or None, trust_pickle)


__all__ = ["Episode", "ReferenceBatch", "ReferenceSource", "SOURCES", "episodes_of", "get_source"]
