"""Run under LeRobot's own code (setup.sh installs lerobot 0.4.4 into .lerobot/, apart from the pinned set):
load a ``myrmb export --format lerobot`` task folder with ``LeRobotDataset``, read a middle frame through
``delta_timestamps``, and recompute the stats with LeRobot's functions. Prints one JSON object, by folder.

    PYTHONPATH=.lerobot python tests/lerobot_reader.py DIR/high DIR/low
"""

import json
import sys

import numpy as np
import pandas as pd
from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats, sample_indices
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def _nested(value) -> np.ndarray:
    """A list column of nested lists, as Parquet gives it back (arrays of arrays), as one array."""
    return np.array(json.loads(json.dumps(value, default=lambda a: a.tolist())), np.float64)


def _lists(d):
    return {k: {n: np.asarray(v).tolist() for n, v in s.items()} for k, s in d.items()}


def read(root: str) -> dict:
    """What LeRobot makes of one exported task folder."""
    with open(f"{root}/meta/info.json") as fh:
        info = json.load(fh)
    dt = 1 / info["fps"]
    images = [k for k, ft in info["features"].items() if ft["dtype"] == "image"]
    ds = LeRobotDataset(
        "myrmb/export", root=root, delta_timestamps={"action": [-dt, 0, dt], images[0]: [-dt, 0]}
    )
    lengths = [int(ds.meta.episodes[e]["length"]) for e in range(ds.num_episodes)]
    longest = int(np.argmax(lengths))
    start = int(ds.meta.episodes[longest]["dataset_from_index"])
    middle = start + lengths[longest] // 2
    item = ds[middle]
    raw = ds.hf_dataset.with_format("numpy")
    neighbours = np.stack(
        [np.asarray(raw[i]["action"], np.float32) for i in (middle - 1, middle, middle + 1)]
    )

    numeric = [k for k, ft in info["features"].items() if ft["dtype"] not in ("image", "video", "string")]
    columns = {k: np.asarray(raw[k], np.float64) for k in numeric}  # each column read once
    episodes = pd.read_parquet(f"{root}/meta/episodes/chunk-000/file-000.parquet")
    per_episode, image_episodes, written = [], {}, []
    for e in range(ds.num_episodes):
        lo, hi = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
        stats = {}
        for k in numeric:  # compute_episode_stats' vector branch, over the frames with a value
            x = columns[k][lo:hi]
            x = x[~np.isnan(x.reshape(len(x), -1)).any(1)]
            if len(x):
                stats[k] = get_feature_stats(x, axis=0, keepdims=x.ndim == 1)
        per_episode.append(stats)
        row = episodes.iloc[e]
        written.append({k: {n: _nested(row[f"stats/{k}/{n}"]) for n in stats[numeric[0]]} for k in images})
        if e < 3:  # its image branch on a few episodes (slow): on the frames it samples, as floats, since its
            # uint8 path squares uint8 values (lerobot 0.4.4's RunningQuantileStats), which overflow its std
            image_episodes[e] = {}
            part = raw.select(range(lo, hi))
            for k in images:
                frames = [
                    np.asarray(part[int(i)][k], np.float64).transpose(2, 0, 1)
                    for i in sample_indices(hi - lo)
                ]
                st = get_feature_stats(np.stack(frames), axis=(0, 2, 3), keepdims=True)
                image_episodes[e][k] = {
                    n: v if n == "count" else np.squeeze(v / 255.0, axis=0) for n, v in st.items()
                }
    agg = aggregate_stats(per_episode)
    from_written = aggregate_stats(written)  # the export's per-episode image stats, aggregated by LeRobot

    return {
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "lengths": lengths,
        "fps": ds.fps,
        "middle": middle,
        "action": item["action"].numpy().tolist(),
        "action_is_pad": item["action_is_pad"].numpy().tolist(),
        "neighbours": neighbours.tolist(),
        "image_shape": list(item[images[0]].shape),
        "image_is_pad": item[f"{images[0]}_is_pad"].numpy().tolist(),
        "state_shape": list(item["observation.state"].shape),
        "timestamp": float(item["timestamp"]),
        "stats": _lists(agg) | _lists(from_written),
        "image_episodes": {e: _lists(d) for e, d in image_episodes.items()},
    }


print(json.dumps({root: read(root) for root in sys.argv[1:]}))
