"""Frozen dataclasses to JSON-able mappings and back, exactly: what a checkpoint of the guidance state is made of.

`to_plain` turns a dataclass (nested dataclasses, enums, tuples, lists,
numbers, strings, None) into plain JSON values; `from_plain(cls, data)`
rebuilds it from the class's type hints and refuses, with a SnapshotError
naming the field, anything that does not fit. Floats survive exactly (JSON
keeps the shortest repr that reads back to the same double); non-finite
floats are written as strings ("nan", "inf", "-inf").
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")


class SnapshotError(ValueError):
    """A snapshot does not fit the class it is read into; the message names the field."""


def to_plain(value: Any) -> Any:
    """JSON-able values of a dataclass tree."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if hasattr(value, "item"):  # a numpy scalar
        return to_plain(value.item())
    raise SnapshotError(f"cannot snapshot a {type(value).__name__}")


def from_plain(cls: type[T], data: Any, where: str = "") -> T:
    """An instance of the dataclass `cls` from `to_plain`'s output."""
    out: T = _read(cls, data, where or cls.__name__)
    return out


def _read(tp: Any, data: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin is Union or origin is types.UnionType:
        args = get_args(tp)
        if data is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _read(a, data, where)
            except SnapshotError as exc:
                errors.append(str(exc))
        raise SnapshotError(errors[0] if errors else f"{where}: does not fit {tp}")
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(data, list):
            raise SnapshotError(f"{where}: expected a list, got {type(data).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_read(args[0], v, f"{where}[{i}]") for i, v in enumerate(data))
        if len(args) != len(data):
            raise SnapshotError(f"{where}: expected {len(args)} values, got {len(data)}")
        return tuple(_read(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, data, strict=True)))
    if origin is list:
        (arg,) = get_args(tp)
        if not isinstance(data, list):
            raise SnapshotError(f"{where}: expected a list, got {type(data).__name__}")
        return [_read(arg, v, f"{where}[{i}]") for i, v in enumerate(data)]
    if origin is typing.Literal:
        if data not in get_args(tp):
            raise SnapshotError(f"{where}: {data!r} is not one of {get_args(tp)}")
        return data
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(data, dict):
            raise SnapshotError(f"{where}: expected an object, got {type(data).__name__}")
        hints = get_type_hints(tp)
        kwargs = {}
        for f in dataclasses.fields(tp):
            if f.name in data:
                kwargs[f.name] = _read(hints[f.name], data[f.name], f"{where}.{f.name}")
        unknown = set(data) - {f.name for f in dataclasses.fields(tp)}
        if unknown:
            raise SnapshotError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
        try:
            return tp(**kwargs)
        except (TypeError, ValueError) as exc:
            raise SnapshotError(f"{where}: {exc}") from None
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(data)
        except ValueError:
            raise SnapshotError(f"{where}: {data!r} is not a {tp.__name__}") from None
    if tp is bool:
        if not isinstance(data, bool):
            raise SnapshotError(f"{where}: expected true or false, got {data!r}")
        return data
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise SnapshotError(f"{where}: expected an integer, got {data!r}")
        return data
    if tp is float:
        if isinstance(data, str) and data in ("nan", "inf", "-inf"):
            return float(data)
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise SnapshotError(f"{where}: expected a number, got {data!r}")
        return float(data)
    if tp is str:
        if not isinstance(data, str):
            raise SnapshotError(f"{where}: expected a string, got {data!r}")
        return data
    if tp is Any:
        return data
    raise SnapshotError(f"{where}: cannot read a {tp}")
