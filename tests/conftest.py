import os

# Before torch starts: one intra-op thread per test process. The suite runs a worker per core (-n auto),
# and each worker's torch (and every `myrmb` it starts) would otherwise take every core: on 2 cores,
# test_confidence.py and test_learned.py took 201 s oversubscribed and 119 s like this. What defines a
# dataset runs on its own fixed thread count (judges: JUDGE_THREADS, labels: label_threads).
os.environ.setdefault("OMP_NUM_THREADS", "1")
# and threads that sleep when idle: torch's OpenMP threads otherwise spin while waiting for work, taking a
# core another test process needs (the judges train on 2 threads whatever the suite's count); on 2
# cores test_panel.py and test_reproducible.py took 131 and 113 s spinning, 90 s passive
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# and the `myrmb` processes the tests start keep the package's compiled bytecode (__pycache__, ignored by
# git): where the environment says PYTHONDONTWRITEBYTECODE, every one of the suite's ~250 processes
# would compile the package again, about 0.3 s of CPU each
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

# first: importing myrmb_data pins the CPU kernels (myrmb_data.core.kernels) before numpy, cv2 and torch start
import myrmb_data  # noqa: E402, F401

# isort: split
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from myrmb_data.core.fileio import file_sha256
from myrmb_data.iqa import weights

# Module and session fixtures are made once per xdist worker, unless made with ``made_once`` (below): the
# tests that share one of these costly ones run on one worker (``--dist loadgroup``, pyproject's
# addopts), so that it is made once per run.
_SHARED_ONCE = ("process_shards", "panel_build", "high_ckpt", "hf_export", "seven")


def pytest_collection_modifyitems(items):
    for item in items:
        shared = [name for name in _SHARED_ONCE if name in getattr(item, "fixturenames", ())]
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))


@pytest.fixture()
def run_cli(capsys):
    """Run ``myrmb ARGS`` in-process; return (exit code, stdout, stderr)."""
    from myrmb_data.cli import main

    def run(*args: str):
        code = 0
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.fixture(scope="session")
def baselines_script():
    """``baselines_script("paired")``: that script of baselines/ as a module, to run its functions
    in-process."""
    import importlib.util
    from pathlib import Path

    def load(name: str):
        path = Path(__file__).parents[1] / "baselines" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(f"baselines_{name}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory, worker_id) -> Path:
    """A folder every xdist worker of this run shares (the parent of their own temporary folders)."""
    base = tmp_path_factory.getbasetemp()
    return base if worker_id == "master" else base.parent


def made_once(name: Path, make) -> None:
    """``make()`` by the first worker that asks for ``name``; the others wait for it and reuse what it
    made."""
    from filelock import FileLock

    done = name.with_name(name.name + ".done")
    with FileLock(name.with_name(name.name + ".lock")):
        if not done.exists():
            make()
            done.touch()


@pytest.fixture(scope="session")
def policy_cache(run_dir):
    """A private reference-policy cache for the whole run, shared by its workers (entries are written
    atomically, as two users' builds share one cache)."""
    path = run_dir / "policy-cache"
    path.mkdir(exist_ok=True)
    old = os.environ.get("MYRMB_CACHE")
    os.environ["MYRMB_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("MYRMB_CACHE", None)
    else:
        os.environ["MYRMB_CACHE"] = old


@pytest.fixture(scope="session")
def tiny_build(run_dir, policy_cache):
    """One `--preset tiny` dataset (10 + 10 references, 520 rows) that most build tests share: made
    once per run, by the first worker that needs it. Tests copy it before changing it."""
    from myrmb_data.build import BuildConfig, build_dataset
    from myrmb_data.tasks.presets import get_preset

    out = run_dir / "tiny-build" / "tiny.h5"

    def make() -> None:
        summary = build_dataset(
            out, BuildConfig("synthetic", get_preset("tiny"), seed=0), log=lambda *_: None
        )
        out.with_name("summary.json").write_text(json.dumps(summary))

    out.parent.mkdir(exist_ok=True)
    made_once(out, make)
    return out, json.loads(out.with_name("summary.json").read_text())


@pytest.fixture(scope="session")
def tiny_judges(tiny_build, policy_cache) -> dict[str, Path]:
    """The cached checkpoint of each judge that labelled the tiny build: the file its configuration is
    cached under (the cache also holds the judges that other tests' seeds and sources trained, some with
    the same bytes under another configuration's name)."""
    from myrmb_data.judges.reference import cache_key
    from myrmb_data.sources import get_source
    from myrmb_data.store import DatasetFile
    from myrmb_data.tasks.presets import get_preset

    with DatasetFile(tiny_build[0]) as f:
        used = {task: p["sha256"] for task, p in f.attrs["policies"].items()}
    out = {}
    for task, sha in used.items():
        key = cache_key(task, get_source("synthetic"), 0, get_preset("tiny").policy(task))
        out[task] = policy_cache / "policies" / f"{task}-{key}.pt"
        assert file_sha256(out[task]) == sha, task
    return out


@pytest.fixture(scope="session")
def iqa_ckpts(run_dir, tiny_build) -> dict[str, Path]:
    """The tiny build's learned IQA model per task (``myrmb train-iqa --preset tiny``), made once per run."""
    from myrmb_data.iqa.learned import IQAConfig
    from myrmb_data.iqa.train import train_iqa
    from myrmb_data.tasks.presets import get_iqa_preset

    folder = run_dir / "iqa-ckpts"
    folder.mkdir(exist_ok=True)
    out = {task: folder / f"{task}.pt" for task in ("high", "low")}

    def make() -> None:
        for task, path in out.items():
            train_iqa(tiny_build[0], IQAConfig(task), get_iqa_preset("tiny", task), path, seed=0)

    made_once(folder / "trained", make)
    return out


@pytest.fixture(scope="session")
def train_tiny_judge():
    """``train(task, out, seed)``: a reference policy of the tiny preset trained in-process, as
    ``myrmb train-reference-policy --task TASK --preset tiny --seed SEED --out OUT`` trains it."""
    from myrmb_data.judges.reference import train_and_save
    from myrmb_data.sources import get_source
    from myrmb_data.tasks.presets import get_preset

    def train(task: str, out, seed: int) -> None:
        train_and_save(task, get_source("synthetic"), get_preset("tiny").policy(task), out, seed=seed)

    return train


@pytest.fixture()
def weight_home(tmp_path, monkeypatch):
    """A temporary TORCH_HOME and CLIP cache, with our registry trusting the files the test writes."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("MYRMB_WEIGHTS", raising=False)
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)

    def put(key, obj, cache="torch_hub"):
        w = weights.WEIGHTS[key]
        folder = weights.cache_dirs()[w.cache]
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / w.filename
        torch.save(obj, path)
        if w.sha256 is not None:  # the test's random file stands in for the published one
            monkeypatch.setitem(weights.WEIGHTS, key, dataclasses.replace(w, sha256=file_sha256(path)[:8]))
        else:  # no published checksum: as `myrmb weights import` does, record the file's SHA-256
            weights.record_pin(folder, w.filename, file_sha256(path))
        return path

    return put


@pytest.fixture(scope="session")
def process_shards(tiny_build, tmp_path_factory, policy_cache):
    """The three shards of the tiny build, each built by its own `myrmb` process."""
    d = tmp_path_factory.mktemp("shards")
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "myrmb_data",
                "build-dataset",
                "--preset",
                "tiny",
                "--shard",
                f"{i}/3",
                "--out",
                str(d / f"s{i}.h5"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        for i in (1, 2, 3)
    ]
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()[-2000:]
    return [d / f"s{i}.h5" for i in (1, 2, 3)]
