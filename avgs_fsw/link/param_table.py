"""Parameters a component serves over MAVLink: short names, wire types, limits, and what may change in flight.

A `ParamTable` exposes chosen fields of a frozen parameter dataclass (the
guidance's `GuidanceParams`, the simulated vehicle's link parameters) under
MAVLink names of at most 16 characters. Each `ParamSpec` names one field (a
dotted path for nested sets, an element for a tuple), its wire type
(MAV_PARAM_TYPE REAL32, INT32, or INT8 for a flag), whether it may change in
flight, and takes its unit and limits from the field's `param()` metadata. A
string parameter with a fixed set of values travels as the INT32 index of its
value.

`ParamTable.set` checks a new value (type, finite, limits, the dataclass's
own cross-checks, the in-flight rule, read-only) and either replaces the
current object with `dataclasses.replace` or says why not in one line. The
table never changes the object it was given: users take `params` when they
are ready for it (the executive at the start of a cycle). No MAVLink library
is imported here; `to_wire`/`from_wire` are the float encoding of PARAM_VALUE
and PARAM_SET (integers bytewise, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from avgs_fsw.errors import ParamError
from avgs_fsw.link.messages import MAX_SCORES
from avgs_fsw.params import ParamInfo, info_of

T = TypeVar("T")

PARAM_NAME_CHARS = 16
"""MAVLink param_id: at most 16 characters (no terminating zero when all 16 are used)."""


class ParamType(enum.IntEnum):
    """The MAV_PARAM_TYPE values the tables use."""

    INT8 = 2
    """A flag (0 or 1): MAVSDK's get_all_params() leaves out the unsigned types."""
    INT32 = 6
    REAL32 = 9


class SetRefusal(enum.Enum):
    """Why a PARAM_SET was not applied (the PARAM_ERROR each maps to is in `avgs_fsw.link.services`)."""

    UNKNOWN = "param_unknown"
    READ_ONLY = "param_read_only"
    IN_FLIGHT = "param_in_flight"
    INVALID = "param_invalid"
    UNAUTHORISED = "param_unauthorised"


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One served parameter: its MAVLink name, the field it reads and writes, its type and in-flight rule."""

    name: str
    key: str
    """Dotted field path in the parameter dataclass (`steering.max_bias_speed_mps`)."""
    type: ParamType
    in_flight: bool
    """May change while the vehicle is in flight."""
    element: int | None = None
    """For a tuple field: which element."""
    choices: tuple[str, ...] | None = None
    """For a string field: its values, sent as the index of the value."""
    read_only: bool = False
    unit: str = ""
    min: float | None = None
    max: float | None = None
    doc: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= PARAM_NAME_CHARS or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r}: 1 to {PARAM_NAME_CHARS} ASCII characters")


@dataclass(frozen=True, slots=True)
class ParamValue:
    """A parameter as a PARAM_VALUE carries it: name, number, type, index and the table's count."""

    name: str
    value: float | int
    type: ParamType
    index: int
    count: int


@dataclass(frozen=True, slots=True)
class ParamChange:
    """An accepted PARAM_SET: the value before and after."""

    name: str
    key: str
    old: float | int
    new: float | int
    unit: str


@dataclass(frozen=True, slots=True)
class SetResult:
    """What a PARAM_SET did: the change, or the refusal and its one-line reason; `value` is the value now."""

    value: ParamValue | None
    change: ParamChange | None = None
    refusal: SetRefusal | None = None
    why: str = ""

    @property
    def accepted(self) -> bool:
        return self.refusal is None


def spec(name: str, key: str, type_: ParamType, *, in_flight: bool, element: int | None = None,
         choices: Sequence[str] | None = None, read_only: bool = False) -> ParamSpec:
    """A ParamSpec whose unit, limits and text come later from the dataclass (`ParamTable` fills them)."""
    return ParamSpec(name, key, type_, in_flight, element, tuple(choices) if choices is not None else None, read_only)


