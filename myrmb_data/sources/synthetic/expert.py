"""The scripted expert of the synthetic cable-routing task: the skill state machine and the Route controller.

The task: route a cable, anchored at the left edge of the board, through three clips in order. The
visible state of the world is ``TaskState``; the expert's high-level choice is a function of that state
alone (what the cameras can see), while the outcome of each skill is random, so the next skill cannot
be read off the skill history:

==========  =====================================  =============================================
skill       chosen when                            outcomes
==========  =====================================  =============================================
Pickup      the cable is not in the gripper         grasped (sometimes tangled) or missed
Perturb     the held cable is tangled (a loop)      untangled, still tangled, or dropped
Route       held, untangled, next to the next clip  routed, missed the clip (maybe tangled), dropped
Go Next     held, untangled, at a clip just routed  moved to the next clip (maybe tangled) or dropped
==========  =====================================  =============================================
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np

from myrmb_data.tasks import HISTORY_LEN

N_CLIPS = 3
MAX_DECISIONS = 18


class Skill(IntEnum):
    ROUTE = 0
    PICKUP = 1
    PERTURB = 2
    GO_NEXT = 3


# Outcome probabilities of each skill. Tuned so that no skill is rarer than 10% of decisions and the
# skill history alone predicts the next skill poorly (see `benchmarks/world_labels.py`).
P_ROUTE = {"routed": 0.5, "missed": 0.3, "dropped": 0.2}
P_ROUTE_MISS_TANGLES = 0.5
P_PICKUP_OK = 0.6
P_PICKUP_TANGLES = 0.35
P_PERTURB = {"untangled": 0.65, "tangled": 0.2, "dropped": 0.15}
P_GO_NEXT = {"moved": 0.75, "dropped": 0.25}
P_GO_NEXT_TANGLES = 0.3


@dataclass(frozen=True)
class TaskState:
    """What the cameras can see of the task.

    ``routed`` clips (0..3) hold the cable; the gripper is at clip ``at_clip``; ``at_clip < routed``
    means it is at the clip it has just routed, so the next move is Go Next.
    """

    held: bool
    tangled: bool
    routed: int
    at_clip: int

    @property
    def done(self) -> bool:
        return self.routed >= N_CLIPS


def expert_skill(state: TaskState) -> Skill:
    """The expert's choice, a function of the visible state only."""
    if not state.held:
        return Skill.PICKUP
    if state.tangled:
        return Skill.PERTURB
    if state.at_clip < state.routed:
        return Skill.GO_NEXT
    return Skill.ROUTE


def _pick(rng: np.random.Generator, probs: dict[str, float]) -> str:
    names = list(probs)
    return names[int(rng.choice(len(names), p=np.array([probs[n] for n in names])))]


def apply_skill(state: TaskState, skill: Skill, rng: np.random.Generator) -> TaskState:
    """The random outcome of executing ``skill`` in ``state``."""
    if skill == Skill.PICKUP:
        if rng.random() < P_PICKUP_OK:
            return replace(state, held=True, tangled=bool(rng.random() < P_PICKUP_TANGLES))
        return replace(state, held=False, tangled=False)
    if skill == Skill.PERTURB:
        out = _pick(rng, P_PERTURB)
        if out == "untangled":
            return replace(state, tangled=False)
        if out == "dropped":
            return replace(state, held=False, tangled=False)
        return state
    if skill == Skill.ROUTE:
        out = _pick(rng, P_ROUTE)
        if out == "routed":
            return replace(state, routed=state.routed + 1)
        if out == "dropped":
            return replace(state, held=False, tangled=False)
        return replace(state, tangled=bool(rng.random() < P_ROUTE_MISS_TANGLES))
    # GO_NEXT
    if _pick(rng, P_GO_NEXT) == "moved":
        return replace(state, at_clip=state.routed, tangled=bool(rng.random() < P_GO_NEXT_TANGLES))
    return replace(state, at_clip=state.routed, held=False, tangled=False)


@dataclass(frozen=True)
class Decision:
    state: TaskState
    history: tuple[int, ...]  # HISTORY_LEN tokens, oldest first: 0 = padding, k + 1 = skill k
    skill: Skill


def history_tokens(executed: list[Skill]) -> tuple[int, ...]:
    last = [int(s) + 1 for s in executed[-HISTORY_LEN:]]
    return tuple([0] * (HISTORY_LEN - len(last)) + last)


def run_episode(rng: np.random.Generator) -> list[Decision]:
    """The expert's decisions over one episode, until all clips are routed or MAX_DECISIONS."""
    held = bool(rng.random() < 0.5)
    state = TaskState(held=held, tangled=held and bool(rng.random() < 0.3), routed=0, at_clip=0)
    executed: list[Skill] = []
    decisions: list[Decision] = []
    while not state.done and len(decisions) < MAX_DECISIONS:
        skill = expert_skill(state)
        decisions.append(Decision(state, history_tokens(executed), skill))
        executed.append(skill)
        state = apply_skill(state, skill, rng)
    return decisions


