"""The shipped judges (issue 50): stored in fp16, pinned by SHA-256, used by a build whose configuration
they were trained for, never trained again, and refused in one line when missing or altered."""

import shutil
from dataclasses import replace

import pytest
import torch
from installed import myrmb, ok, refused

from myrmb_data.build import BuildConfig, build_dataset, resolve_policy
from myrmb_data.core import checkpoints, devices
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.progress import StageTimer
from myrmb_data.judges import frozen
from myrmb_data.judges.reference import (
    CHECKPOINT_FORMAT,
    description_key,
    load_checkpoint,
    training_description,
)
from myrmb_data.sources import get_source
from myrmb_data.store import DatasetFile
from myrmb_data.tasks.presets import get_preset


def test_a_frozen_judge_stores_its_large_tensors_in_fp16_and_loads_into_fp32(tiny_judges, tmp_path):
    src = tiny_judges["high"]
    sha, info = frozen.freeze(src, tmp_path / "a.pt")
    assert frozen.freeze(src, tmp_path / "b.pt")[0] == sha  # the same bytes every time
    _, payload = checkpoints.read(tmp_path / "a.pt", CHECKPOINT_FORMAT, "reference-policy", ("state_dict",))
    _, original = checkpoints.read(src, CHECKPOINT_FORMAT, "reference-policy", ("state_dict",))
    for name, t in payload["state_dict"].items():
        big = t.numel() >= frozen.FP16_MIN_VALUES and original["state_dict"][name].is_floating_point()
        assert t.dtype == (torch.float16 if big else original["state_dict"][name].dtype), name
    assert info["stored"]["from_sha256"] == checkpoints.file_sha256(src)
    policy, _, loaded_sha = load_checkpoint(tmp_path / "a.pt", "high")
    assert loaded_sha == sha
    for name, p in policy.state_dict().items():
        want = payload["state_dict"][name]
        assert p.dtype == original["state_dict"][name].dtype  # fp32 network, fp16-rounded values
        assert torch.equal(p, want.to(p.dtype)), name
    with pytest.raises(MyRMBError, match="also an input"):
        frozen.freeze(src, src, force=True)


def _ship(tiny_judges, folder, monkeypatch) -> dict[str, frozen.FrozenJudge]:
    """The tiny build's judges frozen into ``folder`` and pinned as if they were the shipped panel."""
    source, preset = get_source("synthetic"), get_preset("tiny")
    panel = {}
    for task, src in tiny_judges.items():
        sha, _ = frozen.freeze(src, folder / f"{task}-0.pt")
        key = description_key(training_description(task, source, 0, preset.policy(task)))
        panel[task] = frozen.FrozenJudge(task, 0, key, sha, checkpoints.file_sha256(src))
    monkeypatch.setattr(frozen, "PANEL", tuple(panel.values()))
    monkeypatch.setenv(frozen.FOLDER_VARIABLE, str(folder))
    return panel


def test_a_build_labels_with_the_shipped_judges_it_was_trained_for_without_training(
    tiny_judges, tmp_path, monkeypatch
):
    (tmp_path / "judges").mkdir()
    panel = _ship(tiny_judges, tmp_path / "judges", monkeypatch)
    cache = tmp_path / "empty-cache"
    monkeypatch.setenv("MYRMB_CACHE", str(cache))
    said = []
    cfg = BuildConfig("synthetic", get_preset("tiny"), seed=0)
    build_dataset(tmp_path / "shipped.h5", cfg, log=said.append)
    assert not any("training" in s for s in said), said
    assert not list(cache.glob("**/*.pt"))  # nothing trained, nothing cached
    given = {t: tmp_path / "judges" / f"{t}-0.pt" for t in panel}
    build_dataset(tmp_path / "given.h5", cfg, policies=given, log=lambda *_: None)
    with DatasetFile(tmp_path / "shipped.h5") as a, DatasetFile(tmp_path / "given.h5") as b:
        assert {t: p["sha256"] for t, p in a.attrs["policies"].items()} == {
            t: j.sha256 for t, j in panel.items()
        }
        assert a.digest == b.digest  # labelled by exactly the shipped files