def _field_info(cls: type[Any], key: str) -> tuple[dataclasses.Field[Any], ParamInfo | None]:
    parts = key.split(".")
    owner: Any = cls
    for i, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(owner)}
        if part not in fields:
            raise ValueError(f"parameter key {key!r}: {owner.__name__} has no field {part!r}")
        f = fields[part]
        if i == len(parts) - 1:
            return f, info_of(f)
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        owner = type(default)
    raise ValueError(f"parameter key {key!r}: empty")


def _get(obj: Any, key: str) -> Any:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _replaced(obj: Any, key: str, value: Any) -> Any:
    head, _, rest = key.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: _replaced(getattr(obj, head), rest, value)})


def to_wire(value: float | int, type_: ParamType) -> float:
    """The float a PARAM_VALUE carries: REAL32 as it is, integers bytewise (their 4 bytes read as a float)."""
    if type_ is ParamType.REAL32:
        return float(value)
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


WIRE_INTEGER_TYPES = {1: (False, 8), 2: (True, 8), 3: (False, 16), 4: (True, 16), 5: (False, 32), 6: (True, 32)}
"""MAV_PARAM_TYPE of the integers a PARAM_SET may carry bytewise: (signed, bits)."""
WIRE_REAL32 = 9


def from_wire(raw: float, wire_type: int) -> float | int | None:
    """The number a PARAM_SET's float stands for, read as the sender's MAV_PARAM_TYPE says; None if it cannot be read.

    REAL32 is the float itself. Integers are read bytewise (the float's 4
    bytes are the integer's, as PX4, MAVSDK and MAVProxy send them). A sender
    that cast the integer to a float (ArduPilot's convention) is understood
    too when the bytewise reading is not a small integer: within the ranges
    served here the two readings of one float are never both plausible.
    Other types (64-bit) are not served: None.
    """
    if wire_type == WIRE_REAL32:
        return float(raw) if math.isfinite(raw) else None
    kind = WIRE_INTEGER_TYPES.get(int(wire_type))
    if kind is None:
        return None
    signed, bits = kind
    try:
        word = struct.unpack("<I", struct.pack("<f", raw))[0]
    except (OverflowError, struct.error):
        return None
    small = word <= 1 << 24 or word >= (1 << 32) - (1 << 24)
    if not small and math.isfinite(raw) and float(raw).is_integer() and abs(raw) <= 1 << 24:
        return int(raw)
    word &= (1 << bits) - 1
    if signed and word >= 1 << (bits - 1):
        word -= 1 << bits
    return int(word)


def _fmt(value: float | int, unit: str) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return f"{text} {unit}" if unit not in ("", "1") else text


