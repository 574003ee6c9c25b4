"""The 3-D scene of the synthetic world: episode layouts, the cable, the gripper and the three cameras.

The visual cues of a decision (how far an empty gripper is open, how big a tangle's loop is, how far the
gripper is from the clip) are drawn from ranges that go from obvious to faint, so that stronger
distortions hide the cue of more decisions. With only coarse cues (world version 2) the reference policy
decided the same way under every distortion and the ED labels did not track the harm done; with the
tangle drawn far from the gripper (version 3) no reference policy learnt to choose Perturb.

From world version 6 each clip takes the cable from one end of its slot, its *entry*, marked by paint on
the ends of its jaws (``Layout.entries``, ``Layout.marks``): the Route controller slides from the entry
end, so which way the low-level action goes is a visual decision with a cue from obvious (12 mm of strong
paint) to faint (2 mm, low contrast), as the high level's skills are. In version 5 every clip took the
cable from the anchor's side, unmarked, and the action was a continuous function of a pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from myrmb_data.sources.synthetic.expert import N_CLIPS, TaskState
from myrmb_data.sources.synthetic.geometry import Camera, rot_z
from myrmb_data.sources.synthetic.render import BOARD_X, BOARD_Y, N_TEXTURES, Box, Lighting, Scene, Tube

CABLE_RADIUS = 0.0045
SLOT_HEIGHT = 0.012  # height of the cable inside a clip, above the board
WRIST_YAWS = {"wrist45": np.radians(45.0), "wrist225": np.radians(225.0)}
SIDE_FOV, WRIST_FOV = 55.0, 75.0
# An empty gripper is open anywhere in this range (metres between the fingers): a wide-open gripper is
# obvious, one barely wider than the cable it would hold is not, so the cue fades gradually.
OPEN_MIN, OPEN_MAX = 0.012, 0.035
# A tangle is the cable wound around the fingers, in the middle of both wrist views (world version 3
# drew the loop halfway to the last clip, often outside both): a loop of 32 mm radius is obvious, one of
# 12 mm hugs the fingers and is barely visible.
LOOP_RADIUS = (0.012, 0.032)
DECISION_U = (0.015, 0.06)  # |distance| along the slot before the next clip / past the routed one
# The paint on a clip's entry end (world version 6): metres along the slot from the jaws' end, and how far
# its colour goes from the clip's towards MARK_COLOUR (1: all the way).
MARK_LENGTH = (0.002, 0.012)
MARK_CONTRAST = (0.4, 1.0)
MARK_COLOUR = (1.0, 0.92, 0.12)
JAW_HALF = np.array([0.016, 0.0055, 0.014])  # half size of a clip's jaw: along the slot, across, up

_CABLE_COLOURS = [
    (0.95, 0.45, 0.10),
    (0.10, 0.10, 0.12),
    (0.92, 0.92, 0.90),
    (0.85, 0.12, 0.12),
    (0.15, 0.35, 0.85),
    (0.95, 0.85, 0.15),
]
_CLIP_COLOURS = [(0.10, 0.25, 0.75), (0.12, 0.12, 0.12), (0.80, 0.20, 0.15), (0.20, 0.60, 0.30)]


@dataclass(frozen=True)
class Layout:
    """Everything fixed for one episode."""

    height: float  # board surface z (tables differ)
    offset: tuple[float, float]  # board shift in x, y
    clips: np.ndarray  # (3, 3): x, y, slot yaw
    anchor: np.ndarray  # (3,) where the cable leaves its fixed end
    cable_colour: tuple[float, float, float]
    clip_colour: tuple[float, float, float]
    texture: int
    lighting: Lighting
    side_eye: np.ndarray  # (3,)
    side_target: np.ndarray  # (3,)
    entries: np.ndarray  # (3,) the end of each slot the cable enters from: -1 (the anchor's side) or +1
    marks: np.ndarray | None  # (3, 2) paint length and contrast on each entry end; None: unmarked (v5)


def sample_layout(rng: np.random.Generator, entry_ends: bool = False) -> Layout:
    """A random board; ``entry_ends`` (world version 6) draws each clip's entry end and its paint, after
    every draw of version 5, so the rest of a version-5 layout is unchanged."""
    h = float(rng.uniform(-0.08, 0.08))
    off = (float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-0.02, 0.02)))
    xs = np.array([0.16, 0.31, 0.46]) + rng.uniform(-0.03, 0.03, 3) + off[0]
    ys = 0.16 + rng.uniform(-0.07, 0.07, 3) + off[1]
    yaws = rng.uniform(-0.5, 0.5, 3)
    clips = np.stack([xs, ys, yaws], axis=1)
    anchor = np.array([0.02 + off[0], 0.16 + off[1] + rng.uniform(-0.06, 0.06), h + SLOT_HEIGHT])
    d = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.3), 1.0])
    light = Lighting(
        direction=d / np.linalg.norm(d),
        ambient=float(rng.uniform(0.40, 0.60)),
        tint=rng.uniform(0.85, 1.12, 3) * rng.uniform(0.85, 1.1),
        wall=tuple(float(c) for c in rng.uniform(0.5, 0.9, 3)),
    )
    side_eye = np.array([0.30, -0.42, h + 0.42]) + rng.uniform(-0.02, 0.02, 3)
    side_target = np.array([0.30, 0.15, h]) + rng.uniform(-0.015, 0.015, 3)
    cable_colour = _CABLE_COLOURS[int(rng.integers(len(_CABLE_COLOURS)))]
    clip_colour = _CLIP_COLOURS[int(rng.integers(len(_CLIP_COLOURS)))]
    texture = int(rng.integers(N_TEXTURES))
    entries, marks = -np.ones(N_CLIPS), None
    if entry_ends:
        entries = np.where(rng.random(N_CLIPS) < 0.5, -1.0, 1.0)
        marks = np.stack([rng.uniform(*MARK_LENGTH, N_CLIPS), rng.uniform(*MARK_CONTRAST, N_CLIPS)], axis=1)
    return Layout(
        height=h,
        offset=off,
        clips=clips,
        anchor=anchor,
        cable_colour=cable_colour,
        clip_colour=clip_colour,
        texture=texture,
        lighting=light,
        side_eye=side_eye,
        side_target=side_target,
        entries=entries,
        marks=marks,
    )


def clip_frame(layout: Layout, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre (3,), slot direction (3,) and across-slot direction (3,) of clip ``k``."""
    x, y, yaw = layout.clips[k]
    c = np.array([x, y, layout.height + SLOT_HEIGHT])
    d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return c, d, np.array([-d[1], d[0], 0.0])


