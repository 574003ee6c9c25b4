import dataclasses

import numpy as np
import pytest

from myrmb_data.core.errors import MyRMBError
from myrmb_data.sources import get_source
from myrmb_data.sources.report import class_shares, majority_baseline_accuracy, z_action_r2
from myrmb_data.sources.synthetic import scene as sc
from myrmb_data.sources.synthetic.expert import (
    DT,
    MAX_YAW_RATE,
    N_CLIPS,
    Skill,
    TaskState,
    apply_skill,
    expert_skill,
    route_action,
    route_rollout,
    route_target,
    run_episode,
)
from myrmb_data.sources.synthetic.render import render
from myrmb_data.sources.synthetic.world import WORLD_VERSION, WORLDS, get_world, low_state
from myrmb_data.tasks import TASKS

SRC = get_source("synthetic")
V6 = get_world("6")


def _labels(task, world):
    return get_source(f"synthetic:v{world}").references(task, range(3000), seed=0, render_images=False).arrays


@pytest.fixture(scope="module", params=sorted(WORLDS))
def high_labels(request):
    return _labels("high", request.param)


@pytest.fixture(scope="module", params=sorted(WORLDS))
def low_labels(request):
    return _labels("low", request.param)


def test_a_world_is_chosen_by_its_version_and_the_default_is_the_default_builds():
    assert SRC.describe()["world_version"] == WORLD_VERSION
    assert get_source("synthetic:v6").describe()["world_version"] == "6"
    assert get_source("synthetic:6").describe() == get_source("synthetic:v6").describe()
    with pytest.raises(MyRMBError, match="unknown synthetic world 'v9'; valid worlds: v5, v6"):
        get_source("synthetic:v9")
    v5, v6 = get_source("synthetic:v5"), get_source("synthetic:v6")
    a, b = v5.references("low", range(4), seed=0), v6.references("low", range(4), seed=0)
    assert not np.array_equal(a.arrays["images/wrist45"], b.arrays["images/wrist45"])


def test_version_6_layouts_add_entries_and_paint_after_every_draw_of_version_5():
    for seed in range(20):
        v5 = sc.sample_layout(np.random.default_rng(seed))
        v6 = sc.sample_layout(np.random.default_rng(seed), entry_ends=True)
        for field in ("clips", "anchor", "side_eye", "side_target"):
            np.testing.assert_array_equal(getattr(v5, field), getattr(v6, field))
        assert (v5.cable_colour, v5.clip_colour, v5.texture) == (v6.cable_colour, v6.clip_colour, v6.texture)
        assert v5.marks is None and np.all(v5.entries == -1)
    layouts = [sc.sample_layout(np.random.default_rng(s), entry_ends=True) for s in range(100)]
    entries = np.concatenate([lay.entries for lay in layouts])
    marks = np.concatenate([lay.marks for lay in layouts])
    assert set(entries) == {-1.0, 1.0} and 0.35 < np.mean(entries == 1) < 0.65
    for col, (lo, hi) in enumerate((sc.MARK_LENGTH, sc.MARK_CONTRAST)):
        assert (
            lo <= marks[:, col].min() < lo + 0.1 * (hi - lo)
            and hi - 0.1 * (hi - lo) < marks[:, col].max() <= hi
        )


@pytest.mark.parametrize("task", ["high", "low"])
def test_batch_has_every_feature_with_its_dtype_and_shape(task):
    b = SRC.references(task, range(3), seed=0)
    for feat in TASKS[task].all_features:
        assert b.arrays[feat.name].dtype == feat.dtype
        assert b.arrays[feat.name].shape == (3, *feat.shape)
    for view in TASKS[task].views:
        img = b.arrays[f"images/{view}"]
        assert img.std() > 10  # a real picture, not a flat fill


@pytest.mark.parametrize("task", ["high", "low"])
def test_same_seed_same_arrays_different_seed_different_scenes(task):
    a = SRC.references(task, range(6), seed=3)
    b = SRC.references(task, range(6), seed=3, workers=2)
    c = SRC.references(task, range(6), seed=4)
    for key in a.arrays:
        np.testing.assert_array_equal(a.arrays[key], b.arrays[key])
    view = f"images/{TASKS[task].views[0]}"
    assert not np.array_equal(a.arrays[view], c.arrays[view])
    assert not np.array_equal(a.arrays["z"], c.arrays["z"])


def test_a_sample_regenerates_alone():
    whole = SRC.references("high", range(8), seed=1)
    alone = SRC.references("high", [5], seed=1)
    for key in whole.arrays:
        np.testing.assert_array_equal(whole.arrays[key][5], alone.arrays[key][0])


