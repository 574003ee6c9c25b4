"""Sharded builds: shards from separate processes and from a Dask cluster merge to the single build."""

import json
import os
import random
import shutil
import signal
import threading
import time

import h5py
import numpy as np
import pytest

from myrmb_data.build import BuildConfig, shard_range
from myrmb_data.core.errors import MyRMBError
from myrmb_data.store import attrs_digest, content_digest
from myrmb_data.tasks.presets import get_preset


def test_shard_ranges_tile_whole_chunks():
    for n, chunk, count in [(10, 4, 3), (1192, 16, 7), (5, 4, 4), (1000, 16, 1)]:
        ranges = [shard_range(n, chunk, i, count) for i in range(1, count + 1)]
        assert [i for r in ranges for i in r] == list(range(n))
        assert all(r.start % chunk == 0 for r in ranges)
    with pytest.raises(MyRMBError, match="index must be 1..3"):
        shard_range(10, 4, 0, 3)


@pytest.mark.slow
def test_shards_from_separate_processes_merge_in_any_order(tiny_build, process_shards, tmp_path, run_cli):
    path, summary = tiny_build
    with h5py.File(process_shards[1], "r") as f:
        assert f.attrs["kind"] == "myrmb-shard" and np.isnan(f["high/q"][()]).all()
        assert f["high/ed"][()].max() > 0
    shuffled = process_shards[:]
    random.Random(1).shuffle(shuffled)
    code, out, err = run_cli("merge", *shuffled, "--out", tmp_path / "merged.h5")
    assert code == 0, err
    with h5py.File(tmp_path / "merged.h5", "r") as f:
        assert f.attrs["content_digest"] == summary["content_digest"] == content_digest(f)
        with h5py.File(path, "r") as single:
            assert np.array_equal(f["low/q"][()], single["low/q"][()])
    code, _, err = run_cli("validate", tmp_path / "merged.h5")
    assert code == 0, err


@pytest.mark.slow
def test_merge_refuses_bad_shard_sets(tiny_build, process_shards, tmp_path, policy_cache, run_cli):
    s1, s2, s3 = process_shards
    out = tmp_path / "m.h5"

    def refused(*paths):
        code, _, err = run_cli("merge", *paths, "--out", out)
        assert code == 2 and err.count("myrmb: error:") == 1 and not out.exists()
        return err.strip().splitlines()[-1]

    assert "shard 2/3 is missing" in refused(s1, s3)
    copy = tmp_path / "copy.h5"
    shutil.copyfile(s2, copy)
    err = refused(s1, s2, copy, s3)
    assert "shard 2/3 given twice" in err and str(copy) in err
    half = tmp_path / "half.h5"
    shutil.copyfile(s3, half)
    with h5py.File(half, "r+") as f:
        f.attrs["complete"] = False
    assert f"{half}: incomplete shard file" in refused(s1, s2, half)
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(s3.read_bytes()[:5000])
    assert f"{trunc}: not a readable HDF5 file" in refused(s1, s2, trunc)
    assert "not a MyRMB shard file" in refused(s1, s2, tiny_build[0])
    # shards of other builds: attributes as a build with seed 1, or one cut into 4 shards, writes them
    other, four = tmp_path / "seed1.h5", tmp_path / "four.h5"
    for copy in (other, four):
        shutil.copyfile(s3, copy)
    with h5py.File(other, "r+") as f:
        f.attrs["seed"] = 1
        f.attrs["attrs_digest"] = attrs_digest(f)
    with h5py.File(four, "r+") as f:
        f.attrs["shard"] = json.dumps({**json.loads(f.attrs["shard"]), "count": 4})
        f.attrs["attrs_digest"] = attrs_digest(f)
    err = refused(s1, s2, other)
    assert f"{other}: a different build configuration" in err and "seed" in err
    assert "shard of 4 shards" in refused(s1, s2, four)


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("dask.distributed")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.mark.slow
def test_dask_build_survives_a_killed_worker_and_equals_the_single_build(
    tiny_build, dask_client, tmp_path, policy_cache
):
    from myrmb_data.build.distributed import build_with_dask

    cfg = BuildConfig("synthetic", get_preset("tiny"))
    pids = dask_client.run(os.getpid)
    folder = tmp_path / "d.h5.shards"
    result, killed = {}, []

    def run():
        try:  # the default shard count (2 per worker: 4) gives shards with no rows of a task
            result["summary"] = build_with_dask(
                tmp_path / "d.h5",
                cfg,
                workers=2,
                client=dask_client,
                log=lambda *_: None,
            )
        except Exception as exc:  # reported below
            result["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    deadline = time.time() + 300
    while not killed and time.time() < deadline and t.is_alive():
        partial = list(folder.glob(".shard-*.h5.*.partial"))
        if partial:  # a shard is half written: kill the worker writing it
            name = partial[0].name[1:].split(".h5.")[0]  # .shard-I-of-N.h5.<pid>.<random>.partial
            for addr, keys in dask_client.processing().items():
                if any(name.replace("shard-", "myrmb-shard-") in str(k) for k in keys) and addr in pids:
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.append(name)
                    break
        time.sleep(0.05)
    t.join(600)
    assert killed, "no shard was caught half-written"
    assert "error" not in result, result.get("error")
    assert result["summary"]["content_digest"] == tiny_build[1]["content_digest"]
    assert not list(folder.glob("*.partial")) and not list(folder.glob(".*.partial"))
    assert sorted(p.name for p in folder.glob("shard-*")) == [f"shard-{i}-of-4.h5" for i in (1, 2, 3, 4)]
    with h5py.File(folder / "shard-1-of-4.h5") as f:  # empty shards merge all the same
        assert [f[t].attrs["count"] for t in ("high", "low")] == [0, 0]
    # a rerun finds the complete shards and only merges
    lines = []
    again = build_with_dask(
        tmp_path / "e.h5",
        cfg,
        shards=4,
        client=dask_client,
        shard_dir=folder,
        log=lines.append,
    )
    assert again["content_digest"] == tiny_build[1]["content_digest"]
    assert "4 of 4 shards already complete" in lines[0]
    assert f"the shards stay in {folder} (" in lines[-1] and "only merges them" in lines[-1]
