"""What the real-data sources share: which frames become references, and image and array checks.

A real source is a fixed pool of frames, grouped in episodes. ``FramePlan`` orders all frames from the
seed and the episode lengths alone, stratified by episode: frame j of episode e (in a random order
within the episode) gets the key (j + u_e) / L_e with u_e uniform, and frames are sorted by key. Every
prefix of that order then holds each episode in proportion to its length (systematic sampling), so the
first K frames are a stratified draw of K references whatever K the preset asks for, and sample i of
a stream depends only on (seed, task, stream, i) as the source interface requires.

- ``reference``: the first 75% of the order;
- ``policy-val`` / ``policy``: the last 25% (its first tenth held out), the reference policy's own clean
  data, never a reference frame (frame level; episodes are shared, the real data being small). When a
  preset asks for more policy frames than the pool holds, the pool repeats (training samples with
  replacement anyway).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import cv2
import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.seeding import rng
from myrmb_data.tasks import IMAGE_SIZE

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
# Open X-Embodiment's dataset configurations give berkeley_cable_routing (Luo et al.'s routing
# trajectories, in luo-raw and rlds alike) a control frequency of 10 Hz; the primitive selections are one
# frame per decision.
ROUTING_FPS = 10
DECISION_FPS = 1
POLICY_SHARE = 0.25
VAL_SHARE = 0.1


class FramePlan:
    def __init__(self, lengths: Sequence[int], seed: int, task: str, origin: str) -> None:
        self.lengths = np.asarray(lengths, np.int64)
        self.origin = origin
        self._starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        r = rng(seed, "real-frames", task)
        keys, frames = [], []
        for e, n in enumerate(self.lengths):
            n = int(n)
            keys.append((r.permutation(n) + r.random()) / n)
            frames.append(self._starts[e] + np.arange(n))
        keys_a = np.concatenate(keys) if keys else np.zeros(0)
        order = np.concatenate(frames)[np.argsort(keys_a, kind="stable")] if keys else np.zeros(0, np.int64)
        total = len(order)
        n_policy = int(round(POLICY_SHARE * total))
        n_val = max(1, int(round(VAL_SHARE * n_policy))) if n_policy > 1 else 0
        cut = total - n_policy
        self.pools = {
            "reference": order[:cut],
            "policy-val": order[cut : cut + n_val],
            "policy": order[cut + n_val :],
        }

    def frames(self, indices: Sequence[int], stream: str) -> tuple[np.ndarray, np.ndarray]:
        """(episode, step) of each index of ``stream``."""
        stream = "reference" if stream == "preview" else stream  # previews show reference frames
        if stream not in self.pools:
            raise MyRMBError(f"{self.origin}: unknown stream {stream!r}")
        pool = self.pools[stream]
        idx = np.asarray(indices, np.int64)
        if stream == "reference" and len(idx) and idx.max() >= len(pool):
            raise MyRMBError(
                f"{self.origin}: {len(pool)} frames can be references (75% of {len(pool) * 4 // 3}), "
                f"but reference {int(idx.max())} was asked for: use a smaller preset"
            )
        if not len(pool):
            raise MyRMBError(f"{self.origin}: too few frames for a {stream} pool")
        flat = pool[idx % len(pool)]
        ep = np.searchsorted(self._starts, flat, side="right") - 1
        return ep.astype(np.int32), (flat - self._starts[ep]).astype(np.int32)


def check_images(arr, origin: str, key: str, n: int | None = None) -> np.ndarray:
    """An (N, H, W, 3) uint8 array, resized to 128x128 when it is another size; else one error line."""
    a = np.asarray(arr)
    if a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
        raise MyRMBError(
            f"{origin}: key {key!r} is {a.dtype} {a.shape}, expected uint8 (N, H, W, 3) RGB images"
        )
    if n is not None and len(a) != n:
        raise MyRMBError(f"{origin}: key {key!r} has {len(a)} frames, expected {n}")
    if a.shape[1:3] != (IMAGE_SIZE, IMAGE_SIZE):
        a = np.stack([cv2.resize(x, (IMAGE_SIZE, IMAGE_SIZE), interpolation=cv2.INTER_AREA) for x in a])
    return a


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame marker, read without decoding."""
    if data.startswith(PNG_MAGIC):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return struct.unpack(">II", data[16:24])
    pos = 2
    while pos + 9 <= len(data):  # JPEG: walk the marker segments to the first SOFn
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return w, h
        pos += 2 + struct.unpack(">H", data[pos + 2 : pos + 4])[0]
    return None


def decode_image(data: bytes, origin: str) -> np.ndarray:
    """PNG or JPEG bytes -> (128, 128, 3) uint8 RGB; anything else is one error line naming ``origin``.

    The size is read from the header first, so a huge image is refused before it is decoded."""
    if not (data.startswith(PNG_MAGIC) or data.startswith(JPEG_MAGIC)):
        raise MyRMBError(f"{origin}: image bytes are neither PNG nor JPEG (starts {data[:4]!r})")
    size = header_size(data)
    if size is None:
        raise MyRMBError(f"{origin}: image header is damaged (no size found)")
    if size != (IMAGE_SIZE, IMAGE_SIZE):
        raise MyRMBError(f"{origin}: image is {size[0]}x{size[1]}, expected {IMAGE_SIZE}x{IMAGE_SIZE}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise MyRMBError(f"{origin}: image does not decode")
    if img.shape != (IMAGE_SIZE, IMAGE_SIZE, 3):
        raise MyRMBError(f"{origin}: image decodes to {img.shape}, expected ({IMAGE_SIZE}, {IMAGE_SIZE}, 3)")
    return img[..., ::-1].copy()


def check_array(
    arr, origin: str, key: str, shape_tail: tuple, n: int | None = None, kind: str = "f"
) -> np.ndarray:
    """A numeric array of (N, *shape_tail) (trailing dims at least as large); else one error line."""
    try:
        a = np.asarray(arr)
    except (ValueError, TypeError):
        raise MyRMBError(f"{origin}: key {key!r} is not a rectangular array") from None
    ok_kind = a.dtype.kind in ("f", "i", "u") if kind == "f" else a.dtype.kind in ("i", "u")
    want = "numeric" if kind == "f" else "integer"
    if not ok_kind or a.ndim != 1 + len(shape_tail) or any(s < t for s, t in zip(a.shape[1:], shape_tail)):
        tail = "".join(f", {t}" for t in shape_tail)
        raise MyRMBError(f"{origin}: key {key!r} is {a.dtype} {a.shape}, expected a {want} array (N{tail})")
    if n is not None and len(a) != n:
        raise MyRMBError(f"{origin}: key {key!r} has {len(a)} rows, expected {n}")
    return a