def test_low_state_is_where_a_low_level_sample_stands():
    """``low_state`` (read by benchmarks/low_judge_meaning.py) is the state the sampler renders."""
    batch = SRC.references("low", range(6), seed=2, stream="policy", render_images=False)
    for i in range(6):
        _, layout, k, step, grip, action = low_state(2, "policy", i)
        assert step == batch.provenance["step"][i] and np.float32(grip.z) == batch.arrays["z"][i]
        np.testing.assert_array_equal(action.astype(np.float32), batch.arrays["action"][i])
        assert 0 <= k < N_CLIPS and grip.opening == 2 * sc.CABLE_RADIUS  # closed on the cable
    assert len({low_state(2, "policy", i)[3] for i in range(6)}) > 1  # different samples, different steps


def test_streams_are_disjoint_pools():
    a = SRC.references("low", range(4), seed=0, stream="reference")
    b = SRC.references("low", range(4), seed=0, stream="policy")
    assert not np.array_equal(a.arrays["images/wrist45"], b.arrays["images/wrist45"])


def test_labels_without_rendering_equal_rendered_labels():
    full = SRC.references("high", range(10), seed=2).arrays
    fast = SRC.references("high", range(10), seed=2, render_images=False).arrays
    for key in ("z", "history", "skill"):
        np.testing.assert_array_equal(full[key], fast[key])


def test_expert_choice_is_a_function_of_the_visible_state():
    assert expert_skill(TaskState(False, False, 1, 1)) == Skill.PICKUP
    assert expert_skill(TaskState(True, True, 1, 1)) == Skill.PERTURB
    assert expert_skill(TaskState(True, False, 2, 1)) == Skill.GO_NEXT
    assert expert_skill(TaskState(True, False, 1, 1)) == Skill.ROUTE


def test_skills_can_fail():
    rng = np.random.default_rng(0)
    route = [apply_skill(TaskState(True, False, 0, 0), Skill.ROUTE, rng) for _ in range(300)]
    pickup = [apply_skill(TaskState(False, False, 0, 0), Skill.PICKUP, rng) for _ in range(300)]
    assert {s.routed for s in route} == {0, 1}
    assert any(not s.held for s in route)  # a route can drop the cable
    assert any(not s.held for s in pickup) and any(s.held for s in pickup)


def test_episodes_end_and_histories_are_tokens_of_executed_skills():
    rng = np.random.default_rng(1)
    for _ in range(50):
        decisions = run_episode(rng)
        assert len(decisions) >= 1
        for i, d in enumerate(decisions):
            assert len(d.history) == 6
            executed = [int(x.skill) + 1 for x in decisions[:i]][-6:]
            assert list(d.history[6 - len(executed) :]) == executed
            assert all(t == 0 for t in d.history[: 6 - len(executed)])
            assert d.skill == expert_skill(d.state)


@pytest.mark.parametrize("entry", [-1.0, 1.0])
def test_route_controller_threads_the_slot_from_its_entry_and_stays_in_range(entry):
    rng = np.random.default_rng(0)
    for _ in range(20):
        start = np.array(
            [
                entry * (0.05 + rng.uniform(-0.05, 0.05)),
                rng.uniform(-0.04, 0.04),
                rng.uniform(0.03, 0.12),
                rng.uniform(-0.7, 0.7),
            ]
        )
        steps = route_rollout(start, rng, entry, steps=200)
        # ended sliding through the slot, away from the entry end
        assert steps[-1].phase == 2 and -entry * steps[-1].pose[0] > 0.05
        assert {s.phase for s in steps} == {0, 1, 2}
        acts = np.stack([s.action for s in steps])
        assert np.all(np.abs(acts) <= 1.0)
    a, _ = route_action(np.array([-0.05, 0.03, 0.06, 0.0]), entry)  # off to the +w side: move towards -w
    assert a[1] < 0


def test_in_version_6_the_alignment_moves_towards_the_painted_entry_end():
    """Wherever the gripper starts between the slot's ends, it aligns above the entry end: which way
    it goes along the slot is the entry's sign, a decision read off the paint."""
    agree, total = 0, 0
    for i in range(300):
        _, layout, k, _, grip, action = low_state(0, "policy", i, V6)
        c, d, n = sc.clip_frame(layout, k)
        rel = np.array(
            [(grip.tip - c) @ d, (grip.tip - c) @ n, grip.z - layout.height, grip.yaw - layout.clips[k, 2]]
        )
        entry = layout.entries[k]
        if route_target(rel, entry)[1] == 0 and abs(entry * 0.05 - rel[0]) > 0.02:
            along = np.cos(rel[3]) * action[0] - np.sin(rel[3]) * action[1]  # tool frame -> along the slot
            agree += np.sign(along) == entry
            total += 1
    assert total > 30 and agree == total, (agree, total)