# --- The low-level Route controller -----------------------------------------------------------------

MAX_SPEED = 0.08  # m/s for |action| = 1
MAX_YAW_RATE = 0.8  # rad/s for |action| = 1
DT = 0.1  # s per control step
GAIN = 2.5  # 1/s, proportional gain on position error
YAW_GAIN = 2.0
ACTION_NOISE = 0.05
SPEED_CAP = 0.9  # of the action range


@dataclass(frozen=True)
class RouteStep:
    """One control step. ``action`` is the expert's intended command, the label; ``executed`` is that
    command with demonstrator noise, which is what moved the gripper to the next pose (noise injected
    into the demonstrations, labelled with the supervisor's intent: DART, Laskey et al., CoRL 2017)."""

    pose: np.ndarray  # (4,) x, y, z, yaw of the fingertip centre
    action: np.ndarray  # (4,) vx, vy, vz, wz in the tool frame, in [-1, 1]
    executed: np.ndarray  # (4,) the same, plus demonstrator noise
    phase: int


def route_target(rel: np.ndarray, entry: float = -1.0) -> tuple[np.ndarray, int]:
    """Target (u, w, dz, dyaw) in the clip frame for a gripper at ``rel`` (same order), and the phase.

    u runs along the slot, w across it, dz is the height above the board; the cable enters the slot at
    its ``entry`` end (-1: u < 0, the anchor's side; +1: the other end, world version 6). Phases: 0 align
    above the entry, 1 descend to slot height, 2 slide the cable through the slot to the other end.
    """
    u, w, dz, dyaw = rel
    s = -float(entry)  # the direction the cable slides in
    along = s * u
    aligned = abs(w) < 0.01 and abs(dyaw) < 0.15
    if aligned and along > -0.06 and dz < 0.02:
        return np.array([s * 0.06, 0.0, 0.012, 0.0]), 2
    if aligned and abs(along + 0.05) < 0.015:
        return np.array([s * -0.05, 0.0, 0.012, 0.0]), 1
    return np.array([s * -0.05, 0.0, max(0.05, min(dz, 0.09)), 0.0]), 0


def route_action(rel: np.ndarray, entry: float = -1.0) -> tuple[np.ndarray, int]:
    """The expert's action [vx, vy, vz, wz] in the tool frame for clip-frame pose ``rel`` and the slot's
    ``entry`` end, and the phase.

    A proportional controller whose translational velocity is capped at ``SPEED_CAP`` of the action range
    along its own direction (so the command keeps pointing at the target instead of saturating per
    axis).
    """
    target, phase = route_target(rel, entry)
    err = target - rel
    c, s = np.cos(rel[3]), np.sin(rel[3])  # clip frame -> tool frame: rotate by -dyaw
    v = GAIN * np.array([c * err[0] + s * err[1], -s * err[0] + c * err[1], err[2]]) / MAX_SPEED
    norm = np.linalg.norm(v)
    if norm > SPEED_CAP:
        v *= SPEED_CAP / norm
    wz = float(np.clip(YAW_GAIN * err[3] / MAX_YAW_RATE, -SPEED_CAP, SPEED_CAP))
    return np.clip(np.append(v, wz), -1.0, 1.0), phase


def route_rollout(
    start_rel: np.ndarray, rng: np.random.Generator, entry: float = -1.0, steps: int = 40
) -> list[RouteStep]:
    """Run the Route controller from ``start_rel`` (clip frame) into a slot entered at its ``entry`` end
    and return every step, until the cable has slid through."""
    rel = np.array(start_rel, float)
    out: list[RouteStep] = []
    for _ in range(steps):
        intended, phase = route_action(rel, entry)
        # world version 4 labelled the step with the noisy command: noise no policy can predict, which
        # set a floor under every judge's error and hid a distortion's harm per sample
        executed = np.clip(intended + rng.normal(0.0, ACTION_NOISE, size=4), -1.0, 1.0)
        out.append(RouteStep(rel.copy(), intended.astype(np.float32), executed.astype(np.float32), phase))
        c, s = np.cos(rel[3]), np.sin(rel[3])
        v_tool = executed[:2] * MAX_SPEED
        rel[0] += DT * (c * v_tool[0] - s * v_tool[1])
        rel[1] += DT * (s * v_tool[0] + c * v_tool[1])
        rel[2] = max(0.008, rel[2] + DT * executed[2] * MAX_SPEED)
        rel[3] += DT * executed[3] * MAX_YAW_RATE
        if phase == 2 and -entry * rel[0] > 0.055:
            break
    return out
