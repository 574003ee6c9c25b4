"""The synthetic cable-routing world as a reference source: episodes, the expert, and rendered samples."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from myrmb_data.seeding import rng as make_rng
from myrmb_data.sources.base import ReferenceBatch
from myrmb_data.sources.synthetic import scene as sc
from myrmb_data.sources.synthetic.expert import N_CLIPS, TaskState, route_rollout, run_episode
from myrmb_data.sources.synthetic.render import render
from myrmb_data.tasks import IMAGE_SIZE, task_spec
from myrmb_data.workers import worker_pool

WORLD_VERSION = "5"
CHUNK = 32  # samples per worker task


def _high_sample(seed: int, stream: str, i: int, draw: bool) -> dict[str, np.ndarray]:
    r = make_rng(seed, "synthetic", stream, "high", i)
    layout = sc.sample_layout(r)
    decisions = run_episode(r)
    step = int(r.integers(len(decisions)))
    d = decisions[step]
    grip = sc.decision_gripper(layout, d.state, r)
    out = {
        "z": np.float32(grip.z),
        "history": np.array(d.history, np.int8),
        "skill": np.int8(int(d.skill)),
        "episode": np.int32(i),
        "step": np.int32(step),
    }
    if draw:
        scene = sc.build_scene(layout, grip, sc.cable_points(layout, d.state, grip, r))
        for view, cam in sc.cameras(layout, grip).items():
            out[f"images/{view}"] = render(scene, cam)
    return out


def low_state(
    seed: int, stream: str, i: int
) -> tuple[np.random.Generator, sc.Layout, int, int, sc.Gripper, np.ndarray]:
    """Where low-level sample ``i`` of (seed, stream) stands: its random stream (to draw the cable from),
    board layout, target clip, Route step, gripper and the expert's action; the first draws of its stream."""
    r = make_rng(seed, "synthetic", stream, "low", i)
    layout = sc.sample_layout(r)
    k = int(r.integers(N_CLIPS))
    start = np.array(
        [-0.05 + r.uniform(-0.05, 0.05), r.uniform(-0.04, 0.04), r.uniform(0.03, 0.12), r.uniform(-0.7, 0.7)]
    )
    steps = route_rollout(start, r)
    step = int(r.integers(len(steps)))
    grip = sc.gripper_from_clip(layout, k, steps[step].pose, held=True)
    return r, layout, k, step, grip, steps[step].action


def _low_sample(seed: int, stream: str, i: int, draw: bool) -> dict[str, np.ndarray]:
    r, layout, k, step, grip, action = low_state(seed, stream, i)
    out = {
        "z": np.float32(grip.z),
        "action": action.astype(np.float32),
        "episode": np.int32(i),
        "step": np.int32(step),
    }
    if draw:
        state = TaskState(held=True, tangled=False, routed=k, at_clip=k)
        scene = sc.build_scene(layout, grip, sc.cable_points(layout, state, grip, r))
        cams = sc.cameras(layout, grip)
        for view in task_spec("low").views:
            out[f"images/{view}"] = render(scene, cams[view])
    return out


_SAMPLERS: dict[str, Callable[..., dict[str, np.ndarray]]] = {"high": _high_sample, "low": _low_sample}


def _chunk_args(args: tuple) -> dict[str, np.ndarray]:
    return _chunk(*args)


def _chunk(task: str, seed: int, stream: str, indices: Sequence[int], draw: bool) -> dict[str, np.ndarray]:
    spec = task_spec(task)
    n = len(indices)
    cols: dict[str, np.ndarray] = {}
    for feat in spec.all_features:
        if draw or not feat.name.startswith("images/"):
            cols[feat.name] = np.empty((n, *feat.shape), feat.dtype)
    cols["episode"] = np.empty(n, np.int32)
    cols["step"] = np.empty(n, np.int32)
    for row, i in enumerate(indices):
        for key, value in _SAMPLERS[task](seed, stream, int(i), draw).items():
            cols[key][row] = value
    return cols


class SyntheticSource:
    """The embedded synthetic cable-routing world (the default source; no download).

    Every sample is its own episode: sample ``i`` of (seed, task, stream) lays out a board, runs the
    expert and renders one decision (high) or one Route-controller step (low), from its own random
    stream, so any index range can be generated alone and in any order.
    """

    name = "synthetic"

    def describe(self) -> dict[str, str]:
        return {"source": "synthetic", "world_version": WORLD_VERSION, "image_size": str(IMAGE_SIZE)}

    def references(
        self,
        task: str,
        indices: Sequence[int],
        seed: int,
        stream: str = "reference",
        workers: int = 1,
        progress: Callable[[int], None] | None = None,
        render_images: bool = True,
    ) -> ReferenceBatch:
        """Samples ``indices`` of ``task``; ``render_images=False`` gives the labels alone (fast)."""
        spec = task_spec(task)
        indices = [int(i) for i in indices]
        chunks = [indices[a : a + CHUNK] for a in range(0, len(indices), CHUNK)]
        if workers > 1 and len(chunks) > 1:
            parts = []
            with worker_pool(workers) as pool:
                jobs = [(task, seed, stream, c, render_images) for c in chunks]
                for part, c in zip(pool.imap(_chunk_args, jobs), chunks):
                    parts.append(part)
                    if progress:
                        progress(len(c))
        else:
            parts = []
            for c in chunks:
                parts.append(_chunk(task, seed, stream, c, render_images))
                if progress:
                    progress(len(c))
        if not parts:
            parts = [_chunk(task, seed, stream, [], render_images)]
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        prov = {"episode": cols.pop("episode"), "step": cols.pop("step")}
        batch = ReferenceBatch(spec.name, cols, prov)
        return batch.check("synthetic source") if render_images else batch