class ParamTable(Generic[T]):
    """The served parameters of one component over a frozen parameter object."""

    def __init__(self, params: T, specs: Iterable[ParamSpec],
                 check: Callable[[T], str | None] | None = None) -> None:
        """`check` is a rule across parameters the dataclass does not know (a limit of the wire, say)."""
        cls = type(params)
        self._check_all = check
        filled: list[ParamSpec] = []
        seen: set[str] = set()
        for s in specs:
            if s.name in seen:
                raise ValueError(f"parameter name {s.name!r} twice")
            seen.add(s.name)
            _, info = _field_info(cls, s.key)
            if info is not None:
                s = dataclasses.replace(s, unit=s.unit or info.unit, doc=s.doc or info.doc,
                                        min=s.min if s.min is not None else info.min,
                                        max=s.max if s.max is not None else info.max)
            if s.choices is not None:
                s = dataclasses.replace(s, min=0.0, max=float(len(s.choices) - 1))
            if s.type is ParamType.INT8:
                s = dataclasses.replace(s, min=0.0, max=1.0)
            filled.append(s)
        self.specs: tuple[ParamSpec, ...] = tuple(filled)
        self._by_name = {s.name: i for i, s in enumerate(self.specs)}
        self._params = params
        self._changes: list[ParamChange] = []
        for s in self.specs:
            self._value(s)  # every key must read

    @property
    def params(self) -> T:
        """The parameter object with every accepted set applied."""
        return self._params

    @property
    def count(self) -> int:
        return len(self.specs)

    def replace_params(self, params: T) -> None:
        """Serve another object of the same type (one that changed elsewhere)."""
        self._params = params

    def index_of(self, name: str) -> int | None:
        return self._by_name.get(name)

    def _value(self, s: ParamSpec) -> float | int:
        v = _get(self._params, s.key)
        if s.element is not None:
            v = v[s.element]
        if s.choices is not None:
            return s.choices.index(v) if v in s.choices else -1
        if s.type is ParamType.INT8:
            return 1 if v else 0
        if s.type is ParamType.INT32:
            return int(v)
        return float(v)

    def get(self, *, name: str | None = None, index: int | None = None) -> ParamValue | None:
        """A parameter by index (when given and not negative), else by name; None if there is none."""
        if index is not None and index >= 0:
            if index >= len(self.specs):
                return None
            i = index
        else:
            found = self._by_name.get(name or "")
            if found is None:
                return None
            i = found
        s = self.specs[i]
        return ParamValue(s.name, self._value(s), s.type, i, len(self.specs))

    def values(self) -> list[ParamValue]:
        """Every parameter in index order."""
        n = len(self.specs)
        return [ParamValue(s.name, self._value(s), s.type, i, n) for i, s in enumerate(self.specs)]

    def set(self, name: str, value: float | int | None, *, in_flight: bool) -> SetResult:
        """Apply a new value if it passes every check; the refusal and why otherwise."""
        i = self._by_name.get(name)
        if i is None:
            return SetResult(None, refusal=SetRefusal.UNKNOWN, why=f"{name}: no such parameter")
        s = self.specs[i]
        now = self.get(index=i)
        if s.read_only:
            return SetResult(now, refusal=SetRefusal.READ_ONLY, why=f"{name} is read-only over MAVLink")
        if in_flight and not s.in_flight:
            return SetResult(now, refusal=SetRefusal.IN_FLIGHT, why=f"{name} cannot change in flight")
        why = self._check(s, value)
        if why is not None:
            return SetResult(now, refusal=SetRefusal.INVALID, why=why)
        assert value is not None
        field_value: Any
        if s.choices is not None:
            field_value = s.choices[int(value)]
        elif s.type is ParamType.INT8:
            field_value = bool(value)
        elif s.type is ParamType.INT32:
            field_value = int(value)
        else:
            field_value = float(value)
        if s.element is not None:
            old_tuple = tuple(_get(self._params, s.key))
            field_value = old_tuple[:s.element] + (field_value,) + old_tuple[s.element + 1:]
        old = self._value(s)
        try:
            new_params = _replaced(self._params, s.key, field_value)
        except ParamError as exc:
            return SetResult(now, refusal=SetRefusal.INVALID, why=f"{name}: {exc}")
        except (TypeError, ValueError) as exc:
            return SetResult(now, refusal=SetRefusal.INVALID, why=f"{name}: {exc}")
        if self._check_all is not None and (why := self._check_all(new_params)) is not None:
            return SetResult(now, refusal=SetRefusal.INVALID, why=f"{name}: {why}")
        self._params = new_params
        new = self._value(s)
        change = ParamChange(s.name, s.key, old, new, s.unit)
        if new != old:
            self._changes.append(change)
        return SetResult(self.get(index=i), change=change)

    def _check(self, s: ParamSpec, value: float | int | None) -> str | None:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return f"{s.name}: {value} is not a number"
        if s.type is not ParamType.REAL32 and not float(value).is_integer():
            return f"{s.name}: {value} is not an integer"
        if s.type is ParamType.INT8 and value not in (0, 1):
            return f"{s.name}: {value} is neither 0 nor 1"
        if s.choices is not None and not 0 <= int(value) < len(s.choices):
            allowed = ", ".join(f"{k} {c}" for k, c in enumerate(s.choices))
            return f"{s.name}: {value} is not one of {allowed}"
        if s.min is not None and value < s.min:
            return f"{s.name}: {_fmt(value, s.unit)} is below the minimum {_fmt(s.min, s.unit)}"
        if s.max is not None and value > s.max:
            return f"{s.name}: {_fmt(value, s.unit)} is above the maximum {_fmt(s.max, s.unit)}"
        return None

    def take_changes(self) -> list[ParamChange]:
        """The changes accepted since the last call (oldest first)."""
        out, self._changes = self._changes, []
        return out