@dataclass(frozen=True)
class Gripper:
    """Fingertip-centre pose and finger opening (metres)."""

    x: float
    y: float
    z: float
    yaw: float
    opening: float

    @property
    def tip(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


def gripper_from_clip(
    layout: Layout, k: int, rel: np.ndarray, held: bool, opening: float = OPEN_MAX
) -> Gripper:
    """The gripper at clip-frame pose ``rel`` = (u along slot, w across, dz above board, dyaw).

    A holding gripper is closed on the cable; an empty one is open by ``opening``."""
    c, d, n = clip_frame(layout, k)
    p = c + rel[0] * d + rel[1] * n
    return Gripper(
        float(p[0]),
        float(p[1]),
        float(layout.height + rel[2]),
        float(layout.clips[k, 2] + rel[3]),
        2 * CABLE_RADIUS if held else opening,
    )


def decision_gripper(layout: Layout, state: TaskState, rng: np.random.Generator) -> Gripper:
    """Where the gripper hovers when the expert picks a skill in ``state``."""
    k = min(state.at_clip, N_CLIPS - 1)
    # on the entry side of the next clip, or past the routed one (on its far side)
    side = layout.entries[k] if state.at_clip >= state.routed else -layout.entries[k]
    rel = np.array(
        [
            side * rng.uniform(*DECISION_U),
            rng.uniform(-0.035, 0.035),
            rng.uniform(0.035, 0.13),
            rng.uniform(-0.6, 0.6),
        ]
    )
    # drawn for a holding gripper too (and unused), so every decision takes the same draws from its stream
    opening = float(rng.uniform(OPEN_MIN, OPEN_MAX))
    return gripper_from_clip(layout, k, rel, state.held, opening)


def _smooth(points: np.ndarray, spacing: float = 0.006) -> np.ndarray:
    """A Catmull-Rom curve through ``points`` (K, 3), sampled about every ``spacing`` metres."""
    p = np.vstack([2 * points[0] - points[1], points, 2 * points[-1] - points[-2]])
    out = []
    for i in range(1, len(p) - 2):
        n = max(2, int(np.linalg.norm(p[i + 1] - p[i]) / spacing))
        t = np.linspace(0, 1, n, endpoint=False)[:, None]
        a, b, c, d = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(
            0.5
            * ((2 * b) + (-a + c) * t + (2 * a - 5 * b + 4 * c - d) * t**2 + (-a + 3 * b - 3 * c + d) * t**3)
        )
    out.append(points[-1:])
    return np.vstack(out)


def cable_points(layout: Layout, state: TaskState, grip: Gripper, rng: np.random.Generator) -> np.ndarray:
    """The cable's centre line (N, 3): anchor, through the routed clips, then to the gripper or the board."""
    floor = layout.height + CABLE_RADIUS
    ctrl = [layout.anchor, layout.anchor + np.array([0.03, 0.0, 0.0])]
    for k in range(state.routed):  # through each routed clip from its entry end
        c, d, _ = clip_frame(layout, k)
        e = layout.entries[k]
        ctrl += [c + 0.03 * e * d, c, c - 0.03 * e * d]
    last = ctrl[-1]
    tip = grip.tip
    if state.held:
        mid = last + 0.55 * (tip - last)
        mid[2] = max(floor, min(last[2], tip[2]) - 0.02)
        if state.tangled:  # the cable wound once around the fingers: a loop the gripper has to shake out
            r = rng.uniform(*LOOP_RADIUS)
            centre = tip + np.append(rng.uniform(-0.004, 0.004, 2), 0.0)
            centre[2] = max(floor + 0.005, tip[2] - 0.004)
            # the cable reaches the loop through the usual midpoint unless the loop covers it
            far = np.linalg.norm((mid - centre)[:2]) > r + 0.02
            ctrl.append(mid if far else last + 0.3 * (tip - last))
            phase = rng.uniform(0, 2 * np.pi)
            a = phase + np.linspace(0, 2.3 * np.pi, 9)
            ctrl += list(centre + r * np.stack([np.cos(a), np.sin(a), 0.4 * np.sin(a / 2)], axis=1))
        else:
            ctrl.append(mid)
        ctrl.append(tip)
        beyond = np.array([np.cos(grip.yaw + np.pi / 2), np.sin(grip.yaw + np.pi / 2), 0.0])
        if np.dot(beyond, tip - last) < 0:
            beyond = -beyond
        tail = tip + 0.04 * beyond
        tail[2] = max(floor, tip[2] - 0.03)
        ctrl.append(tail)
    else:  # dropped: the free part lies on the board, ending somewhere under the gripper
        end = np.array([tip[0] + rng.uniform(-0.05, 0.05), tip[1] + rng.uniform(-0.05, 0.05), floor])
        for t in (0.35, 0.7):
            w = last + t * (end - last) + np.append(rng.uniform(-0.03, 0.03, 2), 0.0)
            w[2] = floor
            ctrl.append(w)
        ctrl.append(end)
    pts = _smooth(np.array(ctrl))
    pts[:, 2] = np.maximum(pts[:, 2], floor)
    return pts


def gripper_boxes(grip: Gripper) -> list[Box]:
    R = rot_z(grip.yaw)
    tip = grip.tip
    finger = (0.18, 0.18, 0.20)
    out = []
    for side in (-1, 1):
        y = side * (grip.opening / 2 + 0.004)
        out.append(Box(tip + R @ np.array([0.0, y, 0.022]), np.array([0.009, 0.004, 0.024]), R, finger))
    out.append(
        Box(tip + R @ np.array([0.0, 0.0, 0.052]), np.array([0.016, 0.032, 0.007]), R, (0.70, 0.70, 0.72))
    )
    out.append(
        Box(tip + R @ np.array([0.0, 0.0, 0.10]), np.array([0.024, 0.024, 0.042]), R, (0.45, 0.47, 0.50))
    )
    return out


def clip_parts(layout: Layout, k: int) -> list[Box]:
    """Clip ``k``: its base, its two jaws and, where the layout marks entries, the paint on the jaws'
    entry ends (a shell just outside the jaw, so it is drawn over it)."""
    c, d, n = clip_frame(layout, k)
    R = rot_z(layout.clips[k, 2])
    base = c.copy()
    base[2] = layout.height + 0.003
    out = [Box(base, np.array([0.018, 0.02, 0.003]), R, layout.clip_colour)]
    jaws = []
    for side in (-1, 1):
        centre = c + side * 0.0115 * n
        centre[2] = layout.height + 0.014
        jaws.append(centre)
        out.append(Box(centre, JAW_HALF, R, layout.clip_colour))
    if layout.marks is not None:
        length, contrast = layout.marks[k]
        colour = np.array(layout.clip_colour) + contrast * (np.array(MARK_COLOUR) - layout.clip_colour)
        half = np.array([length / 2, JAW_HALF[1], JAW_HALF[2]]) + 0.0006
        for centre in jaws:
            p = centre + layout.entries[k] * (JAW_HALF[0] - length / 2) * d
            out.append(Box(p, half, R, tuple(float(x) for x in colour)))
    return out


def clip_boxes(layout: Layout) -> list[Box]:
    out = [box for k in range(N_CLIPS) for box in clip_parts(layout, k)]
    a = layout.anchor.copy()
    a[2] = layout.height + 0.012
    out.append(Box(a - np.array([0.015, 0, 0]), np.array([0.015, 0.02, 0.012]), np.eye(3), (0.3, 0.3, 0.32)))
    return out


def build_scene(layout: Layout, grip: Gripper, cable: np.ndarray) -> Scene:
    R = rot_z(grip.yaw)
    foot = np.array([[-0.024, -0.03], [0.024, -0.03], [0.024, 0.03], [-0.024, 0.03]]) @ R[:2, :2].T
    light = layout.lighting.direction
    lift = grip.z - layout.height + 0.05
    shadow = foot + grip.tip[:2] - light[:2] / light[2] * lift
    return Scene(
        height=layout.height,
        texture=layout.texture,
        texture_offset=layout.offset,
        lighting=layout.lighting,
        boxes=clip_boxes(layout) + gripper_boxes(grip),
        tubes=[Tube(cable, CABLE_RADIUS, layout.cable_colour)],
        shadow=shadow,
    )


def cameras(layout: Layout, grip: Gripper) -> dict[str, Camera]:
    """The fixed side camera and the two wrist cameras mounted on the gripper at yaw 45 and 225 degrees."""
    cams = {"side": Camera.looking_at(layout.side_eye, layout.side_target, SIDE_FOV)}
    for name, mount in WRIST_YAWS.items():
        R = rot_z(grip.yaw + mount)
        eye = grip.tip + R @ np.array([0.065, 0.0, 0.06])
        target = grip.tip + R @ np.array([-0.07, 0.0, -0.05])
        cams[name] = Camera.looking_at(eye, target, WRIST_FOV)
    return cams


__all__ = ["BOARD_X", "BOARD_Y", "Layout", "Gripper", "sample_layout", "cameras", "build_scene"]
