"""``rlds:PATH``: the Open X-Embodiment copy ``berkeley_cable_routing`` 0.1.0 (TFDS / RLDS), read without
TensorFlow.

Obtain it with ``gsutil -m cp -r gs://gresearch/robotics/berkeley_cable_routing/0.1.0 PATH``. The shards
``berkeley_cable_routing-{train,test}.tfrecord-NNNNN-of-MMMMM`` hold one episode per record, a
``tf.train.Example`` whose keys are flattened (``steps/observation/wrist45_image``, ...) with every
step's values concatenated. Used here: ``steps/observation/wrist45_image`` and ``.../wrist225_image``
(PNG or JPEG bytes, 128x128x3), ``steps/observation/robot_state`` (7 per step: xyz, quaternion; z is
element 2), ``steps/action/world_vector`` (3) and ``steps/action/rotation_delta`` (3); the MyRMB action
is [world_vector, rotation_delta[2]] = [vx, vy, vz, wz], clipped to [-1, 1].

This copy has the routing (low-level) data only; the high-level task needs another source
(``--source high=luo-raw:PATH,low=rlds:PATH``). Episodes are numbered in shard-name order, then record
order; the references are drawn from them as ``sources.real.FramePlan`` says.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from functools import cached_property
from pathlib import Path

import numpy as np

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import require_folder
from myrmb_data.sources.base import Episode, ReferenceBatch
from myrmb_data.sources.real import ROUTING_FPS, FramePlan, decode_image
from myrmb_data.sources.tfrecord import iter_records, parse_example

SHARD = re.compile(r"^berkeley_cable_routing-(train|test)\.tfrecord-(\d{5})-of-(\d{5})$")
PREFIX = "steps/"
VIEWS = {"wrist45": "observation/wrist45_image", "wrist225": "observation/wrist225_image"}
STATE = "observation/robot_state"
WORLD, ROT = "action/world_vector", "action/rotation_delta"
FLAGS = ("is_first", "is_last", "is_terminal")


def episode_steps(feats: dict, origin: str) -> dict[str, np.ndarray | list]:
    """Check one episode's flattened features; returns per-step arrays (images still encoded)."""

    def get(key: str, kind: str):
        full = PREFIX + key
        if full not in feats:
            raise MyRMBError(f"{origin}: missing feature {full!r}")
        found, values = feats[full]
        if found != kind and not (found == "empty" and len(values) == 0):
            raise MyRMBError(f"{origin}: feature {full!r} is a {found} list, expected {kind}")
        return values

    images = {v: get(k, "bytes") for v, k in VIEWS.items()}
    n = len(images["wrist45"])
    for v, data in images.items():
        if len(data) != n:
            raise MyRMBError(f"{origin}: {PREFIX}{VIEWS[v]} has {len(data)} frames, expected {n}")

    def floats(key: str, width: int) -> np.ndarray:
        a = np.asarray(get(key, "float"), np.float32)
        if a.size != n * width:
            raise MyRMBError(f"{origin}: {PREFIX}{key} has {a.size} values, expected {n} steps x {width}")
        return a.reshape(n, width)

    state, world, rot = floats(STATE, 7), floats(WORLD, 3), floats(ROT, 3)
    for flag in FLAGS:
        a = get(flag, "int64")
        if len(a) != n:
            raise MyRMBError(f"{origin}: {PREFIX}{flag} has {len(a)} values, expected {n}")
    action = np.clip(np.concatenate([world, rot[:, 2:3]], 1), -1, 1).astype(np.float32)
    return {"images": images, "z": state[:, 2].copy(), "action": action}


