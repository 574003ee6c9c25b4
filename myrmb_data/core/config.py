"""Settings that describe themselves: a config dataclass's field carries its help, its choices (taken
from the registry that owns them), its bounds and its command-line name, so that the command line
(``cli.configs`` generates a command's options from the dataclass), the checks and the record a file
keeps of its configuration are all read from one declaration. A new setting is one field."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import MISSING, Field, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from myrmb_data.core.devices import resolve_device
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import require_folder

METADATA_KEY = "myrmb"


class _Same:
    def __repr__(self) -> str:
        return "SAME"


SAME = _Same()  # ``Setting.cli_default``: the command line's default is the library's


@dataclass(frozen=True)
class Setting:
    """What a config field is to its users; see ``option``."""

    help: str
    # the valid values, or a function giving them (a registry that grows: the tasks)
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None
    minimum: int | None = None
    maximum: int | None = None
    label: str | None = None  # how messages name it ("view pool"); default: the field's name
    flag: str | None = None  # the command-line name; default ``--field-name``
    cli_default: Any = SAME  # where the command line's default differs from the library's
    check: Callable[[Any, str], Any] | None = None  # (value, flag) -> value, while the command line is parsed
    negate: bool = False  # a bool the command line shows as the flag that makes it False
    cli: bool = True  # False: set by the library only (e.g. from a preset)


def option(
    default: Any = MISSING,
    help: str = "",
    *,
    choices: Sequence[str] | Callable[[], tuple[str, ...]] | None = None,
    **kw: Any,
) -> Any:
    """A dataclass field with its ``Setting`` (``help``, ``choices``, bounds, flag ...) as metadata."""
    if choices is not None and not callable(choices):
        choices = tuple(choices)
    meta = {METADATA_KEY: Setting(help, choices, **kw)}
    return field(default=default, metadata=meta)


def settings(cls: type) -> Iterator[tuple[Field, Setting]]:
    """The fields of a config dataclass that carry a ``Setting``, in declaration order."""
    for f in fields(cls):
        if METADATA_KEY in f.metadata:
            yield f, f.metadata[METADATA_KEY]


def choices_of(s: Setting) -> tuple[str, ...] | None:
    return s.choices() if callable(s.choices) else s.choices


def check_settings(cfg: object) -> None:
    """Refuse, in one line, a value outside its field's choices or bounds (``None`` means unset)."""
    for f, s in settings(type(cfg)):
        value = getattr(cfg, f.name)
        if value is None:
            continue
        choices = choices_of(s)
        if choices is not None and isinstance(value, str) and value not in choices:
            raise MyRMBError(f"unknown {s.label or f.name} {value!r}; valid: {', '.join(choices)}")
        if s.minimum is None and s.maximum is None:
            continue
        if value < (s.minimum if s.minimum is not None else value) or (
            s.maximum is not None and value > s.maximum
        ):
            bounds = f"{s.minimum}..{s.maximum}" if s.maximum is not None else f"at least {s.minimum}"
            raise MyRMBError(f"{setting(f.name)} must be {bounds}, got {value}")


def record(cfg: object) -> dict:
    """Every field of ``cfg`` as JSON values: what a file records of the configuration that made it.
    A field chosen from a registry records its name; nested configs are records themselves."""
    return {f.name: _plain(getattr(cfg, f.name)) for f in fields(cfg)}


def _plain(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if is_dataclass(value) and not isinstance(value, type):
        name = getattr(value, "name", None)
        return name if isinstance(name, str) else record(value)
    return value


# ``Setting.check``s: a folder or device the user names is refused while the command line is
# parsed, before a command imports torch (seconds); the readers check again, with the same words.
def check_device(value: str, _flag: str) -> str:
    return resolve_device(value)


def check_folder(value: Path, flag: str) -> Path:
    """A folder the user names must be one, whether or not the command reads it."""
    return require_folder(value, flag)
