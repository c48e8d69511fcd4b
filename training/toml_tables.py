"""TOML files into dataclasses, strictly: unknown or missing keys and values of the wrong type are
refused in one line that names the key and the file (and table).

A field's type says what a value may be: a nested dataclass (a table), ``Literal`` (one of some
values), a union, ``tuple[X, ...]`` or ``tuple[X, Y]`` (a list), ``dict``, ``bool``, ``int``, ``float``
(an int is accepted and converted) or ``str``.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Literal


class ConfigError(ValueError):
    """A config that is not valid TOML, has unknown or missing keys, or a value of the wrong type."""


def read_toml(path: Path, what: str = "config", error: type[ValueError] = ConfigError) -> dict:
    """The tables of a TOML file; ``error`` (one line naming ``what`` and the file) if it is missing or invalid."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{what} {str(path)!r} does not exist")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} {path.name} is not valid TOML: {e}") from None


def settings(cls: type) -> set[str]:
    """The keys a config dataclass takes."""
    return {f.name for f in dataclasses.fields(cls)}


def check_keys(cls: type, table: dict, where: str, renamed: dict[str, str] | None = None) -> None:
    """Refuse keys of ``table`` that ``cls`` does not have (``renamed``: old key -> hint for the error)."""
    renamed = renamed or {}
    unknown = sorted(set(table) - settings(cls))
    if unknown:
        hints = "".join(f" ({renamed[k]})" for k in unknown if k in renamed)
        raise ConfigError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(repr(k) for k in unknown)}{hints}")


def from_table(cls: type, table: dict, where: str, renamed: dict[str, str] | None = None):
    """``cls`` from a TOML table, every key checked and every value converted to its field's type; ``where``
    names the file (and table) in errors."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    check_keys(cls, table, where, renamed)
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in table]
    if missing:
        raise ConfigError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}")
    hints = typing.get_type_hints(cls)
    values = {k: _convert(hints[k], v, where, k, renamed) for k, v in table.items()}
    try:
        return cls(**values)
    except ValueError as e:  # a check in __post_init__
        raise ConfigError(f"{where}: {e}") from None


def _convert(tp, value, where: str, key: str, renamed: dict[str, str] | None = None):
    """``value`` as type ``tp`` (a dataclass, Literal, union, tuple, dict, bool, int, float or str)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_table(tp, value, f"{where} [{key}]" if "[" not in where else f"{where[:-1]}.{key}]", renamed)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where}: {key} must be one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for arm in args:
            if arm is type(None):
                continue
            try:
                return _convert(arm, value, where, key, renamed)
            except ConfigError:
                pass
        raise ConfigError(f"{where}: {key} must be {_name(tp)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple) or (args[-1] is not Ellipsis and len(value) != len(args)):
            raise ConfigError(f"{where}: {key} must be a list ({_name(tp)}), got {value!r}")
        arms = [args[0]] * len(value) if args[-1] is Ellipsis else args
        return tuple(_convert(a, v, where, key, renamed) for a, v in zip(arms, value))
    ok = {bool: isinstance(value, bool), str: isinstance(value, str), dict: isinstance(value, dict),
          int: isinstance(value, int) and not isinstance(value, bool),
          float: isinstance(value, int | float) and not isinstance(value, bool)}[tp]
    if not ok:
        raise ConfigError(f"{where}: {key} must be {_name(tp)}, got {value!r}")
    return float(value) if tp is float else value


def _name(tp) -> str:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_name(a) for a in typing.get_args(tp) if a is not type(None))
    if typing.get_origin(tp) is Literal:
        return " or ".join(map(repr, typing.get_args(tp)))
    return tp.__name__ if isinstance(tp, type) else str(tp).replace("typing.", "")
