"""Reference sources, looked up by name: ``get_source("synthetic")``."""

from __future__ import annotations

from myrmb_data.errors import MyRMBError
from myrmb_data.sources.base import ReferenceBatch, ReferenceSource


def _synthetic(arg: str | None) -> ReferenceSource:
    from myrmb_data.sources.synthetic import SyntheticSource

    if arg:
        raise MyRMBError(f"source 'synthetic' takes no path, got {arg!r}")
    return SyntheticSource()


SOURCES = {"synthetic": _synthetic}


def get_source(spec: str = "synthetic") -> ReferenceSource:
    """The source named by ``spec``: ``NAME`` or ``NAME:PATH``."""
    name, _, arg = spec.partition(":")
    if name not in SOURCES:
        raise MyRMBError(f"unknown source {name!r}; valid sources: {', '.join(SOURCES)}")
    return SOURCES[name](arg or None)


__all__ = ["ReferenceBatch", "ReferenceSource", "SOURCES", "get_source"]
