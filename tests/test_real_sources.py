"""Real sources: Luo et al.'s pickles and the RLDS TFRecord shards, in their upstream layouts."""

import json
import struct

import crc32c
import cv2
import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from myrmb_data.core.errors import MyRMBError
from myrmb_data.sources import get_source
from myrmb_data.sources.luo import tool_frame_action
from myrmb_data.sources.real import FramePlan
from myrmb_data.sources.tfrecord import iter_records, parse_example


def _frames(r, n, size=128):
    base = r.integers(0, 256, (n, 1, 1, 3), dtype=np.uint8)
    noise = r.integers(0, 40, (n, size, size, 3), dtype=np.uint8)
    return (base + noise).astype(np.uint8)


def _pose(r, n):
    q = Rotation.random(n, random_state=int(r.integers(1 << 30))).as_quat()
    return np.concatenate([r.uniform(-0.3, 0.3, (n, 2)), r.uniform(0.05, 0.2, (n, 1)), q], 1)


def make_luo(root, r, lengths=(14, 20, 17), n_high=80, size=96):
    """The authors' layout: route trajectories traj.npy and the primitive-selection npy (both pickled)."""
    for i, t in enumerate(lengths):
        d = root / "routing" / f"traj_{i:03d}"
        d.mkdir(parents=True)
        traj = {
            "actions": list(r.uniform(-1.5, 1.5, (t, 4))),
            "observations/tcp_pose": list(_pose(r, t)),
            "observations/side": list(_frames(r, t, size)),
            "observations/top": list(_frames(r, t, size)),
            "observations/wrist45": list(_frames(r, t, size)),
            "observations/wrist225": list(_frames(r, t, size)),
        }
        np.save(d / "traj.npy", traj)
    seq = np.zeros((n_high, 6), np.int64)
    for i in range(n_high):
        k = i % 8  # episodes of 8 steps: history fills up from padding
        seq[i, 6 - min(k, 6) :] = r.integers(1, 5, min(k, 6))
    high = {
        "robot_state": _pose(r, n_high).astype(np.float32),
        "side_image": _frames(r, n_high, size),
        "wrist45_image": _frames(r, n_high, size),
        "wrist225_image": _frames(r, n_high, size),
        "primitive_sequence": seq,
        "labels": r.integers(0, 4, n_high),
    }
    (root / "e2e").mkdir()
    np.save(root / "e2e" / "primitive_selection_offline_dataset.npy", high)
    return root


# --- TFRecord / Example written independently of the reader: protobuf's own encoder + crc32c ---


def _masked(data: bytes) -> int:
    c = crc32c.crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def write_tfrecord(path, payloads):
    with open(path, "wb") as fh:
        for data in payloads:
            head = struct.pack("<Q", len(data))
            fh.write(head + struct.pack("<I", _masked(head)) + data + struct.pack("<I", _masked(data)))


def episode_example(r, t, encode=".png", drop=None) -> bytes:
    from tfrecord import example_pb2

    ex = example_pb2.Example()
    f = ex.features.feature

    def png(img):
        return cv2.imencode(encode, img)[1].tobytes()

    for view in ("image", "top_image", "wrist45_image", "wrist225_image"):
        f[f"steps/observation/{view}"].bytes_list.value.extend(png(x) for x in _frames(r, t))
    f["steps/observation/robot_state"].float_list.value.extend(_pose(r, t).astype(np.float32).ravel())
    f["steps/action/world_vector"].float_list.value.extend(r.uniform(-1.2, 1.2, 3 * t))
    f["steps/action/rotation_delta"].float_list.value.extend(r.uniform(-1, 1, 3 * t))
    f["steps/action/terminate_episode"].float_list.value.extend([0.0] * t)
    for flag in ("is_first", "is_last", "is_terminal"):
        f[f"steps/{flag}"].int64_list.value.extend([int(flag == "is_first")] + [0] * (t - 1))
    if drop:
        del f[drop]
    return ex.SerializeToString()


def make_rlds(root, r, episodes=((12, 15), (18,)), **kw):
    root.mkdir(parents=True, exist_ok=True)
    for s, lengths in enumerate(episodes):
        name = f"berkeley_cable_routing-train.tfrecord-{s:05d}-of-{len(episodes):05d}"
        write_tfrecord(root / name, [episode_example(r, t, **kw) for t in lengths])
    return root


