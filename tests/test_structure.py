"""The redesign's promises about the code itself (issue 15), checked on the source so they stay true:
one module reads the file layout, tasks' meanings live in the ``tasks`` package, commands are thin, and calls
across modules name their arguments."""

from __future__ import annotations

import ast
import re
import typing
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "myrmb_data"
MODULES = sorted(ROOT.rglob("*.py"))
# Seed keys are variadic by design: rng(seed, "iqa-epoch", task, epoch).
VARIADIC_KEYS = {"rng", "make_rng", "shuffled"}
# A task's name may be written only where its meaning lives: the tasks package, and its own source code
# (the readers of files whose layout is the task's: the synthetic world's samplers, Luo et al.'s release,
# the RLDS copy). The command line's two per-task flags of old (--policy-high, --policy-low) name theirs.
TASK_NAMES_ALLOWED = ("tasks/", "sources/synthetic/world.py", "sources/luo.py", "sources/rlds.py")
LEGACY_FLAGS = {"cli/options.py": 2}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), str(path))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_only_the_store_opens_hdf5_files():
    """Field names are read by name only inside the store package: no other module can reach the file."""
    offenders = []
    for path in MODULES:
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            if any(n.split(".")[0] == "h5py" for n in names) and not _rel(path).startswith("store/"):
                offenders.append(f"{_rel(path)}:{node.lineno}")
    assert offenders == []