def test_route_labels_are_the_experts_intent_and_the_noisy_command_moves_the_gripper():
    steps = route_rollout(np.array([-0.08, 0.02, 0.08, 0.4]), np.random.default_rng(3))
    for step, following in zip(steps, steps[1:]):
        intended, phase = route_action(step.pose)
        assert np.allclose(step.action, intended, atol=1e-6) and phase == step.phase  # no noise in the label
        assert np.abs(step.executed - step.action).max() > 1e-3  # demonstrator noise in what ran
        yaw_step = following.pose[3] - step.pose[3]
        assert np.isclose(yaw_step, DT * step.executed[3] * MAX_YAW_RATE, atol=1e-6)


def _render_views(layout, state, grip, seed=0):
    r = np.random.default_rng(seed)
    scene = sc.build_scene(layout, grip, sc.cable_points(layout, state, grip, r))
    return {v: render(scene, cam).astype(float) for v, cam in sc.cameras(layout, grip).items()}


def test_failures_are_visible_in_the_images():
    layout = sc.sample_layout(np.random.default_rng(5))
    grip = sc.decision_gripper(layout, TaskState(True, False, 1, 1), np.random.default_rng(1))
    held = _render_views(layout, TaskState(True, False, 1, 1), grip)
    dropped = _render_views(layout, TaskState(False, False, 1, 1), grip)
    tangled = _render_views(layout, TaskState(True, True, 1, 1), grip)
    routed = _render_views(layout, TaskState(True, False, 2, 1), grip)
    for other in (dropped, tangled, routed):
        diff = max(np.abs(held[v] - other[v]).mean() for v in held)
        assert diff > 1.0, diff


def test_skill_balance(high_labels):
    dist = class_shares(high_labels["skill"])
    assert min(dist.values()) >= 0.10, dist


def test_history_and_z_alone_predict_skills_poorly(high_labels):
    acc = majority_baseline_accuracy(high_labels["history"], high_labels["z"], high_labels["skill"])
    assert acc <= 0.65, acc


def test_z_alone_explains_little_of_the_action(low_labels):
    r2 = z_action_r2(low_labels["z"], low_labels["action"])
    assert max(r2.values()) <= 0.20, r2


def test_majority_baseline_finds_a_label_that_history_determines():
    rng = np.random.default_rng(0)
    hist = rng.integers(0, 5, size=(2000, 6)).astype(np.int8)
    skill = (hist[:, -1] % 4).astype(np.int8)  # fully determined by the last token
    z = rng.uniform(size=2000).astype(np.float32)
    assert majority_baseline_accuracy(hist, z, skill) > 0.99
    act = np.stack([z, -z, np.sin(9 * z), rng.normal(size=2000)], axis=1)
    r2 = z_action_r2(z, act)
    assert r2["vx"] > 0.95 and r2["vz"] > 0.9 and r2["wz"] < 0.05


def test_clips_are_in_view_of_the_side_camera():
    layout = sc.sample_layout(np.random.default_rng(2))
    grip = sc.decision_gripper(layout, TaskState(True, False, 0, 0), np.random.default_rng(0))
    side = sc.cameras(layout, grip)["side"]
    centres = np.stack([sc.clip_frame(layout, k)[0] for k in range(N_CLIPS)])
    assert side.project(centres)[2].all()


def test_decision_cues_range_from_obvious_to_faint():
    # An empty gripper is open anywhere from wide to barely wider than a held cable; the gripper stands
    # before the next clip (Route) or past the routed one (Go Next) by a distance from small to large.
    layout = sc.sample_layout(np.random.default_rng(3))
    r = np.random.default_rng(0)
    empty = [sc.decision_gripper(layout, TaskState(False, False, 1, 1), r) for _ in range(400)]
    openings = np.array([g.opening for g in empty])
    held = sc.decision_gripper(layout, TaskState(True, False, 1, 1), r).opening
    assert held < sc.OPEN_MIN <= openings.min() and openings.max() <= sc.OPEN_MAX
    assert openings.min() < sc.OPEN_MIN + 0.002 and openings.max() > sc.OPEN_MAX - 0.002

    def along_slot(state):
        c, d, _ = sc.clip_frame(layout, min(state.at_clip, N_CLIPS - 1))
        return np.array([(sc.decision_gripper(layout, state, r).tip - c) @ d for _ in range(200)])

    route, go_next = along_slot(TaskState(True, False, 1, 1)), along_slot(TaskState(True, False, 2, 1))
    lo, hi = sc.DECISION_U
    assert np.all((-hi - 1e-9 <= route) & (route <= -lo + 1e-9))
    assert np.all((lo - 1e-9 <= go_next) & (go_next <= hi + 1e-9))

    # the fainter the cue, the less the wrist images differ from holding the cable
    rel = np.array([-0.04, 0.0, 0.06, 0.2])
    holding = sc.gripper_from_clip(layout, 1, rel, held=True)
    state = TaskState(True, False, 1, 1)
    ref = _render_views(layout, state, holding)

    def change(opening):
        g = sc.gripper_from_clip(layout, 1, rel, held=False, opening=opening)
        views = _render_views(layout, state, g)
        return np.mean([np.abs(views[v] - ref[v]).mean() for v in ("wrist45", "wrist225")])

    faint, obvious = change(sc.OPEN_MIN), change(sc.OPEN_MAX)
    assert 0 < faint < 0.5 * obvious, (faint, obvious)


