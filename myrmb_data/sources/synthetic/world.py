"""The synthetic cable-routing world as a reference source: episodes, the expert, and rendered samples."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.seeding import rng as make_rng
from myrmb_data.core.workers import worker_pool
from myrmb_data.sources.base import Episode, ReferenceBatch
from myrmb_data.sources.synthetic import scene as sc
from myrmb_data.sources.synthetic.expert import DT, N_CLIPS, TaskState, route_rollout, run_episode
from myrmb_data.sources.synthetic.render import render
from myrmb_data.tasks import IMAGE_SIZE, task_spec

CHUNK = 32  # samples per worker task


@dataclass(frozen=True)
class World:
    """What differs between the versions of the world a build can choose (``--source synthetic:v6``)."""

    version: str
    entry_ends: bool  # each clip takes the cable from a painted end (``scene.sample_layout``)
    # where a low-level sample's Route rollout starts in the clip frame: u_centre + U(u range) along the
    # slot, then U(range) across it, above the board and in yaw
    u_centre: float
    start: tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]


WORLDS = {
    # the rollout starts up to 10 cm before the (left) entry, up to 4 cm off the slot, turned up to 0.7 rad
    "5": World("5", False, -0.05, ((-0.05, 0.05), (-0.04, 0.04), (0.03, 0.12), (-0.7, 0.7))),
    # it starts between the slot's ends, so which way to go is read off the paint, nearly aligned with
    # the slot (of three starts measured for issue 18, the one whose judge had the lowest clean error
    # and the highest per-sample Spearman; none raised that Spearman over version 5's)
    "6": World("6", True, 0.0, ((-0.04, 0.04), (-0.012, 0.012), (0.03, 0.10), (-0.2, 0.2))),
}
# The default build's world. Version 6 is selectable (``--source synthetic:v6``) and not yet the default:
# the published builds, baselines and leaderboard are version 5's and move together when it changes.
WORLD_VERSION = "5"


def get_world(version: str) -> World:
    name = version.removeprefix("v")
    if name not in WORLDS:
        raise MyRMBError(
            f"unknown synthetic world {version!r}; valid worlds: {', '.join('v' + v for v in WORLDS)}"
        )
    return WORLDS[name]


def _high_stream(world: World, seed: int, stream: str, i: int):
    """Episode ``i`` of (seed, stream) at the high level: its random stream (where the picture's draws
    come from), board, the expert's decisions and the decision the build samples."""
    r = make_rng(seed, "synthetic", stream, "high", i)
    layout = sc.sample_layout(r, world.entry_ends)
    decisions = run_episode(r)
    step = int(r.integers(len(decisions)))
    return r, layout, decisions, step


def _high_frame(layout: sc.Layout, d, r: np.random.Generator, draw: bool) -> dict[str, np.ndarray]:
    grip = sc.decision_gripper(layout, d.state, r)
    out = {"z": np.float32(grip.z), "history": np.array(d.history, np.int8), "skill": np.int8(int(d.skill))}
    if draw:
        scene = sc.build_scene(layout, grip, sc.cable_points(layout, d.state, grip, r))
        for view, cam in sc.cameras(layout, grip).items():
            out[f"images/{view}"] = render(scene, cam)
    return out


def _high_sample(world: World, seed: int, stream: str, i: int, draw: bool) -> dict[str, np.ndarray]:
    r, layout, decisions, step = _high_stream(world, seed, stream, i)
    return {**_high_frame(layout, decisions[step], r, draw), "episode": np.int32(i), "step": np.int32(step)}


def _high_episode(world: World, seed: int, stream: str, i: int, draw: bool) -> list[dict]:
    """Every decision of episode ``i``, each drawn from the stream as the sampled one is (so the sampled
    frame is the build's reference, byte for byte)."""
    r, layout, decisions, _ = _high_stream(world, seed, stream, i)
    return [_high_frame(layout, d, copy.deepcopy(r), draw) for d in decisions]


