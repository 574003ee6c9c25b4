"""The redesign's promises about the code itself (issue 15), checked on the source so they stay true:
one module reads the file layout, tasks' meanings live in ``tasks.py``, commands are thin, and calls
across modules name their arguments."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "myrmb_data"
MODULES = sorted(ROOT.rglob("*.py"))
# Seed keys are variadic by design: rng(seed, "iqa-epoch", task, epoch).
VARIADIC_KEYS = {"rng", "make_rng", "shuffled"}
# Sources read files whose layout differs per task (Luo et al.'s pickles, RLDS episodes, the synthetic
# world's samplers): that knowledge is theirs.
TASK_BRANCHES_ALLOWED = ("sources/",)


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), str(path))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_only_the_store_opens_hdf5_files():
    """Field names are read by name only inside store.py: no other module can reach the file."""
    offenders = []
    for path in MODULES:
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            if any(n.split(".")[0] == "h5py" for n in names) and path.name != "store.py":
                offenders.append(f"{_rel(path)}:{node.lineno}")
    assert offenders == []


def task_branches(tree: ast.Module) -> list[str]:
    """Every `x == "high"` / `x != "low"` comparison of a module."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and all(isinstance(op, (ast.Eq, ast.NotEq)) for op in node.ops):
            sides = [node.left, *node.comparators]
            if any(isinstance(s, ast.Constant) and s.value in ("high", "low") for s in sides):
                found.append(f"{node.lineno} {ast.unparse(node)}")
    return found


def test_task_meaning_lives_in_tasks_py():
    """No `task == "high"` (or "low") outside tasks.py, except where a source reads its own files."""
    offenders = []
    for path in MODULES:
        rel = _rel(path)
        if rel != "tasks.py" and not rel.startswith(TASK_BRANCHES_ALLOWED):
            offenders += [f"{rel}:{b}" for b in task_branches(_tree(path))]
    assert offenders == []


def _imported_callables(tree: ast.Module) -> tuple[set[str], set[str]]:
    """(functions and classes imported from the package, the package's modules imported by alias)."""
    names, modules = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("myrmb_data"):
            folder = ROOT.parent.joinpath(*node.module.split("."))
            for a in node.names:
                is_module = (folder / f"{a.name}.py").is_file() or (folder / a.name).is_dir()
                (modules if is_module else names).add(a.asname or a.name)
    return names, modules


def long_positional_calls(tree: ast.Module) -> list[str]:
    """Calls of the package's functions from another module with more than four positional arguments."""
    names, modules = _imported_callables(tree)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id in names:
            callee = f.id
        elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in modules:
            callee = f"{f.value.id}.{f.attr}"
        else:
            continue
        positional = [a for a in node.args if not isinstance(a, ast.Starred)]
        if len(positional) > 4 and callee.split(".")[-1] not in VARIADIC_KEYS:
            found.append(f"{node.lineno} {callee} ({len(positional)})")
    return found


def test_calls_across_modules_take_at_most_four_positional_arguments():
    offenders = []
    for path in MODULES:
        offenders += [f"{_rel(path)}:{c}" for c in long_positional_calls(_tree(path))]
    assert offenders == []


def _commands():
    for path in sorted((ROOT / "cli").glob("*.py")):
        for node in _tree(path).body:
            if isinstance(node, ast.FunctionDef) and any(
                isinstance(d, ast.Call) and isinstance(d.func, ast.Attribute) and d.func.attr == "command"
                for d in node.decorator_list
            ):
                yield path, node


def test_commands_are_thin():
    """Every command: parse, build a keyword-only config, call one package function, print."""
    commands = list(_commands())
    assert len(commands) >= 25
    long = []
    for path, fn in commands:
        body = fn.body[1:] if isinstance(fn.body[0], ast.Expr) else fn.body  # the docstring
        lines = fn.end_lineno - body[0].lineno + 1
        if lines > 30:
            long.append(f"{_rel(path)}:{fn.name} {lines} lines")
    assert long == []


def test_cli_choices_match_their_owners():
    from myrmb_data import build, confidence, criteria, devices, exports
    from myrmb_data.cli import options
    from myrmb_data.iqa import learned
    from myrmb_data.presets import DECISION_PRESETS, IQA_PRESETS

    pairs = [
        (options.Precision, devices.PRECISIONS),
        (options.Normalisation, criteria.NORMALISATIONS),
        (options.Executor, build.EXECUTORS),
        (options.IQAModel, learned.MODELS),
        (options.Variant, confidence.VARIANTS),
        (options.ExportFormat, exports.FORMATS),
        (options.TrainPreset, tuple(IQA_PRESETS)),
        (options.TrainPreset, tuple(DECISION_PRESETS)),
    ]
    for literal, owner in pairs:
        assert typing.get_args(literal) == tuple(owner)


def test_the_checks_find_what_they_look_for():
    """The checks are not vacuous: each flags a planted case and passes its keyword-only twin."""
    branch = ast.parse('def f(task):\n    return 1 if task == "high" else 2\n')
    assert task_branches(branch) == ['2 task == "high"'.replace('"', "'")]
    assert task_branches(ast.parse("def f(spec):\n    return spec.higher_is_better\n")) == []
    call = "from myrmb_data.build import run_build\nrun_build(a, b, c, d, e)\n"
    assert long_positional_calls(ast.parse(call)) == ["2 run_build (5)"]
    assert long_positional_calls(ast.parse(call.replace("d, e", "d, force=e"))) == []
    module = "from myrmb_data import distortions as D\nD.distort(a, b, c, d, e)\n"
    assert long_positional_calls(ast.parse(module)) == ["2 D.distort (5)"]