class RLDSSource:
    name = "rlds"
    tasks = ("low",)  # the RLDS copy holds the routing trajectories only

    def __init__(self, arg: str | None, trust_pickle: bool = False) -> None:
        if not arg:
            raise MyRMBError(f"source 'rlds' needs a folder: {setting('source', 'rlds:PATH')}")
        self.root = Path(arg)
        require_folder(self.root, "rlds")
        self._plans: dict[int, FramePlan] = {}

    @cached_property
    def shards(self) -> list[Path]:
        found = sorted(p for p in self.root.rglob("*") if SHARD.match(p.name))
        if not found:
            raise MyRMBError(
                f"{self.root}: no berkeley_cable_routing-{{train,test}}.tfrecord-NNNNN-of-MMMMM shards"
            )
        return found

    @cached_property
    def episodes(self) -> list[tuple[Path, int, int]]:
        """(shard, record offset, steps) of every episode, CRCs and features checked."""
        out = []
        for shard in self.shards:
            for offset, data in iter_records(shard):
                steps = self._parse(shard, offset, data)
                out.append((shard, offset, len(steps["z"])))
        return out

    def _parse(self, shard: Path, offset: int, data: bytes) -> dict:
        origin = f"{shard}: record at offset {offset}"
        try:
            feats = parse_example(data)
        except (ValueError, UnicodeDecodeError) as exc:
            raise MyRMBError(f"{origin}: not a tf.train.Example ({exc})") from None
        return episode_steps(feats, origin)

    def describe(self) -> dict[str, str]:
        return {
            "source": self.name,
            "path": str(self.root.resolve()),
            "dataset": "berkeley_cable_routing 0.1.0 (RLDS)",
            "shards": str(len(self.shards)),
        }

    def references(
        self,
        task: str,
        indices: Sequence[int],
        seed: int,
        stream: str = "reference",
        workers: int = 1,
        progress=None,
    ) -> ReferenceBatch:
        if task != "low":
            raise MyRMBError(
                f"rlds:{self.root}: berkeley_cable_routing has routing (low-level) data only; give the "
                f"high-level task another source, e.g. {setting('source', 'high=luo-raw:PATH,low=rlds:PATH')}"
            )
        if seed not in self._plans:
            self._plans[seed] = FramePlan([e[2] for e in self.episodes], seed, task, f"rlds:{self.root}")
        ep, step = self._plans[seed].frames(indices, stream)
        n = len(ep)
        arrays = {
            "images/wrist45": np.empty((n, 128, 128, 3), np.uint8),
            "images/wrist225": np.empty((n, 128, 128, 3), np.uint8),
            "z": np.empty(n, np.float32),
            "action": np.empty((n, 4), np.float32),
        }
        by_shard: dict[Path, set[int]] = {}
        for e in np.unique(ep):
            by_shard.setdefault(self.episodes[e][0], set()).add(self.episodes[e][1])
        offsets = {(s, o): i for i, (s, o, _) in enumerate(self.episodes)}
        for shard, wanted in by_shard.items():
            for offset, data in iter_records(shard):
                if offset not in wanted:
                    continue
                e = offsets[(shard, offset)]
                steps = self._parse(shard, offset, data)
                for row in np.flatnonzero(ep == e):
                    s = int(step[row])
                    for v in ("wrist45", "wrist225"):
                        where = f"{shard}: record at offset {offset}, {PREFIX}{VIEWS[v]} step {s}"
                        arrays[f"images/{v}"][row] = decode_image(steps["images"][v][s], where)
                    arrays["z"][row] = steps["z"][s]
                    arrays["action"][row] = steps["action"][s]
        if progress:
            progress(n)
        return ReferenceBatch(task, arrays, {"episode": ep, "step": step}).check(f"rlds:{self.root}")

    def episode(self, task: str, episode: int, seed: int, stream: str = "reference") -> Episode:
        """Every step of RLDS episode ``episode`` (shard-name order, then record order)."""
        if task != "low":
            raise MyRMBError(f"rlds:{self.root}: berkeley_cable_routing has routing (low-level) data only")
        shard, offset, n = self.episodes[episode]
        _, data = next(iter_records(shard, start=offset))
        steps = self._parse(shard, offset, data)
        arrays = {
            "z": np.asarray(steps["z"][:n], np.float32),
            "action": np.asarray(steps["action"][:n], np.float32),
        }
        for v in ("wrist45", "wrist225"):
            where = f"{shard}: record at offset {offset}, {PREFIX}{VIEWS[v]}"
            arrays[f"images/{v}"] = np.stack(
                [decode_image(steps["images"][v][s], f"{where} step {s}") for s in range(n)]
            )
        return Episode(task, episode, arrays=arrays, fps=ROUTING_FPS, timing="the trajectory's control step")
