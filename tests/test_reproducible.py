"""The same dataset on every machine: fp32 by default, pinned CPU kernels recorded in the file, and
``myrmb compare`` to check one build against another."""

import json
import os
import shutil

import h5py
import numpy as np
import pytest
import torch
from installed import myrmb, ok, refused

from myrmb_data.build import BuildConfig, judge_training
from myrmb_data.core import devices, kernels
from myrmb_data.core.fileio import file_sha256
from myrmb_data.judges.reference import cache_key, training_on
from myrmb_data.sources import get_source
from myrmb_data.store.compare import compare, label_agreement
from myrmb_data.tasks.presets import get_preset


def test_the_default_build_is_fp32_even_where_the_cpu_has_bf16(monkeypatch):
    monkeypatch.setattr(devices, "bf16_native", lambda device: True)  # an AMX / AVX-512 BF16 CPU
    cfg = BuildConfig("synthetic", get_preset("paper"))
    assert cfg.precision == "fp32"
    for task in ("high", "low"):
        assert training_on(judge_training(cfg, task), "cpu").bf16 is False
    opt_in = BuildConfig("synthetic", get_preset("paper"), precision="bf16")
    assert training_on(judge_training(opt_in, "high"), "cpu").bf16 is True  # recorded, and cached apart
    src = get_source("synthetic")
    keys = {cache_key("high", src, 0, training_on(judge_training(c, "high"), "cpu")) for c in (cfg, opt_in)}
    assert len(keys) == 2