# ---------------------------------------------------------------------------
# the guidance's table

R, N, B = ParamType.REAL32, ParamType.INT32, ParamType.INT8

GUIDANCE_PARAM_SPECS: tuple[ParamSpec, ...] = (
    spec("AVGS_ACT_ALT", "activation_alt_m", R, in_flight=True),
    spec("AVGS_LOCK_ALT", "lock_alt_m", R, in_flight=True),
    spec("AVGS_HOLD_ALT", "hold_alt_m", R, in_flight=True),
    spec("AVGS_LOW_ALT", "low_alt_m", R, in_flight=True),
    spec("AVGS_SPOT_ALT", "spot_alt_m", R, in_flight=True),
    spec("AVGS_STEER", "steer", B, in_flight=True),
    spec("AVGS_FB_ZERO", "fallback_zero_bias", B, in_flight=True),
    spec("AVGS_HYST", "hysteresis_margin", R, in_flight=True),
    spec("AVGS_DIV_WEIGHT", "divert_weight", R, in_flight=True),
    spec("AVGS_DIV_BUDGET", "divert_budget_kg", R, in_flight=True),
    spec("AVGS_STEP_MAX", "site_step_max", R, in_flight=True),
    spec("AVGS_REACH", "reachability", B, in_flight=True),
    spec("AVGS_REACH_TOL", "reach_tolerance", R, in_flight=True),
    spec("AVGS_MAX_BIAS", "steering.max_bias_speed_mps", R, in_flight=True),
    spec("AVGS_MAX_BACC", "steering.max_bias_accel_mps2", R, in_flight=True),
    spec("AVGS_MIN_TGO", "steering.min_time_to_go_s", R, in_flight=True),
    spec("AVGS_STATE_TO", "state_timeout_s", R, in_flight=True),
    spec("AVGS_SCAN_TO", "scan_timeout_s", R, in_flight=True),
    spec("AVGS_SCAN_AGE", "scan_max_age_s", R, in_flight=True),
    spec("AVGS_SFV", "sfv_full_deg", R, in_flight=False),
    spec("AVGS_TFV", "tfv_full_deg", R, in_flight=False),
    spec("AVGS_GRID_ROWS", "grid", N, in_flight=False, element=0),
    spec("AVGS_GRID_COLS", "grid", N, in_flight=False, element=1),
    spec("AVGS_LINES", "samples", N, in_flight=False, element=0),
    spec("AVGS_ELEMENTS", "samples", N, in_flight=False, element=1),
    spec("AVGS_FOM", "fom", N, in_flight=False, choices=("digital", "lab", "gradient")),
    spec("AVGS_RULE", "rule", N, in_flight=False, choices=("min", "row-column")),
    spec("AVGS_NORM_FOM", "normalized_fom", B, in_flight=False),
    spec("AVGS_PT_GIMBAL", "point_gimbal", B, in_flight=False),
    spec("AVGS_CV_ALT", "contour.const_velocity_alt_m", R, in_flight=False),
    spec("AVGS_CV_SPEED", "contour.const_speed_mps", R, in_flight=False),
    spec("AVGS_TOP_SPEED", "contour.top_speed_mps", R, in_flight=False),
    spec("AVGS_DECEL", "contour.decel_mps2", R, in_flight=False),
)
"""The guidance parameters the AVGS component serves (docs/gcs.md has the table with units and limits).

Those that may change in flight tune decisions already being taken
(altitudes, margins, steering limits, timeouts); those that may not define
the scan or the prediction the flight is built on (field of view, grid,
samples, figure of merit, contour)."""


def _scores_fit(params: Any) -> str | None:
    rows, cols = params.grid
    if rows * cols > MAX_SCORES:
        return f"a {rows} x {cols} grid has {rows * cols} scores; one DEBUG_FLOAT_ARRAY carries at most {MAX_SCORES}"
    return None


def guidance_param_table(params: Any) -> ParamTable[Any]:
    """The AVGS component's parameter table over a `GuidanceParams` (a grid's scores must fit one message)."""
    return ParamTable(params, GUIDANCE_PARAM_SPECS, check=_scores_fit)
