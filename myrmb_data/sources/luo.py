"""``luo-raw:PATH``: Luo et al.'s own release of the cable-routing data (T-RO 2024).

Obtain it from https://rail.eecs.berkeley.edu/datasets/cable_routing/ :
``routing_primitive_offline_dataset.zip`` (routing trajectories, low level) and
``end_to_end_trajectory_dataset.zip`` (holds ``primitive_selection_offline_dataset.npy``, high level).
Unpack both under PATH; the reader finds

- every ``**/traj.npy``: one routing trajectory, a pickled dict with ``actions`` (T, 4: [vx, vy, vz, wz]
  in the base frame) and ``observations/tcp_pose`` (T, 7: xyz, quaternion xyzw), ``observations/wrist45``,
  ``observations/wrist225`` (T, H, W, 3; ``side`` and ``top`` are not used). z = tcp_pose[:, 2]. The
  action is turned into the tool frame with the pose's adjoint and clipped to [-1, 1], as the authors'
  training code does; the trajectory is the episode;
- ``**/primitive_selection_offline_dataset.npy``: a pickled dict of ``robot_state`` (N, >= 3; z is
  column 2), ``side_image``, ``wrist45_image``, ``wrist225_image`` (N, H, W, 3), ``primitive_sequence``
  (N, 6; 0 = padding, k + 1 = primitive k) and ``labels`` (N,). The file has no episode ids: a new
  episode starts at every row whose history is all padding.

Their primitive ids map onto MyRMB's skills through ``SKILL_MAP`` (id k -> MyRMB skill SKILL_MAP[k]);
the release does not document its id order, so the default (identity: 0 Route, 1 Pickup, 2 Perturb,
3 Go Next) is *not verified*; set another with ``luo-raw:PATH?skill_map=1,0,2,3``.

Both files are pickles, which run code when loaded: they are opened only with ``trust_pickle``
(``--trust-pickle``), and images smaller or larger than 128x128 are resized (INTER_AREA).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import require_file, require_folder
from myrmb_data.sources.base import Episode, ReferenceBatch
from myrmb_data.sources.real import DECISION_FPS, ROUTING_FPS, FramePlan, check_array, check_images
from myrmb_data.tasks import HISTORY_LEN, SKILLS

SKILL_MAP = (0, 1, 2, 3)
HIGH_FILE = "primitive_selection_offline_dataset.npy"
TRAJ_FILE = "traj.npy"
TRAJ_VIEWS = {"wrist45": "observations/wrist45", "wrist225": "observations/wrist225"}
HIGH_VIEWS = {"side": "side_image", "wrist45": "wrist45_image", "wrist225": "wrist225_image"}

PICKLE_WHY = (
    "the authors' .npy files are pickled Python objects, and loading a pickle can run arbitrary code; "
    "pass --trust-pickle if you trust where the files came from"
)


def tool_frame_action(action: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """[vx, vy, vz, wz] in the base frame -> the tool frame through the pose's adjoint, clipped to [-1, 1]."""
    rot = Rotation.from_quat(pose[:, 3:7]).as_matrix()  # (T, 3, 3), quaternion xyzw
    p = pose[:, :3]
    p_hat = np.zeros((len(p), 3, 3))
    p_hat[:, 0, 1], p_hat[:, 0, 2], p_hat[:, 1, 2] = -p[:, 2], p[:, 1], -p[:, 0]
    p_hat[:, 1, 0], p_hat[:, 2, 0], p_hat[:, 2, 1] = p[:, 2], -p[:, 1], p[:, 0]
    v = action[:, :3].astype(np.float64)
    w = np.zeros_like(v)
    w[:, 2] = action[:, 3]
    v_b = np.einsum("tij,tj->ti", rot, v)
    w_b = np.einsum("tij,tj->ti", p_hat @ rot, v) + np.einsum("tij,tj->ti", rot, w)
    return np.clip(np.concatenate([v_b, w_b[:, 2:3]], 1), -1, 1).astype(np.float32)