def _low_stream(seed: int, stream: str, i: int, world: World):
    """Episode ``i`` of (seed, stream) at the low level: its random stream, board, target clip, the Route
    rollout and the step the build samples; the first draws of its stream."""
    r = make_rng(seed, "synthetic", stream, "low", i)
    layout = sc.sample_layout(r, world.entry_ends)
    k = int(r.integers(N_CLIPS))
    (u, w, dz, dyaw) = world.start
    start = np.array([world.u_centre + r.uniform(*u), r.uniform(*w), r.uniform(*dz), r.uniform(*dyaw)])
    steps = route_rollout(start, r, layout.entries[k])
    step = int(r.integers(len(steps)))
    return r, layout, k, steps, step


def low_state(
    seed: int, stream: str, i: int, world: World = WORLDS[WORLD_VERSION]
) -> tuple[np.random.Generator, sc.Layout, int, int, sc.Gripper, np.ndarray]:
    """Where low-level sample ``i`` of (seed, stream) stands: its random stream (to draw the cable from),
    board layout, target clip, Route step, gripper and the expert's action; the first draws of its stream."""
    r, layout, k, steps, step = _low_stream(seed, stream, i, world)
    grip = sc.gripper_from_clip(layout, k, steps[step].pose, held=True)
    return r, layout, k, step, grip, steps[step].action


def _low_frame(layout: sc.Layout, k: int, grip: sc.Gripper, action, r, draw: bool) -> dict[str, np.ndarray]:
    out = {"z": np.float32(grip.z), "action": action.astype(np.float32)}
    if draw:
        state = TaskState(held=True, tangled=False, routed=k, at_clip=k)
        scene = sc.build_scene(layout, grip, sc.cable_points(layout, state, grip, r))
        cams = sc.cameras(layout, grip)
        for view in task_spec("low").views:
            out[f"images/{view}"] = render(scene, cams[view])
    return out


def _low_sample(world: World, seed: int, stream: str, i: int, draw: bool) -> dict[str, np.ndarray]:
    r, layout, k, step, grip, action = low_state(seed, stream, i, world)
    return {**_low_frame(layout, k, grip, action, r, draw), "episode": np.int32(i), "step": np.int32(step)}


def _low_episode(world: World, seed: int, stream: str, i: int, draw: bool) -> list[dict]:
    """Every control step of episode ``i``'s Route rollout, drawn as the sampled one is."""
    r, layout, k, steps, _ = _low_stream(seed, stream, i, world)
    frames = []
    for s in steps:
        grip = sc.gripper_from_clip(layout, k, s.pose, held=True)
        frames.append(_low_frame(layout, k, grip, s.action, copy.deepcopy(r), draw))
    return frames


# sampler(world, seed, stream, i, draw) -> sample i's features (its views too if ``draw``), episode, step
Sampler = Callable[[World, int, str, int, bool], dict[str, np.ndarray]]
_SAMPLERS: dict[str, Sampler] = {}


def register_sampler(task: str, sampler: Sampler) -> None:
    """Let the synthetic world make samples of ``task`` (a registered ``tasks.TaskSpec``): ``sampler``
    draws sample ``i`` of (seed, stream) from its own random stream (``seeding.make_rng``), so that any
    index range can be made alone, in any order and in worker processes."""
    task_spec(task)  # a registered task, or the one-line error naming the valid ones
    if task in _SAMPLERS:
        raise MyRMBError(f"the synthetic world already has a sampler for task {task!r}")
    if not callable(sampler):
        raise MyRMBError(f"the sampler of task {task!r} must be callable, got {sampler!r}")
    _SAMPLERS[task] = sampler


def unregister_sampler(task: str) -> None:
    """Remove a task's sampler (a test's or a plug-in's clean-up)."""
    _SAMPLERS.pop(task, None)


register_sampler("high", _high_sample)
register_sampler("low", _low_sample)


@dataclass(frozen=True)
class EpisodeRenderer:
    """How the world renders a task's whole episodes: ``frames(world, seed, stream, i, draw)`` -> every
    frame's features, at ``fps`` frames a second."""

    frames: Callable[[World, int, str, int, bool], list[dict]]
    fps: int
    timing: str