def test_a_tangles_loop_is_wound_around_the_fingers_in_both_wrist_views():
    # world version 4: wherever the last routed clip is, the loop is in the middle of the wrist views
    # (version 3 drew it halfway there, often outside both)
    for seed in range(12):
        layout = sc.sample_layout(np.random.default_rng(seed))
        state = TaskState(True, True, seed % N_CLIPS, seed % N_CLIPS)
        grip = sc.decision_gripper(layout, state, np.random.default_rng(seed))
        loop = sc.cable_points(layout, state, grip, np.random.default_rng(seed))
        plain = sc.cable_points(layout, TaskState(True, False, state.routed, state.at_clip), grip, None)
        # the points of the tangled cable that the untangled one lacks, near the fingertips: the loop
        extra = loop[np.min(np.linalg.norm(loop[:, None] - plain[None], axis=2), axis=1) > 0.004]
        extra = extra[np.linalg.norm((extra - grip.tip)[:, :2], axis=1) <= sc.LOOP_RADIUS[1] + 0.01]
        assert len(extra) >= 10, len(extra)  # at least 2 * pi * 12 mm of cable, 6 mm apart
        cams = sc.cameras(layout, grip)
        for view in ("wrist45", "wrist225"):
            assert cams[view].project(extra)[2].mean() > 0.5, (seed, view)


def test_in_version_6_the_gripper_and_the_cable_follow_each_clips_entry():
    """Route decisions stand on the next clip's entry side, Go Next past the routed clip's far side, and
    the cable runs through every routed clip from its entry end."""
    r = np.random.default_rng(0)
    for seed in range(30):
        layout = sc.sample_layout(np.random.default_rng(seed), entry_ends=True)
        for state, side in ((TaskState(True, False, 1, 1), 1.0), (TaskState(True, False, 2, 1), -1.0)):
            c, d, _ = sc.clip_frame(layout, 1)
            u = (sc.decision_gripper(layout, state, r).tip - c) @ d
            assert np.sign(u) == side * layout.entries[1]
        grip = sc.decision_gripper(layout, TaskState(True, False, 2, 2), r)
        cable = sc.cable_points(layout, TaskState(True, False, 2, 2), grip, r)
        for k in range(2):
            c, d, _ = sc.clip_frame(layout, k)
            e = layout.entries[k]
            near = [np.linalg.norm(cable - p, axis=1) for p in (c + 0.03 * e * d, c, c - 0.03 * e * d)]
            assert max(x.min() for x in near) < 0.003
            first, middle, last = (int(np.argmin(x)) for x in near)
            assert first < middle < last


def test_which_end_takes_the_cable_is_a_visual_decision_with_cues_from_obvious_to_faint():
    layout = sc.sample_layout(np.random.default_rng(3), entry_ends=True)
    state = TaskState(True, False, 1, 1)
    grip = sc.gripper_from_clip(layout, 1, np.array([0.0, 0.0, 0.06, 0.1]), held=True)

    def views(**change):
        return _render_views(dataclasses.replace(layout, **change), state, grip)

    def mean_change(a, b):
        return np.mean([np.abs(a[v] - b[v]).mean() for v in ("wrist45", "wrist225")])

    plain = views(marks=None)
    faint = views(marks=np.tile([sc.MARK_LENGTH[0], sc.MARK_CONTRAST[0]], (N_CLIPS, 1)))
    obvious = views(marks=np.tile([sc.MARK_LENGTH[1], sc.MARK_CONTRAST[1]], (N_CLIPS, 1)))
    mirrored = views(
        marks=np.tile([sc.MARK_LENGTH[1], sc.MARK_CONTRAST[1]], (N_CLIPS, 1)), entries=-layout.entries
    )
    assert 0 < mean_change(faint, plain) < 0.5 * mean_change(obvious, plain)
    assert mean_change(obvious, mirrored) > mean_change(obvious, plain)  # paint on the other end: seen
