"""Typed, strict configuration sections read from TOML (``tomllib``).

Each tunable number of the project lives in a frozen dataclass with a default and a comment
(see ``configs/default.toml``, which mirrors the defaults). :func:`section_from_dict` builds one
from a TOML table and rejects unknown keys and wrong types with a :class:`ConfigError` that names
the key, the section and the valid keys.
"""

from __future__ import annotations

import dataclasses
import typing

from .errors import ConfigError


def _type_ok(value, expected) -> bool:
    if expected in (float, "float"):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if expected in (int, "int"):
        return isinstance(value, int) and not isinstance(value, bool)
    if expected in (bool, "bool"):
        return isinstance(value, bool)
    if expected in (str, "str"):
        return isinstance(value, str)
    return True


def section_from_dict(cls, data: dict, section: str):
    """Build dataclass ``cls`` from ``data`` (a TOML table), strictly.

    Unknown keys and values of the wrong type raise :class:`ConfigError`; missing keys keep their
    defaults. Integers are accepted for float fields.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"[{section}] must be a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_keys(data, sorted(fields), f"[{section}]")
    hints = typing.get_type_hints(cls)
    values = {}
    for key, value in data.items():
        expected = hints.get(key, fields[key].type)
        if not _type_ok(value, expected):
            raise ConfigError(
                f"[{section}] {key} = {value!r}: expected {getattr(expected, '__name__', expected)}"
            )
        values[key] = float(value) if expected in (float, "float") else value
    instance = cls(**values)
    check = getattr(instance, "validate", None)
    if check is not None:
        check(section)
    return instance


def check_keys(table, valid, where: str, error=ConfigError, noun: str = "key") -> None:
    """Raise ``error`` naming the unknown entries of ``table`` (a dict or a set of names) and the valid ones.

    ``where`` says where the table came from (a section, a file); ``noun`` what its entries are
    ("key", "section"). The one home of the unknown-name check of configs and hand specs.
    """
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise error(f"{where}: unknown {noun}(s) {', '.join(repr(k) for k in unknown)}; "
                    f"valid {noun}s: {', '.join(valid)}")


def require(condition: bool, section: str, message: str) -> None:
    """Raise :class:`ConfigError` with ``[section] message`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"[{section}] {message}")