_EPISODES: dict[str, EpisodeRenderer] = {
    "high": EpisodeRenderer(
        _high_episode, 1, "one frame per skill decision (skills take no fixed time in the synthetic world)"
    ),
    "low": EpisodeRenderer(_low_episode, round(1 / DT), f"the Route controller's step, {DT} s"),
}


def _columns(task: str, n: int, draw: bool) -> dict[str, np.ndarray]:
    """Empty columns for ``n`` samples of ``task`` (its features, images only if ``draw``, provenance)."""
    cols = {
        feat.name: np.empty((n, *feat.shape), feat.dtype)
        for feat in task_spec(task).all_features
        if draw or not feat.name.startswith("images/")
    }
    cols["episode"] = np.empty(n, np.int32)
    cols["step"] = np.empty(n, np.int32)
    return cols


def _chunk_args(args: tuple) -> dict[str, np.ndarray]:
    return _chunk(*args)


def _chunk(
    world: World, task: str, seed: int, stream: str, indices: Sequence[int], draw: bool
) -> dict[str, np.ndarray]:
    cols, sampler = _columns(task, len(indices), draw), _SAMPLERS[task]
    for row, i in enumerate(indices):
        for key, value in sampler(world, seed, stream, int(i), draw).items():
            cols[key][row] = value
    return cols


class SyntheticSource:
    """The embedded synthetic cable-routing world (the default source; no download).

    Every sample is its own episode: sample ``i`` of (seed, task, stream) lays out a board, runs the
    expert and renders one decision (high) or one Route-controller step (low), from its own random
    stream, so any index range can be generated alone and in any order. ``world`` picks the version
    (``WORLDS``; the default build's is ``WORLD_VERSION``).
    """

    name = "synthetic"

    def __init__(self, world: str = WORLD_VERSION) -> None:
        self.world = get_world(world)

    def describe(self) -> dict[str, str]:
        return {"source": "synthetic", "world_version": self.world.version, "image_size": str(IMAGE_SIZE)}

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
        if task not in _SAMPLERS:
            raise MyRMBError(f"the synthetic world has no sampler for task {task!r} (world.register_sampler)")
        indices = [int(i) for i in indices]
        # each chunk's samples are copied into columns of the whole batch as they arrive: a build's
        # policy data (6,400 high-level samples, ~0.9 GB) is held once, not once in parts and once joined
        cols = _columns(task, len(indices), render_images)
        starts = range(0, len(indices), CHUNK)
        jobs = [(self.world, task, seed, stream, indices[a : a + CHUNK], render_images) for a in starts]
        with contextlib.ExitStack() as stack:
            if workers > 1 and len(jobs) > 1:
                parts = stack.enter_context(worker_pool(workers)).imap(_chunk_args, jobs)
            else:
                parts = map(_chunk_args, jobs)
            for a, part in zip(starts, parts):
                for key, value in part.items():
                    cols[key][a : a + len(value)] = value
                if progress:
                    progress(len(part["step"]))
        prov = {"episode": cols.pop("episode"), "step": cols.pop("step")}
        batch = ReferenceBatch(spec.name, cols, prov)
        return batch.check("synthetic source") if render_images else batch

    def episode(self, task: str, episode: int, seed: int, stream: str = "reference") -> Episode:
        """Every frame of source episode ``episode`` of ``task`` (reference ``episode`` of the stream:
        every reference is its own episode here), rendered as the build renders its sampled frame."""
        if task not in _EPISODES:
            raise MyRMBError(f"the synthetic world cannot render whole episodes of task {task!r}")
        how = _EPISODES[task]
        frames = how.frames(self.world, seed, stream, int(episode), True)
        arrays = {k: np.stack([fr[k] for fr in frames]) for k in frames[0]}
        return Episode(task, int(episode), arrays=arrays, fps=how.fps, timing=how.timing)
