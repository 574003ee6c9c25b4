"""Seeded random streams keyed by stable ids.

Every random draw in the toolkit comes from ``rng(seed, *ids)``: the stream depends only on the
dataset seed and the ids (task, reference index, distortion type, level, view), never on the
order in which work is done, so any one sample can be regenerated alone and a sharded build
matches a single-machine one.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4096)
def _text_key(part: str) -> int:
    # Hashed with SHA-256, not Python's hash, so the key is the same in every process.
    return int.from_bytes(hashlib.sha256(part.encode()).digest()[:4], "little")


def _key(part: int | str) -> int:
    if isinstance(part, (int, np.integer)):
        if part < 0:
            raise ValueError(f"seed ids must be non-negative, got {part}")
        return int(part)
    return _text_key(str(part))


def seed_sequence(seed: int, *ids: int | str) -> np.random.SeedSequence:
    """The SeedSequence of stream ``ids`` under dataset ``seed``."""
    return np.random.SeedSequence(entropy=_key(seed), spawn_key=tuple(_key(i) for i in ids))


def rng(seed: int, *ids: int | str) -> np.random.Generator:
    """A PCG64 generator for stream ``ids`` under dataset ``seed``."""
    return np.random.default_rng(seed_sequence(seed, *ids))


def shuffled(n: int, limit: int | None, seed: int, *ids: int | str) -> np.ndarray:
    """The first ``limit`` (all with None) of a seeded permutation of ``range(n)``: an epoch's order,
    or a fixed random subset of a split."""
    order = rng(seed, *ids).permutation(n)
    return order if limit is None else order[: min(limit, n)]
