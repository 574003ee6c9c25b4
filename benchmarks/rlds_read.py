"""Reading speed of the RLDS (TFRecord) reader on generated berkeley_cable_routing shards.

Writes ``--shards`` shards of ``--episodes`` episodes of ``--steps`` steps each (four PNG views of
128x128 per step, the upstream layout), then measures:

- index pass: every record read, CRCs checked, every Example parsed (episodes/s);
- full read: every step's two wrist frames decoded into references (frames/s);
- the peer, in the same run: the ``tfrecord`` package's loader over the same files, parsing each
  Example with protobuf (it keeps only the first element of a bytes list, so it does less work).

    python benchmarks/rlds_read.py [--shards 2] [--episodes 20] [--steps 40]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from myrmb_data.sources.rlds import RLDSSource
from myrmb_data.sources.tfrecord import write_record


def make_shards(root: Path, shards: int, episodes: int, steps: int) -> int:
    from tfrecord import example_pb2

    r = np.random.default_rng(0)
    frames = 0
    for s in range(shards):
        with open(root / f"berkeley_cable_routing-train.tfrecord-{s:05d}-of-{shards:05d}", "wb") as fh:
            for _ in range(episodes):
                ex = example_pb2.Example()
                f = ex.features.feature
                for view in ("image", "top_image", "wrist45_image", "wrist225_image"):
                    imgs = r.integers(0, 256, (steps, 1, 1, 3)) + r.integers(0, 30, (steps, 128, 128, 3))
                    f[f"steps/observation/{view}"].bytes_list.value.extend(
                        cv2.imencode(".png", x.astype(np.uint8))[1].tobytes() for x in imgs
                    )
                f["steps/observation/robot_state"].float_list.value.extend(r.random(7 * steps))
                f["steps/action/world_vector"].float_list.value.extend(r.random(3 * steps))
                f["steps/action/rotation_delta"].float_list.value.extend(r.random(3 * steps))
                for flag in ("is_first", "is_last", "is_terminal"):
                    f[f"steps/{flag}"].int64_list.value.extend([0] * steps)
                write_record(fh, ex.SerializeToString())
                frames += steps
    return frames


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=40)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        frames = make_shards(root, a.shards, a.episodes, a.steps)
        n_ep = a.shards * a.episodes
        size = sum(p.stat().st_size for p in root.iterdir()) / 2**20
        print(f"{n_ep} episodes, {frames} steps, {size:.0f} MiB of shards")

        t = time.perf_counter()
        src = RLDSSource(str(root))
        assert len(src.episodes) == n_ep
        index = time.perf_counter() - t
        t = time.perf_counter()
        batch = src.references("low", range(int(frames * 0.75) - 1), seed=0)
        full = time.perf_counter() - t

        from tfrecord.reader import tfrecord_loader

        t = time.perf_counter()
        n = 0
        for p in sorted(root.iterdir()):
            for _ in tfrecord_loader(str(p), None):
                n += 1
        peer = time.perf_counter() - t
        assert n == n_ep
    print(f"index pass (CRC + parse):   {n_ep / index:8.1f} episodes/s  ({frames / index:8.0f} steps/s)")
    print(f"tfrecord package loader:    {n_ep / peer:8.1f} episodes/s  -> ours {peer / index:.2f}x its speed")
    rate = len(batch) / full
    print(f"full read (decode 2 views): {rate:8.1f} references/s ({2 * rate:.0f} frames/s)")


if __name__ == "__main__":
    main()