def test_train_judges_takes_the_trained_judge_not_the_shipped_one(
    tiny_judges, policy_cache, tmp_path, monkeypatch
):
    cache = tmp_path / "cache"  # a copy: the seed-1 judge trained here stays out of the run's cache
    shutil.copytree(policy_cache, cache)
    monkeypatch.setenv("MYRMB_CACHE", str(cache))
    (tmp_path / "judges").mkdir()
    _ship(tiny_judges, tmp_path / "judges", monkeypatch)
    source, timer = get_source("synthetic"), StageTimer()
    cfg = BuildConfig("synthetic", get_preset("tiny"), seed=0)
    shipped = resolve_policy("low", cfg, source, None, timer, 1, log=lambda *_: None)
    trained = resolve_policy(
        "low", replace(cfg, train_judges=True), source, None, timer, 1, log=lambda *_: None
    )
    assert shipped.path == str(tmp_path / "judges" / "low-0.pt")
    # from the cache, as a build without shipped judges
    assert trained.path == str(cache / tiny_judges["low"].relative_to(policy_cache))
    seed_one = resolve_policy("low", replace(cfg, seed=1), source, None, timer, 1, log=lambda *_: None)
    # another seed is another configuration: not the shipped judge
    assert seed_one.path.startswith(str(cache)) and not seed_one.path.startswith(str(tmp_path / "judges"))


def test_a_missing_or_altered_shipped_judge_is_refused_in_one_line(tiny_judges, tmp_path, monkeypatch):
    (tmp_path / "judges").mkdir()
    panel = _ship(tiny_judges, tmp_path / "judges", monkeypatch)
    path = tmp_path / "judges" / "high-0.pt"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 1
    path.write_bytes(bytes(data))
    cfg = BuildConfig("synthetic", get_preset("tiny"), seed=0)
    with pytest.raises(MyRMBError, match="altered or replaced"):
        build_dataset(tmp_path / "x.h5", cfg, log=lambda *_: None)
    shutil.copy(tmp_path / "judges" / "low-0.pt", path)  # another judge under this judge's name
    with pytest.raises(MyRMBError, match="altered or replaced"):
        build_dataset(tmp_path / "x.h5", cfg, log=lambda *_: None)
    path.unlink()
    with pytest.raises(MyRMBError, match="no such shipped judge"):
        build_dataset(tmp_path / "x.h5", cfg, log=lambda *_: None)
    assert not (tmp_path / "x.h5").exists()
    assert {r["state"] for r in frozen.status()} == {"missing", "ok"}
    assert panel["high"].filename == "high-0.pt"


def test_the_default_build_is_labelled_by_the_shipped_panel():
    """The paper preset's default configuration is the one the shipped judges were trained for, so a
    refactor that changes the training description (and would silently retrain) fails here."""
    source, preset = get_source("synthetic"), get_preset("paper")
    assert (
        BuildConfig("synthetic", preset).panel == 3
        and BuildConfig("synthetic", get_preset("tiny")).panel == 1
    )
    for task in ("high", "low"):
        for seed in range(3):
            judge = frozen.shipped_for(task, source, seed, preset.policy(task))
            assert judge is not None and (judge.task, judge.seed) == (task, seed)
        assert frozen.shipped_for(task, source, 3, preset.policy(task)) is None
        other = replace(preset.policy(task), steps=499)  # another training is another judge
        assert frozen.shipped_for(task, source, 0, other) is None
        if devices.bf16_native("cpu"):  # where bf16 is trained in bf16 (elsewhere it trains in fp32)
            assert frozen.shipped_for(task, source, 0, replace(preset.policy(task), bf16=True)) is None


def test_the_installed_shipped_judges_are_whole_and_listed():
    rows = frozen.status()
    assert len(rows) == 6 and {r["state"] for r in rows} == {"ok"}, rows
    out = ok(myrmb("weights", "status"))
    assert "shipped judges (panel 1, myrmb_judges): 6 of 6 ok" in out
    for r in rows:
        assert f"{r['file']}  {r['task']}-level, seed {r['seed']}  sha256 {r['sha256']}  ok" in out


