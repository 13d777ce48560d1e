"""Settings files: a dataclass's annotations are the schema of its TOML table.

A config file is input like a flag, so it is refused like a flag: one line naming the file
and the key. TOML values carry their own types and none is coerced (``true`` is not 1,
``"200"`` is not 200, ``8.0`` is not a count of 8): :func:`check_table` holds every key of a
table to the type its dataclass field is annotated with, refusing unknown keys at every
level; the dataclass's own checks then hold each value to its range. :func:`check_fields`
runs the same type checks on an instance built in Python, so what a file may not say, code
may not either.

Types understood: ``bool``, ``int`` (a whole number, not a bool), ``float`` (an int is fine:
TOML writes 200 for 200.0), ``str``, ``X | None``, ``tuple[X, ...]`` and ``tuple[X, Y]`` (a
list), ``dict[str, X]`` (a table) and a dataclass (a table of its fields).
"""

from __future__ import annotations

import dataclasses
import sys
import types
import typing
from contextlib import contextmanager
from pathlib import Path

from tmskills.errors import UserError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(path) -> dict:
    """The TOML file at ``path`` as a dict; one line naming the file for anything unreadable."""
    path = Path(path)
    try:
        payload = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"config file {path} not found") from None
    except IsADirectoryError:
        raise UserError(f"config file {path} is a folder; give a .toml file") from None
    except OSError as exc:
        raise UserError(f"config file {path}: cannot read it ({exc.strerror})") from None
    try:
        return tomllib.loads(payload.decode("utf-8"))
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise UserError(
            f"{path}: nested too deeply to read (arrays or inline tables inside one "
            f"another hundreds of levels deep); no config needs more than a few"
        ) from None


@contextmanager
def in_file(path):
    """Name ``path`` at the start of every :class:`UserError` raised inside: the key's file."""
    try:
        yield
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from None


def hints(cls) -> dict[str, object]:
    """The annotated type of each field of dataclass ``cls``."""
    resolved = typing.get_type_hints(cls)
    return {f.name: resolved[f.name] for f in dataclasses.fields(cls)}


def check_table(table, cls, name: str = "", extra: dict | None = None) -> dict:
    """Refuse a key of ``table`` that is no field of ``cls`` (nor in ``extra``: name -> type),
    and a value that is not of its field's type; returns ``table``.

    ``name`` is the table's dotted path in the file ("" at the top), named in every message.
    """
    schema = {**hints(cls), **(extra or {})}
    if not isinstance(table, dict):
        raise UserError(f"{name} must be a table, got {_shown(table)}")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        where = f" in [{name}]" if name else ""
        raise UserError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}{where}; "
            f"known: {', '.join(sorted(schema))}"
        )
    for key, value in table.items():
        check_value(f"{name}.{key}" if name else key, value, schema[key])
    return table


def check_fields(obj, name: str = "") -> None:
    """Hold every field of dataclass instance ``obj`` to its annotated type."""
    for key, hint in hints(type(obj)).items():
        check_value(f"{name}.{key}" if name else key, getattr(obj, key), hint)


def check_value(name: str, value, hint) -> None:
    """Refuse ``value`` unless it is a ``hint`` (see the module docstring); the message names ``name``."""
    if not _fits(value, hint, name):
        raise UserError(f"{name} must be {describe(hint)}, got {_shown(value)}")


def _fits(value, hint, name: str) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, arg, name) for arg in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (str, dict, list):
        return isinstance(value, hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return False
        items = args[:1] * len(value) if args[1:] == (Ellipsis,) else args
        if len(items) != len(value):
            return False
        for i, (item, item_hint) in enumerate(zip(value, items)):
            check_value(f"{name}[{i}]", item, item_hint)
        return True
    if origin is dict:
        if not isinstance(value, dict):
            return False
        for key, item in value.items():
            check_value(f"{name}.{key}", item, args[1])
        return True
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            check_fields(value, name)
            return True
        if isinstance(value, dict):
            check_table(value, hint, name)
            return True
        return False
    raise TypeError(f"settings: no check for the type {hint!r} of {name}")  # a bug, not the user's


def describe(hint) -> str:
    """``hint`` in words, as a message says what a value must be."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(a) for a in args if a is not type(None))
    if origin is tuple:
        if args[1:] == (Ellipsis,):
            return f"a list of {_plural(args[0])}"
        return f"a list of {len(args)} {_plural(args[0])}"
    if origin is dict or hint is dict or dataclasses.is_dataclass(hint):
        return "a table"
    if hint is list:
        return "a list"
    return {bool: "true or false", int: "a whole number", float: "a number", str: "a string (in quotes)"}.get(
        hint, str(hint)
    )


def _plural(hint) -> str:
    return {bool: "true or false values", int: "whole numbers", float: "numbers", str: "strings"}.get(
        hint, f"values of type {hint!r}"
    )


def _shown(value) -> str:
    """How a message shows a value: scalars as written, containers by kind."""
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    kind = {bool: "boolean", int: "whole number", float: "number", str: "string"}.get(type(value), type(value).__name__)
    shown = str(value).lower() if isinstance(value, bool) else repr(value)
    return f"{kind} {shown}"
