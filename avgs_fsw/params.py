"""Parameters as data: frozen dataclasses whose fields carry a unit and limits.

A parameter set is a frozen dataclass whose fields are declared with `param()`.
`from_mapping` builds one from a plain mapping (a parsed TOML table, say),
refusing unknown keys, wrong types and out-of-range values with a message that
names the key and what is allowed. `with_overrides` applies `key=value`
strings from a command line (nested sets use dotted keys).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from avgs_fsw.errors import ParamError

T = TypeVar("T")

_META = "avgs_param"


@dataclasses.dataclass(frozen=True, slots=True)
class ParamInfo:
    """What a parameter means: its unit, limits, allowed values and a line of text."""

    unit: str
    min: float | None = None
    max: float | None = None
    choices: tuple[Any, ...] | None = None
    doc: str = ""


def param(
    default: Any,
    *,
    unit: str = "",
    min: float | None = None,  # noqa: A002 - the natural name
    max: float | None = None,  # noqa: A002
    choices: Iterable[Any] | None = None,
    doc: str = "",
) -> Any:
    """Declare a dataclass field as a parameter with a unit and limits."""
    info = ParamInfo(unit, min, max, tuple(choices) if choices is not None else None, doc)
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple or a dataclass for a mutable default")
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata={_META: info})
    return dataclasses.field(default=default, metadata={_META: info})


def info_of(field: dataclasses.Field[Any]) -> ParamInfo | None:
    """The ParamInfo of a field, or None if it was not declared with `param()`."""
    meta = field.metadata.get(_META)
    return meta if isinstance(meta, ParamInfo) else None


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Turn a parsed value into the declared type, or raise ParamError naming the key."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ParamError as exc:
                errors.append(str(exc))
        raise ParamError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ParamError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ParamError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("false", "0", "no", "off"):
            return False
        raise ParamError(f"{key}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ParamError(f"{key}: expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise ParamError(f"{key}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, bool):
            raise ParamError(f"{key}: expected a number, got {value!r}")
        if isinstance(value, (int, float)):
            out = float(value)
        elif isinstance(value, str):
            try:
                out = float(value.strip())
            except ValueError:
                raise ParamError(f"{key}: expected a number, got {value!r}") from None
        else:
            raise ParamError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(out):
            raise ParamError(f"{key}: expected a finite number, got {value!r}")
        return out
    if tp is str:
        if not isinstance(value, str):
            raise ParamError(f"{key}: expected a string, got {value!r}")
        return value
    raise ParamError(f"{key}: cannot read a value of type {_type_name(tp)}")


def _check(value: Any, info: ParamInfo | None, key: str) -> None:
    if info is None or value is None:
        return
    unit = f" {info.unit}" if info.unit else ""
    if info.choices is not None and value not in info.choices:
        allowed = ", ".join(str(c) for c in info.choices)
        raise ParamError(f"{key}: {value!r} is not one of {allowed}")
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if info.min is not None and v < info.min:
            raise ParamError(f"{key}: {v}{unit} is below the minimum {info.min}{unit}")
        if info.max is not None and v > info.max:
            raise ParamError(f"{key}: {v}{unit} is above the maximum {info.max}{unit}")


def from_mapping(cls: type[T], data: Mapping[str, Any], *, where: str = "") -> T:
    """Build the parameter dataclass `cls` from a mapping, checking every key and value."""
    if not isinstance(data, Mapping):
        raise ParamError(f"{where or cls.__name__}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    prefix = f"{where}." if where else ""
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ParamError(f"{prefix}{unknown[0]}: unknown parameter (known: {allowed})")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        tp = hints[name]
        key = f"{prefix}{name}"
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            kwargs[name] = from_mapping(tp, value, where=key)
            continue
        coerced = _coerce(value, tp, key)
        _check(coerced, info_of(fields[name]), key)
        kwargs[name] = coerced
    try:
        obj = cls(**kwargs)
    except ParamError:
        raise
    except (TypeError, ValueError) as exc:
        raise ParamError(f"{where or cls.__name__}: {exc}") from None
    return obj


def to_mapping(obj: Any) -> dict[str, Any]:
    """The plain-data form of a parameter dataclass (nested dataclasses as tables)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out[f.name] = to_mapping(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """Turn `key=value` strings (dotted keys for nested sets) into a nested mapping of strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ParamError(f"{item!r}: expected key=value")
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ParamError(f"{key}: {part} is a value, not a table")
            node = nxt
        node[parts[-1]] = value.strip()
    return out


def merge_mappings(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `extra` laid over it, tables merged key by key (neither is changed)."""
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge_mappings(out[k], v)
        else:
            out[k] = v
    return out


def with_overrides(obj: T, overrides: Mapping[str, Any] | Iterable[str], *, where: str = "") -> T:
    """A copy of `obj` with overrides applied (a mapping, or `key=value` strings), checked."""
    if not isinstance(overrides, Mapping):
        overrides = parse_overrides(overrides)
    merged = merge_mappings(to_mapping(obj), overrides)
    return from_mapping(type(obj), merged, where=where)


def describe(cls: type[Any], prefix: str = "") -> list[tuple[str, Any, ParamInfo | None]]:
    """Rows of (dotted key, default, info) for documentation and `--help` text."""
    rows: list[tuple[str, Any, ParamInfo | None]] = []
    hints = typing.get_type_hints(cls)
    default_obj = cls()
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, f"{prefix}{f.name}."))
        else:
            rows.append((f"{prefix}{f.name}", getattr(default_obj, f.name), info_of(f)))
    return rows
