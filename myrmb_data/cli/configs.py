"""A command's options generated from a config dataclass (``core.config``): each field with a
``Setting`` becomes one Typer option, with the field's flag, help, default, choices and bounds, and the
command receives the config object made from them. A new setting is one field of its config.

    @app.command("eval-iqa")
    @from_config(EvalConfig)
    def eval_iqa(dataset: Path = o.DatasetOpt, cfg: EvalConfig = None, force: bool = o.ForceOpt): ...

The generated options take ``cfg``'s place in the command's signature, which Typer reads; a field
whose type is itself a config dataclass (``EvalConfig.opts``) gives its own fields' options.
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable, Iterator
from dataclasses import MISSING, Field, fields, is_dataclass
from typing import Any, Literal

import typer

from myrmb_data.core import errors
from myrmb_data.core.config import METADATA_KEY, SAME, Setting, choices_of


def flag(f: Field, s: Setting) -> str:
    return s.flag or "--" + f.name.replace("_", "-")


def _default(f: Field, s: Setting) -> Any:
    default = s.cli_default if s.cli_default is not SAME else f.default
    if default is MISSING:
        return ...  # required
    return (not default) if s.negate else default


def _annotation(f: Field, s: Setting, hint: Any) -> Any:
    if s.negate:
        return bool
    if s.choices is not None:
        return Literal[choices_of(s)]  # type: ignore[valid-type]
    return hint


def _option(f: Field, s: Setting, hint: Any) -> inspect.Parameter:
    name = flag(f, s)
    if s.flag and not s.negate:
        errors.FLAGS[f.name] = s.flag  # so that a message naming the setting names this flag
    default = _default(f, s)
    extra: dict[str, Any] = {}
    if s.check is not None:
        check = s.check
        extra["callback"] = lambda value: value if value is None else check(value, name)
    if default is None:
        extra["show_default"] = False
    info = typer.Option(default, name, help=s.help, min=s.minimum, max=s.maximum, **extra)
    kind = inspect.Parameter.KEYWORD_ONLY
    return inspect.Parameter(f.name, kind, default=info, annotation=_annotation(f, s, hint))


def _fields(cls: type) -> Iterator[tuple[Field, Setting, Any]]:
    """(field, setting, resolved type) of each command-line setting of ``cls``, nested configs'
    settings in the place of the field that holds them."""
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        s = f.metadata.get(METADATA_KEY)
        if s is None and is_dataclass(hints[f.name]):
            yield from _fields(hints[f.name])
        elif s is not None and s.cli:
            yield f, s, hints[f.name]


def option_of(cls: type, name: str) -> Any:
    """The Typer option of ``cls``'s setting ``name``, for a command that takes it without the rest."""
    return next(_option(f, s, hint).default for f, s, hint in _fields(cls) if f.name == name)


def options(cls: type) -> list[inspect.Parameter]:
    """The Typer parameters of every command-line setting of ``cls``."""
    return [_option(f, s, hint) for f, s, hint in _fields(cls)]


def make(cls: type, values: dict[str, Any]) -> Any:
    """``cls`` made from the command line's ``values`` (its settings' and its nested configs' values
    are taken out of ``values``); a setting the command line does not show keeps its default."""
    hints = typing.get_type_hints(cls)
    given: dict[str, Any] = {}
    for f in fields(cls):
        s = f.metadata.get(METADATA_KEY)
        if s is None and is_dataclass(hints[f.name]):
            given[f.name] = make(hints[f.name], values)
        elif s is not None and s.cli and f.name in values:
            value = values.pop(f.name)
            given[f.name] = (not value) if s.negate else value
    return cls(**given)


def from_config(cls: type, name: str = "cfg") -> Callable:
    """A decorator: the command's ``name`` parameter becomes ``cls``'s options, and the command is
    called with the ``cls`` object they make."""

    def decorate(fn: Callable) -> Callable:
        hints = typing.get_type_hints(fn)
        own = [
            p.replace(annotation=hints.get(p.name, p.annotation))
            for p in inspect.signature(fn).parameters.values()
        ]
        at = [p.name for p in own].index(name)
        generated = options(cls)
        params = [*own[:at], *generated, *own[at + 1 :]]
        params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in params]
        clash = {p.name for p in own} & {p.name for p in generated}
        if clash:
            raise TypeError(
                f"{fn.__name__}: {', '.join(sorted(clash))} both the command's and {cls.__name__}'s"
            )

        @functools.wraps(fn)
        def command(**values: Any) -> Any:
            cfg = make(cls, values)
            return fn(**values, **{name: cfg})

        command.__signature__ = inspect.Signature(params, return_annotation=None)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in params}
        return command

    return decorate