def test_the_installed_myrmb_refuses_a_missing_or_altered_shipped_judge(tmp_path):
    """Before anything is rendered or written: one line, exit 2, no retrain."""
    empty = tmp_path / "none"
    empty.mkdir()
    res = myrmb("build-dataset", "--out", tmp_path / "m.h5", env={frozen.FOLDER_VARIABLE: str(empty)})
    refused(res, "high-0.pt", "no such shipped judge")
    altered = tmp_path / "altered"
    shutil.copytree(frozen.package_dir(), altered)
    raw = bytearray((altered / "high-0.pt").read_bytes())
    raw[-100] ^= 0x10
    (altered / "high-0.pt").write_bytes(bytes(raw))
    res = myrmb("build-dataset", "--out", tmp_path / "m.h5", env={frozen.FOLDER_VARIABLE: str(altered)})
    refused(res, "high-0.pt", "altered or replaced")
    assert not (tmp_path / "m.h5").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_a_cached_judge_is_believed_only_as_what_its_name_says(
    tiny_judges, policy_cache, tmp_path, monkeypatch
):
    """Issue 51: a byte flipped inside a cached judge, or another seed's judge under this seed's name, is
    trained again, saying so; never used silently."""
    cache = tmp_path / "cache"
    shutil.copytree(policy_cache, cache)
    monkeypatch.setenv("MYRMB_CACHE", str(cache))
    low = cache / tiny_judges["low"].relative_to(policy_cache)
    whole = low.read_bytes()
    data = bytearray(whole)
    data[len(data) // 2] ^= 1  # inside the weights: torch still loads it
    low.write_bytes(bytes(data))
    load_checkpoint(low, "low")
    cfg, source = BuildConfig("synthetic", get_preset("tiny"), seed=0), get_source("synthetic")
    said = []
    judge = resolve_policy("low", cfg, source, None, StageTimer(), 1, log=said.append)
    assert any("its SHA-256 is not the one stored" in s and "training it again" in s for s in said), said
    assert judge.sha256 == checkpoints.file_sha256(tiny_judges["low"]) and low.read_bytes() == whole
    other = resolve_policy("low", replace(cfg, seed=1), source, None, StageTimer(), 1, log=lambda *_: None)
    shutil.copy(other.path, low)
    shutil.copy(other.path + ".sha256", str(low) + ".sha256")
    said.clear()
    judge = resolve_policy("low", cfg, source, None, StageTimer(), 1, log=said.append)
    assert any("records another configuration than its name's (seed 1, not 0)" in s for s in said), said
    assert judge.sha256 == checkpoints.file_sha256(tiny_judges["low"])


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ({"width": 33}, "a 33-channel layer is neither below 32 nor a multiple of 32"),
        ({"width": 100000}, "width must be a whole number from 1 to 256"),
        ({"width": "32"}, "width must be a whole number"),
        ({"fusion": "sum"}, "fusion must be one of mean, concat"),
        ({"history": "yes"}, "history must be true or false"),
        ({"task": "middle"}, "unknown task"),
    ],
)
def test_a_checkpoints_recorded_config_is_checked_before_a_network_is_built(
    tiny_judges, tmp_path, edit, needle
):
    """Issue 51: an edited config is one line naming the file and the value, not a traceback from the
    network's constructor or the allocator."""
    info, payload = checkpoints.read(
        tiny_judges["high"], CHECKPOINT_FORMAT, "reference-policy", ("state_dict",)
    )
    info["config"] = {**info["config"], **edit}
    checkpoints.save(tmp_path / "w.pt", info, {"state_dict": payload["state_dict"]})
    with pytest.raises(
        MyRMBError, match="its recorded reference-policy model is not one this toolkit builds"
    ) as e:
        load_checkpoint(tmp_path / "w.pt")
    assert needle in str(e.value) and str(tmp_path / "w.pt") in str(e.value)
