"""Issue 51's own sweep: every command of the command line, every file it reads and every place it writes,
fed what a careless or hostile user would feed it.

The recipes below give each command one invocation on the tiny build's files; ``@NAME`` is an input
(a file of ``World``), ``^EXT`` an output. The sweep takes each recipe, replaces one input or one output
at a time with a hostile one, and expects what every refusal owes the user: status 2, one line
``myrmb: error: ...`` naming the path it is about, no traceback, nothing written, no input changed.
An output folder that exists (holding a user's file) or holds the inputs may also be written into, beside
what is there, by a command that writes its own files into a folder: nothing that was there may change.
Two completeness tests keep it whole: every command the app registers has a recipe, and every path
parameter of every command appears in one, so a new command or option is swept the day it lands.

The cases run in-process (``myrmb_data.cli.main``, what the executable calls once loaded), about 0.1 s
each where a process would take 2 s; ``test_the_sweep_agrees_with_the_installed_executable`` runs one
case of each kind through the installed ``myrmb`` to show the two agree.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from installed import myrmb, refused

from myrmb_data.cli import app
from myrmb_data.iqa.evaluate import per_sample_scores

# --- the recipes ------------------------------------------------------------------------------------

# command words and arguments; "@h5" etc. are World's inputs, "^h5" etc. outputs (the suffix is the
# file's extension, "^dir" a folder)
LINES = [
    "references --task high --count 3 --out ^h5",
    "preview --count 2 --out ^png",
    "show-distortions --out ^png",
    "source-report --count 4 --source luo-raw:@srcdir",
    "build-dataset --preset tiny --out ^h5 --policy high=@judge --policy low=@judgelow",
    "build-dataset --preset tiny --out ^h5 --policy-high @judge --policy-low @judgelow",
    "build-dataset --preset tiny --out ^h5 --executor dask --shards 2 --shard-dir ^dir",
    "merge @h5 --out ^h5",
    "info @h5",
    "publish-labels @h5 --out ^dir --description sweep",
    "validate @h5",
    "compare @h5 @h5b",
    "export @h5 --format hf --out ^dir",
    "export @h5 --format iqa-folder --out ^dir",
    "export @h5 --format lerobot --out ^dir",
    "stats @h5 --out ^dir",
    "card @card --check",
    "judge-agreement @h5 --policy high=@judge --references 3 --out ^csv",
    "judge-agreement @h5 --policy-high @judge --references 3",
    "judge-agreement @h5 --policy-low @judgelow --references 3",
    "eval-iqa --method psnr --dataset @h5 --bootstrap 0 --out ^json",
    "eval-iqa --method psnr --dataset @h5 --task high --bootstrap 0 --scores-out ^csv",
    "eval-iqa --predictions @preds --dataset @h5 --task high --bootstrap 0",
    "eval-iqa --method psnr --dataset @h5 --labels @labels --bootstrap 0",
    "eval-iqa --method learned --checkpoint @ckpt --dataset @h5 --bootstrap 0",
    "eval-iqa --method lpips --dataset @h5 --weights-dir @wdir --bootstrap 0",
    "train-iqa --task high --dataset @h5 --preset tiny --out ^pt --weights-dir @wdir",
    "train-iqa --task high --dataset @h5 --preset tiny --out @ckpt --resume",
    "predict-iqa @ckpt --dataset @h5 --out ^csv --weights-dir @wdir",
    "gradient-maps @ckpt --dataset @h5 --out ^dir --weights-dir @wdir",
    "report @result --out ^md",
    "methods --weights-dir @wdir",
    "submit @preds --meta @meta --dataset @h5 --board ^dir",
    "train-reference-policy --task high --preset tiny --out ^pt",
    "freeze-judge @judge --out ^pt",
    "train-policy --task high --iqa @ckpt --dataset @h5 --preset tiny --out ^pt",
    "weights status --weights-dir @wdir",
    "weights import @weightfile --weights-dir ^dir",
    "experiment decision --dataset @h5 --iqa @ckpt --iqa @ckptlow --preset tiny --seeds 1 --out ^dir",
    "panel-harm @h5",
    "leaderboard render --board @board",
    "leaderboard check --dataset @h5 --board @board",
    "leaderboard rebase --dataset @h5 --board @board",
    "leaderboard template --dataset @h5 --task high",
]
RECIPES = [tuple(line.split()) for line in LINES]

# inputs that are folders; every other input is a file
FOLDER_INPUTS = {"srcdir", "wdir", "board"}


@functools.cache
def _commands() -> dict[str, object]:
    """Every leaf command of the app, by its words ("weights import")."""

    def walk(cmd, words):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                yield from walk(sub, [*words, name])
        else:
            yield " ".join(words), cmd

    return dict(walk(typer.main.get_command(app), []))


def _words(recipe: tuple[str, ...]) -> str:
    commands = _commands()
    for n in (2, 1):
        if " ".join(recipe[:n]) in commands:
            return " ".join(recipe[:n])
    raise AssertionError(f"no command {recipe[:2]}")


# --- the files every recipe reads -------------------------------------------------------------------


@dataclass
class World:
    folder: Path
    files: dict[str, Path]

    def digest(self) -> dict[str, str]:
        """What every input holds now (files' bytes, folders' listings with their files' bytes)."""
        return {name: _tree_digest(path) for name, path in self.files.items()}


LARGE = 1 << 20  # a file this size or larger is compared by its inode's status, not its bytes


def _tree_digest(path: Path) -> str:
    """Files' bytes; a large file (the builds) by inode, size and change time instead, which every write
    moves (st_ctime cannot be set back): hashing 130 MB twice per case was a third of the sweep's time."""
    h = hashlib.sha256()
    paths = sorted(path.rglob("*")) if path.is_dir() else [path]
    for p in paths:
        h.update(str(p.relative_to(path.parent)).encode())
        if p.is_file():
            st = p.stat()
            large = st.st_size >= LARGE
            h.update(
                repr((st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)).encode()
                if large
                else p.read_bytes()
            )
    return h.hexdigest()


def _run(*args) -> None:
    from myrmb_data.cli import main

    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        assert exc.code in (0, None), args


@pytest.fixture(scope="module")
def world(tiny_build, tiny_judges, iqa_ckpts, tmp_path_factory) -> World:
    path, summary = tiny_build
    d = tmp_path_factory.mktemp("sweep-world")
    files = {"h5": d / "tiny.h5", "h5b": d / "tiny-copy.h5"}
    for p in files.values():
        shutil.copyfile(path, p)
    for name, src in (("judge", tiny_judges["high"]), ("judgelow", tiny_judges["low"])):
        files[name] = shutil.copyfile(src, d / f"{name}.pt")
    for name, src in (("ckpt", iqa_ckpts["high"]), ("ckptlow", iqa_ckpts["low"])):
        files[name] = shutil.copyfile(src, d / f"{name}.pt")
    scores = per_sample_scores(path, "high", "psnr")
    files["preds"] = d / "preds.csv"
    scores.to_csv(files["preds"], index=False)
    files["meta"] = d / "meta.json"
    files["meta"].write_text(
        json.dumps(
            {
                "method": "PSNR (sweep)",
                "authors": ["A. Tester"],
                "paper": "https://example.org/psnr",
                "code": "",
                "task": "high",
                "reference": "full",
                "higher_is_better": True,
                "dataset_digest": summary["content_digest"],
                "training_data": "none",
                "architecture": "pixel MSE",
            }
        )
    )
    import h5py

    with h5py.File(path) as f:
        ids, q = f["high/sample_id"][()].astype(str), f["high/q"][()]
    files["labels"] = d / "labels.csv"
    pd.DataFrame({"task": "high", "sample_id": ids, "q": q}).to_csv(files["labels"], index=False)
    files["result"] = d / "result.json"
    _run("eval-iqa", "--method", "psnr", "--dataset", path, "--bootstrap", "0", "--out", files["result"])
    files["board"] = d / "board"
    _run("submit", files["preds"], "--meta", files["meta"], "--dataset", path, "--board", files["board"])
    files["card"] = shutil.copyfile(Path(__file__).parents[1] / "DATASET_CARD.md", d / "DATASET_CARD.md")
    files["srcdir"] = d / "luo"
    files["srcdir"].mkdir()
    files["wdir"] = d / "weights"
    files["wdir"].mkdir()
    files["weightfile"] = d / "alexnet-owt-7be5be79.pth"
    files["weightfile"].write_bytes(np.random.default_rng(0).bytes(4096))
    return World(d, files)


# --- hostile inputs and outputs ---------------------------------------------------------------------


def _missing(src: Path, case: Path) -> Path:
    return case / f"missing{src.suffix}"


def _folder(src: Path, case: Path) -> Path:
    (case / f"folder{src.suffix}").mkdir()
    return case / f"folder{src.suffix}"


def _empty(src: Path, case: Path) -> Path:
    (case / f"empty{src.suffix}").write_bytes(b"")
    return case / f"empty{src.suffix}"


def _garbage(src: Path, case: Path) -> Path:
    (case / f"garbage{src.suffix}").write_bytes(np.random.default_rng(1).bytes(5000))
    return case / f"garbage{src.suffix}"


def _truncated(src: Path, case: Path) -> Path:
    data = src.read_bytes()
    (case / f"truncated{src.suffix}").write_bytes(data[: len(data) // 2])
    return case / f"truncated{src.suffix}"


def _fifo(src: Path, case: Path) -> Path:
    os.mkfifo(case / f"fifo{src.suffix}")
    return case / f"fifo{src.suffix}"


def _a_file(src: Path, case: Path) -> Path:
    (case / "a-file").write_text("not a folder\n")
    return case / "a-file"


FILE_INPUTS = {
    "missing": _missing,
    "folder": _folder,
    "empty": _empty,
    "garbage": _garbage,
    "truncated": _truncated,
    "fifo": _fifo,
}
FOLDER_INPUT_KINDS = {"missing": _missing, "a file": _a_file}


def _exists(ext: str, case: Path) -> Path:
    out = case / f"taken.{ext}" if ext != "dir" else case / "taken"
    if ext == "dir":
        out.mkdir()
        (out / "thesis.tex").write_text("a user's file\n")
    else:
        out.write_text("a user's file\n")
    return out


def _under_a_file(ext: str, case: Path) -> Path:
    (case / "a-file").write_text("not a folder\n")
    return case / "a-file" / ("out" if ext == "dir" else f"out.{ext}")


def _read_only(ext: str, case: Path) -> Path:
    return Path("/sys") / (f"myrmb-sweep-{os.getpid()}" + ("" if ext == "dir" else f".{ext}"))


OUTPUT_KINDS = {"exists": _exists, "under a file": _under_a_file, "read-only place": _read_only}


def _cases():
    for i, recipe in enumerate(RECIPES):
        label = f"{i:02d}-{' '.join(a for a in recipe[:2] if not a.startswith('-'))}"
        for pos, arg in enumerate(recipe):
            name = _token(arg)
            if name is None:
                continue
            kinds = FOLDER_INPUT_KINDS if name in FOLDER_INPUTS else FILE_INPUTS
            for kind in kinds:
                yield pytest.param(recipe, pos, "input", kind, id=f"{label}-@{name}-{kind}")
        for pos, arg in enumerate(recipe):
            if arg.startswith("^"):
                has_input = any("@" in a for a in recipe)
                for kind in OUTPUT_KINDS:
                    # a folder that exists, for a command with inputs, is the "an input" case's: the folder
                    # of its inputs (a command that writes beside files, or deletes them, changes an input)
                    if not (arg == "^dir" and kind == "exists" and has_input):
                        yield pytest.param(recipe, pos, "output", kind, id=f"{label}-{arg}-{kind}")
                if has_input:
                    yield pytest.param(recipe, pos, "output", "an input", id=f"{label}-{arg}-an input")


def _token(arg: str) -> str | None:
    """The World input an argument names ("high=@judge" -> "judge", "luo-raw:@srcdir" -> "srcdir")."""
    return arg.split("@", 1)[1] if "@" in arg else None


def _argv(recipe, world: World, case: Path, pos: int | None = None, value: Path | None = None) -> list[str]:
    argv = []
    for i, arg in enumerate(recipe):
        if i == pos:
            arg = arg.split("@")[0] + str(value) if "@" in arg else str(value)
        elif "@" in arg:
            arg = arg.split("@")[0] + str(world.files[_token(arg)])
        elif arg.startswith("^"):
            arg = str(case / ("out" if arg == "^dir" else f"out.{arg[1:]}"))
        argv.append(arg)
    return argv


@contextlib.contextmanager
def _deadline(seconds: int):
    def expired(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _listing(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in folder.rglob("*")
    }


@pytest.mark.parametrize("recipe, pos, side, kind", list(_cases()))
def test_every_command_refuses_a_hostile_file_in_one_line(world, tmp_path, run_cli, recipe, pos, side, kind):
    case = tmp_path / "case"
    case.mkdir()
    if side == "input":
        src = world.files[_token(recipe[pos])]
        maker = (FOLDER_INPUT_KINDS if src.is_dir() else FILE_INPUTS)[kind]
        hostile = maker(src, case)
        argv = _argv(recipe, world, case, pos, hostile)
    elif kind == "an input":  # with --force, where the command has it: still never over what it reads
        first = next(world.files[_token(a)] for a in recipe if "@" in a)
        hostile = world.folder if recipe[pos] == "^dir" else first
        force = ["--force"] if any("--force" in p.opts for p in _commands()[_words(recipe)].params) else []
        argv = [*_argv(recipe, world, case, pos, hostile), *force]
    else:
        hostile = OUTPUT_KINDS[kind](recipe[pos][1:], case)
        argv = _argv(recipe, world, case, pos, hostile)
    before, inputs = _listing(case), world.digest()
    with _deadline(60):  # a refusal comes before any work; a case that blocks or works fails here
        code, out, err = run_cli(*argv)
    assert "Traceback" not in out + err, err
    assert world.digest() == inputs, (argv, "changed an input")
    if code == 0 and recipe[pos] == "^dir" and kind in ("exists", "an input"):
        # a command that writes its own files into a folder may write beside a user's: it must leave
        # every file that was there as it was
        after = _listing(case)
        assert all(after.get(name) == data for name, data in before.items()), (argv, "changed a file")
        return
    assert code == 2, (argv, code, out[-1000:], err[-2000:])
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("myrmb: error: "), (argv, err)
    if not (recipe[pos] == "^dir" and kind == "exists"):  # there, the refusal may be of an input
        assert hostile.name in lines[0], (argv, lines[0])
    assert _listing(case) == before, (argv, "wrote or deleted", set(_listing(case)) ^ set(before))


def test_every_command_has_a_recipe():
    swept = {_words(r) for r in RECIPES}
    assert set(_commands()) == swept, set(_commands()) ^ swept


def test_every_path_parameter_is_swept():
    """Each parameter a command takes a path (or a list of paths) in appears in one of its recipes with
    an input or an output in it, so a new file option cannot slip past the sweep."""
    from pathlib import Path as P

    missing = []
    for words, cmd in _commands().items():
        recipes = [r for r in RECIPES if _words(r) == words]
        for param in cmd.params:
            annotation = str(param.type_descriptor.annotation)
            if param.type_descriptor.annotation is not P and "Path" not in annotation:
                continue
            flags = set(param.opts)
            swept = any(
                (param.param_type_name == "argument" and any(a.startswith(("@", "^")) for a in r))
                or any(a in flags and r[i + 1].startswith(("@", "^")) for i, a in enumerate(r[:-1]))
                for r in recipes
            )
            if not swept:
                missing.append(f"{words} {param.opts or param.name}")
    assert not missing, "\n".join(missing)


@pytest.mark.slow
@pytest.mark.parametrize(
    "recipe, pos, kind",
    [
        ("info @h5", 1, "garbage"),
        ("stats @h5 --out ^dir", 1, "fifo"),
        ("eval-iqa --method psnr --dataset @h5 --bootstrap 0 --out ^json", 8, "read-only place"),
        ("export @h5 --format lerobot --out ^dir", 5, "exists"),
    ],
)
def test_the_sweep_agrees_with_the_installed_executable(world, tmp_path, recipe, pos, kind):
    assert recipe in LINES
    recipe = tuple(recipe.split())
    case = tmp_path / "case"
    case.mkdir()
    if recipe[pos].startswith("^"):
        hostile = OUTPUT_KINDS[kind](recipe[pos][1:], case)
    else:
        hostile = FILE_INPUTS[kind](world.files[_token(recipe[pos])], case)
    before = _listing(case)
    refused(myrmb(*_argv(recipe, world, case, pos, hostile)), hostile.name)
    assert _listing(case) == before
