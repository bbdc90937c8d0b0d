"""Strict mapping of parsed YAML onto frozen dataclasses, with errors that name the key path.

``build(cls, data, file, path)`` walks the dataclass' fields and type hints: unknown keys,
missing required keys, wrong types and non-finite numbers are rejected, then the dataclass'
own validation runs; a ``ValueError("field: message")`` from it is reported at that field's key.
Domain code never sees a dict.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from ballbal.errors import ConfigError

_FIELD_MESSAGE = re.compile(r"^([A-Za-z_][A-Za-z0-9_.]*): (.*)$", re.DOTALL)


def join(path: str, key: str | int) -> str:
    """Key path ``a.b`` + ``c`` -> ``a.b.c``; list items as ``a.b[2]``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def describe(value: Any) -> str:
    """A short rendering of a bad value for an error message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def finite(value: int | float) -> bool:
    """Whether a number is finite as a float (an integer beyond 1.8e308 is not)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def convert(hint: Any, value: Any, file: str, path: str) -> Any:
    """Check ``value`` against the type ``hint`` and convert it (lists -> tuples, int -> float)."""
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return convert(option, value, file, path)
            except ConfigError as error:
                errors.append(error)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(file, path, f"{describe(value)} is not allowed here")
    if origin is Literal:
        choices = get_args(hint)
        if value not in choices:
            raise ConfigError(file, path, f"{describe(value)} is not one of {', '.join(map(str, choices))}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, path, f"expected true or false, got {describe(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, path, f"expected an integer, got {describe(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, path, f"expected a number, got {describe(value)}")
        if not finite(value):
            raise ConfigError(file, path, f"expected a finite number, got {describe(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(file, path, f"expected a string, got {describe(value)}")
        return value
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(file, path, f"expected a list, got {describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, file, join(path, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(file, path, f"expected a list of {len(args)} entries, got {len(value)}")
        return tuple(convert(a, v, file, join(path, i)) for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        key_hint, value_hint = get_args(hint)
        if not isinstance(value, dict):
            raise ConfigError(file, path, f"expected a mapping, got {describe(value)}")
        return {convert(key_hint, k, file, path): convert(value_hint, v, file, join(path, str(k)))
                for k, v in value.items()}
    if dataclasses.is_dataclass(hint):
        return build(hint, value, file, path)
    if hint is Any or hint is typing.Any:
        return value
    raise ConfigError(file, path, f"cannot be set from a file (type {hint})")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``get_type_hints`` of a dataclass, once per class (it evaluates every annotation: most of
    the time of reading an experiment, a sweep's hundreds of points read many)."""
    return get_type_hints(cls)


def build(cls: type, data: Any, file: str, path: str, exclude: tuple[str, ...] = (),
          extra: dict[str, Any] | None = None) -> Any:
    """Instantiate dataclass ``cls`` from the mapping ``data`` (``None`` means all defaults).

    ``exclude`` names fields that may not be set from the file (they come in ``extra``).
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(file, path, f"expected a mapping, got {describe(data)}")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}
    allowed = [name for name in fields if name not in exclude]
    for key in data:
        if key not in allowed:
            raise ConfigError(file, join(path, str(key)),
                              f"unknown key; allowed: {', '.join(allowed)}")
    kwargs = dict(extra or {})
    for name in allowed:
        field = fields[name]
        if name in data:
            kwargs[name] = convert(hints[name], data[name], file, join(path, name))
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(file, join(path, name), "missing (required)")
    return construct(cls, kwargs, file, path)


def construct(cls: type, kwargs: dict[str, Any], file: str, path: str) -> Any:
    """``cls(**kwargs)``; a ``ValueError("field: message")`` becomes a ConfigError at that key."""
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as error:
        message = str(error)
        match = _FIELD_MESSAGE.match(message)
        if match:
            raise ConfigError(file, join(path, match.group(1)), match.group(2)) from None
        first_word = message.split(" ", 1)[0]
        if dataclasses.is_dataclass(cls) and first_word in {f.name for f in dataclasses.fields(cls)}:
            raise ConfigError(file, join(path, first_word), message) from None
        raise ConfigError(file, path, message) from None