def test_parse_example_keeps_every_list_element():
    from tfrecord import example_pb2

    ex = example_pb2.Example()
    ex.features.feature["b"].bytes_list.value.extend([b"one", b"", b"three"])
    ex.features.feature["f"].float_list.value.extend([1.5, -2.25, 3.0])
    ex.features.feature["i"].int64_list.value.extend([0, -1, 2**40])
    got = parse_example(ex.SerializeToString())
    assert got["b"] == ("bytes", [b"one", b"", b"three"])
    assert got["f"][0] == "float" and got["f"][1].tolist() == [1.5, -2.25, 3.0]
    assert got["i"][0] == "int64" and got["i"][1].tolist() == [0, -1, 2**40]


def test_frame_plan_is_stratified_prefix_stable_and_disjoint():
    lengths = [100, 50, 250, 600]
    plan = FramePlan(lengths, seed=0, task="low", origin="t")
    ep, step = plan.frames(range(100), "reference")
    counts = np.bincount(ep, minlength=4)
    assert np.all(np.abs(counts - 100 * np.array(lengths) / 1000) <= 1.5)  # proportional to length
    ep10, _ = plan.frames(range(10), "reference")
    assert np.array_equal(ep10, ep[:10])  # the first K do not depend on how many are asked for
    frames = {
        s: set(zip(*plan.frames(range(len(plan.pools[s])), s))) for s in ("reference", "policy", "policy-val")
    }
    assert not frames["reference"] & frames["policy"] and not frames["policy"] & frames["policy-val"]
    assert sum(map(len, frames.values())) == 1000
    assert np.all(step < np.array(lengths)[ep])
    with pytest.raises(MyRMBError, match="use a smaller preset"):
        plan.frames([750], "reference")


def test_tool_frame_action_matches_the_adjoint():
    r = np.random.default_rng(0)
    pose = _pose(r, 5)
    act = r.uniform(-0.5, 0.5, (5, 4))
    got = tool_frame_action(act, pose)
    for i in range(5):
        rot = Rotation.from_quat(pose[i, 3:]).as_matrix()
        px, py, pz = pose[i, :3]
        hat = np.array([[0, -pz, py], [pz, 0, -px], [-py, px, 0]])
        adj = np.block([[rot, np.zeros((3, 3))], [hat @ rot, rot]])
        twist = adj @ np.array([*act[i, :3], 0, 0, act[i, 3]])
        np.testing.assert_allclose(got[i], np.clip([*twist[:3], twist[5]], -1, 1), atol=1e-6)


def _build(run_cli, source, out, *extra):
    return run_cli("build-dataset", "--preset", "tiny", "--source", source, "--out", out, *extra)


@pytest.mark.slow
def test_luo_raw_builds_a_tiny_myrmb_end_to_end(tmp_path, run_cli, policy_cache):
    root = make_luo(tmp_path / "luo", np.random.default_rng(1))
    out = tmp_path / "luo.h5"
    code, _, err = _build(run_cli, f"luo-raw:{root}", out)
    assert code == 2 and "can run arbitrary code; pass --trust-pickle" in err and not out.exists()
    code, _, err = _build(run_cli, f"luo-raw:{root}", out, "--trust-pickle")
    assert code == 0, err
    code, _, err = run_cli("validate", out)
    assert code == 0, err
    with h5py.File(out, "r") as f:
        assert len(f["high/level"]) == len(f["low/level"]) == 10 * 26
        ep, step = f["low/episode"][()], f["low/step"][()]
        assert set(ep) <= {0, 1, 2} and np.all(step < np.array([14, 20, 17])[ep])
        assert f["high/images/side"].shape[1:] == (128, 128, 3)  # 96 px frames resized
        refs = f["low/level"][()] == 0
        # the stored action is the authors' tool-frame transform of the file's action at that step
        i = int(np.flatnonzero(refs)[0])
        traj = np.load(sorted((root / "routing").glob("*/traj.npy"))[ep[i]], allow_pickle=True).item()
        want = tool_frame_action(
            np.array(traj["actions"])[[step[i]]], np.array(traj["observations/tcp_pose"])[[step[i]]]
        )
        np.testing.assert_allclose(f["low/action"][i], want[0], atol=1e-6)
        assert f.attrs["source_spec"] == f"luo-raw:{root}"
    _exports_whole_trajectories(run_cli, out, tmp_path / "lerobot", {"low": [14, 20, 17]}, "--trust-pickle")