def _is_task_name(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value in ("high", "low")


def task_branches(tree: ast.Module) -> list[str]:
    """Every place a module knows a task by name: `x == "high"`, `x in ("high", "low")`, a dict keyed
    by a task name, `d["low"]`, or a tuple of task names."""
    found = []
    for node in ast.walk(tree):
        hit = False
        if isinstance(node, ast.Compare):
            for side in [node.left, *node.comparators]:
                items = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                hit |= any(_is_task_name(i) for i in items)
        elif isinstance(node, ast.Dict):
            hit = any(k is not None and _is_task_name(k) for k in node.keys)
        elif isinstance(node, ast.Subscript):
            hit = _is_task_name(node.slice)
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            hit = sum(_is_task_name(e) for e in node.elts) >= 2
        if hit:
            found.append(f"{node.lineno} {ast.unparse(node)[:60]}")
    return found


def task_name_literals(tree: ast.Module) -> list[str]:
    """Every string constant in a module that is a built-in task's name."""
    return [f"{n.lineno}" for n in ast.walk(tree) if _is_task_name(n)]


def test_task_meaning_lives_in_tasks_py():
    """No task known by name outside the tasks package and the tasks' own sources: neither a branch on
    one (``task_branches``) nor any other literal of its name."""
    offenders = []
    for path in MODULES:
        rel = _rel(path)
        if rel.startswith(TASK_NAMES_ALLOWED):
            continue
        tree = _tree(path)
        offenders += [f"{rel}:{b}" for b in task_branches(tree)]
        literals = task_name_literals(tree)
        if len(literals) > LEGACY_FLAGS.get(rel, 0):
            offenders += [f"{rel}:{n}" for n in literals]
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
    """The choices the command line spells as types are their owners' (a config's settings take theirs
    from their owners in code; ``test_configs`` checks that the generated options list them)."""
    from myrmb_data import exports
    from myrmb_data.cli import options
    from myrmb_data.tasks.presets import BUILD_PRESETS, DECISION_PRESETS, IQA_PRESETS

    pairs = [
        (options.ExportFormat, exports.FORMATS),
        (options.BuildPreset, BUILD_PRESETS),
        (options.TrainPreset, tuple(IQA_PRESETS)),
        (options.TrainPreset, tuple(DECISION_PRESETS)),
    ]
    for literal, owner in pairs:
        assert typing.get_args(literal) == tuple(owner)


def _module_name(path: Path) -> str:
    parts = ["myrmb_data", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(sources: dict[str, ast.Module]) -> dict[str, set[str]]:
    """module -> the package modules it imports, at the top or inside a function. ``from P import m``
    of a submodule ``m`` is an edge to ``P.m`` alone (loading a package's child is not a cycle)."""
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for name, tree in sources.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in sources]
                targets = subs + ([node.module] if len(subs) < len(node.names) else [])
            else:
                continue
            graph[name] |= {t for t in targets if t in sources and t != name}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (every import cycle is inside one)."""
    order, low, stack, cycles = {}, {}, [], []

    def visit(v: str) -> None:
        order[v] = low[v] = len(order)
        stack.append(v)
        for w in graph[v]:
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            group = []
            while not group or group[-1] != v:
                group.append(stack.pop())
            if len(group) > 1:
                cycles.append(sorted(group))

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return cycles


def test_no_import_cycles():
    """Layers import downwards only: an implementation never imports the registry that loads it."""
    graph = import_graph({_module_name(p): _tree(p) for p in MODULES})
    assert import_cycles(graph) == []


def test_the_checks_find_what_they_look_for():
    """The checks are not vacuous: each flags a planted case and passes its keyword-only twin."""
    branch = ast.parse('def f(task):\n    return 1 if task == "high" else 2\n')
    assert task_branches(branch) == ['2 task == "high"'.replace('"', "'")]
    assert task_branches(ast.parse("def f(spec):\n    return spec.higher_is_better\n")) == []
    assert task_name_literals(ast.parse('f(task="low")\n"high level"\n')) == ["1"]
    call = "from myrmb_data.build.execution import run_build\nrun_build(a, b, c, d, e)\n"
    assert long_positional_calls(ast.parse(call)) == ["2 run_build (5)"]
    assert long_positional_calls(ast.parse(call.replace("d, e", "d, force=e"))) == []
    planted = {
        "myrmb_data.a": "from myrmb_data.b import f",
        "myrmb_data.b": "def g():\n    import myrmb_data.a",
    }
    graph = import_graph({k: ast.parse(v) for k, v in planted.items()})
    assert import_cycles(graph) == [["myrmb_data.a", "myrmb_data.b"]]
    assert import_cycles({"myrmb_data.a": {"myrmb_data.b"}, "myrmb_data.b": set()}) == []
    module = "from myrmb_data import distortions as D\nD.distort(a, b, c, d, e)\n"
    assert long_positional_calls(ast.parse(module)) == ["2 D.distort (5)"]


def test_modules_and_functions_stay_small():
    """A module a newcomer reads in one sitting (at most 500 lines), a function on one screen (60)."""
    import ast

    big, long = [], []
    for path in sorted(ROOT.rglob("*.py")):
        text = path.read_text()
        if len(text.splitlines()) > 500:
            big.append(f"{path.relative_to(ROOT.parent)} ({len(text.splitlines())} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 60:
                    long.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name} ({n} lines)")
    assert not big and not long, big + long


# The stages, foundations first: a package imports only those before it (docs/packages.md).
PACKAGE_ORDER = (
    "core",
    "distortions",
    "tasks",
    "sources",
    "store",
    "judges",
    "build",
    "iqa",
    "stats",
    "learning",
    "leaderboard",
    "exports",
    "cli",
)


def upward_imports(package: str, tree: ast.Module) -> list[str]:
    """Imports in ``package`` of a package at or after it in ``PACKAGE_ORDER`` (other than itself)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            parts = t.split(".")
            stage = parts[1] if parts[0] == "myrmb_data" and len(parts) > 1 else None
            if stage in PACKAGE_ORDER and PACKAGE_ORDER.index(stage) > PACKAGE_ORDER.index(package):
                found.append(f"{node.lineno} {t}")
                break
    return found


def test_packages_import_only_those_above_them():
    """The top level is the stages in ``PACKAGE_ORDER`` (and the public names' ``__init__``, the entry
    point's ``__main__``), each importing only the packages before it; docs/packages.md lists them so."""
    top = {p.name for p in ROOT.iterdir() if not p.name.startswith((".", "__pycache__"))}
    assert top == {*PACKAGE_ORDER, "__init__.py", "__main__.py", "py.typed"}
    offenders = []
    for path in MODULES:
        parts = path.relative_to(ROOT).parts
        if len(parts) > 1:
            offenders += [f"{_rel(path)}:{u}" for u in upward_imports(parts[0], _tree(path))]
    assert offenders == []
    documented = re.findall(r"^\| `([a-z]+)` \|", (ROOT.parent / "docs" / "packages.md").read_text(), re.M)
    assert tuple(documented) == PACKAGE_ORDER
    planted = ast.parse("def f():\n    from myrmb_data.build import run_policy\n")
    assert upward_imports("judges", planted) == ["2 myrmb_data.build"]
    assert upward_imports("iqa", planted) == []


def test_the_flat_layouts_module_names_still_import_as_the_moved_modules():
    """Code written against toolkit 0.3's flat layout keeps working: each old module name imports the
    module at its new home (the same object), with a DeprecationWarning naming it."""
    import importlib
    import warnings

    import myrmb_data

    for old, new in myrmb_data._MOVED.items():
        assert not (ROOT / f"{old.replace('.', '/')}.py").exists()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(f"myrmb_data.{old}")
        assert module is importlib.import_module(f"myrmb_data.{new}")
        assert [str(w.message) for w in caught] == [f"myrmb_data.{old} is now myrmb_data.{new}"]
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("myrmb_data.no_such_module")


def flags_in_errors(tree: ast.Module) -> list[str]:
    """Error messages (``MyRMBError(...)``, ``require_extra``'s) that spell a command-line flag."""
    flag = re.compile(r"(?<![\w-])--[a-z]")
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
        if name.startswith("MyRMB") and name.endswith("Error") or name == "require_extra":
            parts = [n.value for a in node.args for n in ast.walk(a) if isinstance(n, ast.Constant)]
            if any(isinstance(p, str) and flag.search(p) and "`" not in p for p in parts):
                found.append(f"{node.lineno}")
    return found


def test_library_errors_name_settings_not_flags():
    """Outside the command line, an error names a setting with ``errors.setting`` (a parameter to a
    Python caller, its flag on the command line), never a flag by hand (a quoted command excepted)."""
    offenders = []
    for path in MODULES:
        if not _rel(path).startswith("cli/"):
            offenders += [f"{_rel(path)}:{n}" for n in flags_in_errors(_tree(path))]
    assert offenders == []
    assert flags_in_errors(ast.parse('raise MyRMBError(f"--shard {x}: bad")')) == ["1"]
    assert flags_in_errors(ast.parse("raise MyRMBError(f\"{setting('shard', x)}: bad\")")) == []