def _get(d: dict, key: str, origin: str):
    """``d[key]``, also for nested ``{"observations": {"tcp_pose": ...}}`` dicts."""
    if key in d:
        return d[key]
    head, _, rest = key.partition("/")
    if rest and isinstance(d.get(head), dict) and rest in d[head]:
        return d[head][rest]
    raise MyRMBError(f"{origin}: missing key {key!r}")


def load_pickled_dict(path: Path, trust_pickle: bool) -> dict:
    if not trust_pickle:
        raise MyRMBError(f"{path}: refusing to load: {PICKLE_WHY}")
    require_file(path, ".npy file")  # a FIFO or device would block the reader forever
    try:
        obj = np.load(path, allow_pickle=True)
        obj = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object and obj.ndim == 0 else obj
    except Exception as exc:  # a damaged or foreign file
        raise MyRMBError(f"{path}: not a readable .npy pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise MyRMBError(f"{path}: expected a pickled dict, found {type(obj).__name__}")
    return obj


def parse_options(arg: str) -> tuple[Path, tuple[int, ...]]:
    path, _, query = arg.partition("?")
    skill_map = SKILL_MAP
    for item in filter(None, query.split("&")):
        key, _, value = item.partition("=")
        if key != "skill_map":
            raise MyRMBError(f"luo-raw: unknown option {key!r} (valid: skill_map)")
        try:
            skill_map = tuple(int(x) for x in value.split(","))
        except ValueError:
            raise MyRMBError(f"luo-raw: skill_map must be comma-separated integers, got {value!r}") from None
        if sorted(skill_map) != list(range(len(SKILLS))):
            raise MyRMBError(
                f"luo-raw: skill_map must be a permutation of 0..{len(SKILLS) - 1}, got {value!r}"
            )
    return Path(path), skill_map


class LuoRawSource:
    name = "luo-raw"
    tasks = ("high", "low")  # the primitive-selection files and the routing trajectories

    def __init__(self, arg: str | None, trust_pickle: bool = False) -> None:
        if not arg:
            raise MyRMBError(f"source 'luo-raw' needs a folder: {setting('source', 'luo-raw:PATH')}")
        self.root, self.skill_map = parse_options(arg)
        require_folder(self.root, "luo-raw")
        self.trust_pickle = trust_pickle
        self._plans: dict[tuple, FramePlan] = {}

    def describe(self) -> dict[str, str]:
        return {
            "source": self.name,
            "path": str(self.root.resolve()),
            "skill_map": ",".join(map(str, self.skill_map)),
            "skill_map_verified": "no",
            "trajectories": str(len(self.traj_files)),
        }

    # --- low level: routing trajectories ---

    @cached_property
    def traj_files(self) -> list[Path]:
        return sorted(self.root.rglob(TRAJ_FILE))

    def _traj(self, path: Path) -> dict[str, np.ndarray]:
        d = load_pickled_dict(path, self.trust_pickle)
        act = check_array(_get(d, "actions", str(path)), str(path), "actions", shape_tail=(4,))
        n = len(act)
        pose = check_array(
            _get(d, "observations/tcp_pose", str(path)), str(path), "observations/tcp_pose", (7,), n=n
        )
        out = {"z": pose[:, 2].astype(np.float32), "action": tool_frame_action(act[:, :4], pose[:, :7])}
        for view, key in TRAJ_VIEWS.items():
            out[f"images/{view}"] = check_images(_get(d, key, str(path)), str(path), key, n)
        return out

    @cached_property
    def traj_lengths(self) -> list[int]:
        if not self.traj_files:
            raise MyRMBError(f"{self.root}: no {TRAJ_FILE} files (luo-raw routing trajectories)")
        return [len(self._traj(p)["z"]) for p in self.traj_files]

    # --- high level: primitive selection ---

    @cached_property
    def high_arrays(self) -> dict[str, np.ndarray]:
        found = sorted(self.root.rglob(HIGH_FILE))
        if not found:
            raise MyRMBError(f"{self.root}: no {HIGH_FILE} (luo-raw primitive selection data)")
        path = found[0]
        o = str(path)
        d = load_pickled_dict(path, self.trust_pickle)
        labels = check_array(_get(d, "labels", o), o, "labels", shape_tail=(), kind="i").astype(np.int64)
        n = len(labels)
        state = check_array(_get(d, "robot_state", o), o, "robot_state", (3,), n=n)
        seq = check_array(
            _get(d, "primitive_sequence", o), o, "primitive_sequence", (HISTORY_LEN,), n=n, kind="i"
        )
        k = len(self.skill_map)
        if labels.min(initial=0) < 0 or labels.max(initial=0) >= k:
            raise MyRMBError(f"{o}: key 'labels' has values outside 0..{k - 1}")
        if seq.min(initial=0) < 0 or seq.max(initial=0) > k:
            raise MyRMBError(f"{o}: key 'primitive_sequence' has values outside 0..{k} (0 = padding)")
        table = np.asarray(self.skill_map)
        tokens = np.concatenate([[0], table + 1])  # their token t (0 padding) -> our token
        out = {
            "z": state[:, 2].astype(np.float32),
            "history": tokens[seq[:, :HISTORY_LEN]].astype(np.int8),
            "skill": table[labels].astype(np.int8),
        }
        for view, key in HIGH_VIEWS.items():
            out[f"images/{view}"] = check_images(_get(d, key, o), o, key, n)
        starts = np.flatnonzero((out["history"] == 0).all(1))
        bounds = np.unique(np.concatenate([[0], starts, [n]]))
        out["_episode_lengths"] = np.diff(bounds)
        return out

    # --- the source interface ---

    def _check_task(self, task: str) -> None:
        if task not in self.tasks:
            raise MyRMBError(f"source luo-raw gives the tasks {', '.join(self.tasks)}, not {task!r}")

    def _plan(self, task: str, seed: int) -> FramePlan:
        self._check_task(task)
        if (task, seed) not in self._plans:
            lengths = self.high_arrays["_episode_lengths"] if task == "high" else self.traj_lengths
            self._plans[(task, seed)] = FramePlan(lengths, seed, task, f"luo-raw:{self.root}")
        return self._plans[(task, seed)]

    def references(
        self,
        task: str,
        indices: Sequence[int],
        seed: int,
        stream: str = "reference",
        workers: int = 1,
        progress=None,
    ) -> ReferenceBatch:
        plan = self._plan(task, seed)
        ep, step = plan.frames(indices, stream)
        if task == "high":
            a = self.high_arrays
            rows = np.concatenate([[0], np.cumsum(a["_episode_lengths"])])[ep] + step
            arrays = {k: v[rows] for k, v in a.items() if not k.startswith("_")}
        else:
            arrays = {}
            for e in np.unique(ep):  # each trajectory file is loaded once, its rows put in place
                where = np.flatnonzero(ep == e)
                for k, v in self._traj(self.traj_files[e]).items():
                    if k not in arrays:
                        arrays[k] = np.empty((len(ep), *v.shape[1:]), v.dtype)
                    arrays[k][where] = v[step[where]]
        if progress:
            progress(len(ep))
        return ReferenceBatch(task, arrays, {"episode": ep, "step": step}).check(f"luo-raw:{self.root}")

    def episode(self, task: str, episode: int, seed: int, stream: str = "reference") -> Episode:
        """Every frame of episode ``episode`` (a routing trajectory, or a run of primitive selections)."""
        self._check_task(task)
        if task == "high":
            a = self.high_arrays
            starts = np.concatenate([[0], np.cumsum(a["_episode_lengths"])])
            rows = slice(int(starts[episode]), int(starts[episode + 1]))
            arrays = {k: v[rows] for k, v in a.items() if not k.startswith("_")}
            return Episode(task, episode, arrays=arrays, fps=DECISION_FPS, timing="one frame per selection")
        arrays = self._traj(self.traj_files[episode])
        return Episode(task, episode, arrays=arrays, fps=ROUTING_FPS, timing="the trajectory's control step")