def _exports_whole_trajectories(run_cli, build, out, lengths, *extra):
    """The LeRobot export of a real build: each reference's whole source episode at 10 fps, its sampled
    step carrying the label and the stored sample's pixels."""
    import pandas as pd

    code, _, err = run_cli("export", build, "--format", "lerobot", "--out", out, "--episodes", "1", *extra)
    assert code == 0, err
    with h5py.File(build, "r") as f:
        for task, n in lengths.items():
            info = json.loads((out / task / "meta" / "info.json").read_text())
            assert info["fps"] == 10
            eps = pd.read_parquet(out / task / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
            data = pd.concat(pd.read_parquet(p) for p in sorted((out / task / "data").rglob("*.parquet")))
            for ep in eps.to_dict("records"):
                frames = data[data["episode_index"] == ep["episode_index"]]
                assert len(frames) == n[int(frames["source.episode"].iloc[0])]  # the whole trajectory
                row = np.flatnonzero(
                    (f[f"{task}/ref_id"][()] == ep["myrmb/ref_id"])
                    & (f[f"{task}/distortion"][()] == ep["myrmb/distortion"].encode())
                    & (f[f"{task}/level"][()] == ep["myrmb/level"])
                )[0]
                assert ep["myrmb/labelled_frame"] == f[f"{task}/step"][row]
                one = frames[frames["quality.labelled"] == 1]
                assert one["frame_index"].tolist() == [f[f"{task}/step"][row]]
                img = cv2.imdecode(
                    np.frombuffer(one["observation.images.wrist45"].iloc[0]["bytes"], np.uint8), 1
                )
                assert np.array_equal(img[..., ::-1], f[f"{task}/images/wrist45"][row])


def test_luo_raw_skill_map_and_bad_files(tmp_path, run_cli):
    root = make_luo(tmp_path / "luo", np.random.default_rng(2), lengths=(9,), n_high=40)
    src = get_source(f"luo-raw:{root}?skill_map=1,0,3,2", trust_pickle=True)
    b = src.references("high", range(5), 0)
    raw = np.load(root / "e2e" / "primitive_selection_offline_dataset.npy", allow_pickle=True).item()
    rows = np.concatenate([[0], np.cumsum(src.high_arrays["_episode_lengths"])])[b.provenance["episode"]]
    rows = rows + b.provenance["step"]
    assert np.array_equal(b.arrays["skill"], np.array([1, 0, 3, 2])[raw["labels"][rows]])
    with pytest.raises(MyRMBError, match="permutation of 0..3"):
        get_source(f"luo-raw:{root}?skill_map=0,0,1,2")

    high = root / "e2e" / "primitive_selection_offline_dataset.npy"
    for change, message in [
        (lambda d: d.pop("labels"), "missing key 'labels'"),
        (
            lambda d: d.update(wrist45_image=d["wrist45_image"][..., 0]),
            "key 'wrist45_image' is uint8 (40, 96, 96)",
        ),
        (lambda d: d.update(side_image=d["side_image"].astype(np.float32)), "key 'side_image' is float32"),
        (lambda d: d.update(primitive_sequence=d["primitive_sequence"][:, :3]), "key 'primitive_sequence'"),
        (lambda d: d.update(labels=d["labels"] + 7), "values outside 0..3"),
    ]:
        d = dict(raw)
        change(d)
        np.save(high, d)
        out = tmp_path / "x.h5"
        code, _, err = _build(run_cli, f"luo-raw:{root}", out, "--trust-pickle")
        assert code == 2 and str(high) in err and message in err, (message, err)
        assert err.strip().count("\n") == 0 and not out.exists()


@pytest.mark.slow
def test_rlds_builds_the_low_level_task_end_to_end(tmp_path, run_cli, policy_cache):
    root = make_rlds(tmp_path / "rlds", np.random.default_rng(3))
    out = tmp_path / "rlds.h5"
    code, _, err = _build(run_cli, f"rlds:{root}", out)
    assert code == 2 and "routing (low-level) data only" in err and not out.exists()
    code, _, err = _build(run_cli, f"high=synthetic,low=rlds:{root}", out)
    assert code == 0, err
    with h5py.File(out, "r") as f:
        ep, step = f["low/episode"][()], f["low/step"][()]
        assert set(ep) <= {0, 1, 2}
        i = int(np.flatnonzero(f["low/level"][()] == 0)[0])
        shard = sorted(root.iterdir())[0 if ep[i] < 2 else 1]
        records = [d for _, d in iter_records(shard)]
        from tfrecord import example_pb2

        ex = example_pb2.Example.FromString(records[ep[i] if ep[i] < 2 else 0])
        png = ex.features.feature["steps/observation/wrist225_image"].bytes_list.value[step[i]]
        want = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        assert np.array_equal(f["low/images/wrist225"][i], want)
        wv = np.array(ex.features.feature["steps/action/world_vector"].float_list.value).reshape(-1, 3)
        rd = np.array(ex.features.feature["steps/action/rotation_delta"].float_list.value).reshape(-1, 3)
        np.testing.assert_allclose(
            f["low/action"][i], np.clip([*wv[step[i]], rd[step[i], 2]], -1, 1), atol=1e-6
        )
    _exports_whole_trajectories(run_cli, out, tmp_path / "lerobot", {"low": [12, 15, 18]})


@pytest.mark.slow
def test_rlds_damage_is_one_line_naming_shard_and_offset(tmp_path, run_cli):
    r = np.random.default_rng(4)
    cases = {}
    good = make_rlds(tmp_path / "good", r, episodes=((6, 7),))
    shard = next(good.iterdir())
    data = bytearray(shard.read_bytes())
    first_len = struct.unpack("<Q", data[:8])[0]
    second = 16 + first_len
    flipped = bytearray(data)
    flipped[second + 12 + 40] ^= 0xFF
    cases["crc"] = (bytes(flipped), f"bad data CRC of the record at offset {second}")
    cases["truncated"] = (bytes(data[: second + 100]), f"truncated record at offset {second}")
    for name, (payload, message) in cases.items():
        d = tmp_path / name
        d.mkdir()
        (d / shard.name).write_bytes(payload)
        code, _, err = _build(run_cli, f"high=synthetic,low=rlds:{d}", tmp_path / f"{name}.h5")
        assert code == 2 and f"{d / shard.name}: {message}" in err and not (tmp_path / f"{name}.h5").exists()
    bad = make_rlds(tmp_path / "missing", r, episodes=((5,),), drop="steps/observation/wrist225_image")
    code, _, err = _build(run_cli, f"high=synthetic,low=rlds:{bad}", tmp_path / "m.h5")
    assert code == 2 and "record at offset 0: missing feature 'steps/observation/wrist225_image'" in err
    gif = make_rlds(tmp_path / "gif", r, episodes=((5,),), encode=".bmp")
    with pytest.raises(
        MyRMBError, match="record at offset 0, steps/observation/wrist45_image step .*neither PNG nor JPEG"
    ):
        get_source(f"rlds:{gif}").references("low", range(3), 0)


def test_a_real_source_refuses_a_task_it_does_not_give(tmp_path):
    """Luo et al.'s release gives the high and low tasks, the RLDS copy the low one; any other task
    is one line, not read as another task's files."""
    from myrmb_data.sources.luo import LuoRawSource
    from myrmb_data.sources.report import source_tasks
    from myrmb_data.sources.rlds import RLDSSource

    (tmp_path / "luo").mkdir()
    (tmp_path / "rlds").mkdir()
    luo = LuoRawSource(str(tmp_path / "luo"), trust_pickle=True)
    assert source_tasks(luo) == ("high", "low") and source_tasks(RLDSSource(str(tmp_path / "rlds"))) == (
        "low",
    )
    with pytest.raises(MyRMBError, match="source luo-raw gives the tasks high, low, not 'toy'"):
        luo.references("toy", [0], seed=0)
