"""A build edited as an adversary who knows the format would edit it: its digests recomputed."""

from pathlib import Path

import h5py

from myrmb_data.store import attrs_digest, content_digest


def redigest(path: Path) -> None:
    """Recompute both digests, as an editor who knows the format would."""
    with h5py.File(path, "r+") as f:
        f.attrs["content_digest"] = content_digest(f)
        f.attrs["attrs_digest"] = attrs_digest(f)


def edited(path: Path, change) -> Path:
    """``change(f)`` made on the file ``path`` in place, its digests recomputed."""
    with h5py.File(path, "r+") as f:
        change(f)
    redigest(path)
    return path