def test_the_file_records_the_kernels_that_computed_it(tiny_build):
    with h5py.File(tiny_build[0]) as f:
        rec = json.loads(f.attrs["kernels"])
        policies = json.loads(f.attrs["policies"])
        assert f.attrs["precision"] == "fp32"
    assert rec["aten_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert rec["mode"] == "pinned" and rec["cpu_flags"] == list(kernels.cpu_flags())
    if "avx2" in kernels.cpu_flags():  # the pinning applies on every x86-64 CPU with AVX2
        assert rec["aten_cpu_capability"] == "AVX2" and rec["variables"] == kernels.PINNED
    for task in ("high", "low"):
        assert policies[task]["trained_on"]["kernels"] == rec["aten_cpu_capability"]
        assert policies[task]["trained_on"]["precision"] == "fp32"


@pytest.mark.slow
def test_a_judge_trains_to_the_same_bytes_whatever_threads_the_machine_offers(tiny_build, tmp_path):
    # a machine's core count sets torch's default threads, and oneDNN's gradient sums follow it: the
    # tiny build's low-level judge was trained where the suite's OpenMP threads were offered (conftest),
    # this one where two more are
    out = tmp_path / "judge.pt"
    more = str(int(os.environ["OMP_NUM_THREADS"]) + 2)
    env = {"OMP_NUM_THREADS": more, "MYRMB_CACHE": str(tmp_path / "cache")}
    ok(myrmb("train-reference-policy", "--task", "low", "--preset", "tiny", "--out", out, env=env))
    payload = torch.load(out, weights_only=True)
    assert json.loads(payload["info_json"])["trained_on"]["threads"] == 2
    with h5py.File(tiny_build[0]) as f:
        assert file_sha256(out) == json.loads(f.attrs["policies"])["low"]["sha256"]


@pytest.mark.slow
def test_a_build_on_other_kernels_is_refused_unless_asked_for(tmp_path):
    if "avx2" not in kernels.cpu_flags():
        pytest.skip("the kernels are pinned only on x86-64 CPUs with AVX2")
    env = {"ATEN_CPU_CAPABILITY": "default", "MYRMB_CACHE": str(tmp_path / "cache")}
    res = myrmb("build-dataset", "--preset", "tiny", "--out", tmp_path / "t.h5", env=env)
    refused(res, "not the pinned AVX2 ones", "ATEN_CPU_CAPABILITY='default'", "MYRMB_KERNELS=native")
    assert not (tmp_path / "t.h5").exists() and not (tmp_path / "cache").exists()


@pytest.mark.slow
def test_an_unknown_kernel_mode_is_refused_by_every_command_that_trains_or_labels(tiny_build, tmp_path):
    """Issue 51: ``$MYRMB_KERNELS`` is checked once, where every training and labelling passes."""
    env = {"MYRMB_KERNELS": "avx9000", "MYRMB_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "j.pt"
    train = ("train-reference-policy", "--preset", "tiny", "--task", "low", "--out", out)
    iqa = ("train-iqa", "--task", "low", "--dataset", tiny_build[0], "--preset", "tiny", "--out", out)
    for args in (train, iqa, ("build-dataset", "--preset", "tiny", "--out", tmp_path / "t.h5")):
        refused(myrmb(*args, env=env), "$MYRMB_KERNELS='avx9000'; valid: pinned, native")
    assert not out.exists() and not (tmp_path / "t.h5").exists()


@pytest.mark.slow
def test_native_kernels_are_recorded_and_their_judges_cached_apart(tiny_build, tmp_path, policy_cache):
    # this process pinned its own kernels, and a child inherits the variables: a user's shell has none
    env = {"MYRMB_KERNELS": "native", "MYRMB_CACHE": str(policy_cache), **dict.fromkeys(kernels.PINNED)}
    out = tmp_path / "native.h5"
    ok(myrmb("build-dataset", "--preset", "tiny", "--out", out, env=env))
    with h5py.File(out) as f:
        rec = json.loads(f.attrs["kernels"])
    assert rec["mode"] == "native" and rec["variables"] == dict.fromkeys(kernels.PINNED)
    cached = sorted(p.name for p in policy_cache.glob("policies/*.pt"))
    rep = compare(tiny_build[0], out)
    if rec["aten_cpu_capability"] != "AVX2":  # another CPU's kernels: other judges, in their own entries
        assert len(cached) >= 4
    for task in ("high", "low"):
        assert rep["tasks"][task]["same_samples"]
        assert "images/side" not in rep["tasks"][task]["different_fields"]  # images do not use torch


@pytest.mark.slow
def test_compare_reports_identical_fields_and_label_closeness(tiny_build, tmp_path):
    path = tiny_build[0]
    rep = json.loads(ok(myrmb("compare", path, path, "--json")))
    assert rep["identical"] and rep["tasks"]["high"]["different_fields"] == []
    same = rep["tasks"]["low"]["labels"]["ed"]
    assert same["max_abs_diff"] == same["max_rel_diff"] == 0 and same["spearman"] == pytest.approx(1.0)
    other = tmp_path / "b.h5"
    other.write_bytes(path.read_bytes())
    with h5py.File(other, "r+") as f:
        ed = f["low/ed"][()]
        bump = np.where(f["low/level"][()] > 0, ed * (1 + 1e-3), ed)
        f["low/ed"][()] = bump.astype(np.float32)
        f.attrs["content_digest"] = "0" * 64  # whatever: compare reads the values, not the claims
    res = myrmb("compare", path, other)
    assert res.returncode == 1 and "the contents differ" in res.stdout
    assert "low: 260 rows; 19 fields byte-identical, 1 differ (ed)" in res.stdout
    rep = compare(path, other)
    m = rep["tasks"]["low"]["labels"]["ed"]
    assert m["max_rel_diff"] == pytest.approx(1e-3, rel=1e-3) and m["spearman"] == pytest.approx(1.0)
    assert rep["tasks"]["high"]["different_fields"] == []


def test_compare_believes_no_recorded_digest(tiny_build, tmp_path):
    """Issue 51: q reversed in place with the digests left as they were, or a task group deleted, is not
    'identical content'."""
    path = tiny_build[0]
    edited = tmp_path / "edited.h5"
    shutil.copy(path, edited)
    with h5py.File(edited, "r+") as f:
        f["high/q"][()] = f["high/q"][()][::-1]
    res = myrmb("compare", path, edited)
    assert res.returncode == 1 and "the contents differ" in res.stdout, res.stdout
    assert "though both record the same digest: a file was changed after it was written" in res.stdout
    assert "(q)" in res.stdout
    shutil.copy(path, edited)
    with h5py.File(edited, "r+") as f:
        del f["low"]
    res = myrmb("compare", path, edited)
    assert "identical content" not in res.stdout + res.stderr
    assert res.returncode in (1, 2), (res.returncode, res.stdout, res.stderr)


def test_label_agreement_against_scipy():
    from scipy import stats

    g = np.random.default_rng(0)
    a = g.random(50)
    b = a + g.normal(0, 0.1, 50)
    m = label_agreement(a, b)
    assert m["spearman"] == pytest.approx(stats.spearmanr(a, b).statistic)
    assert m["max_abs_diff"] == pytest.approx(np.abs(a - b).max())
    assert label_agreement(np.ones(3), np.ones(3))["spearman"] is None
