"""Vehicle states from plain Python values, validated before anything is sent.

A vehicle is either a ``dict``::

    {"id": 0, "state": [s, d, vs, vd, as_, ad],          # required
     "style": "cooperative",                             # default
     "aggressiveness": 0.5, "reaction_time": 0.5,        # defaults, each in [0, 1]
     "social_awareness": 0.5,
     "desired_speed": 0.0,                               # m/s, 0: unknown (the host: its
                                                         # style's; the others: estimated, C23)
     "length": 0.0, "width": 0.0}                        # body, m, 0: unknown (the planner's
                                                         # car, 4.8 x 1.8 by default; C24)

or a sequence (tuple, list, :class:`Vehicle`) in the order of the wire fields::

    (id, style, aggressiveness, reaction_time, social_awareness, desired_speed, state)
    (id, style, aggressiveness, reaction_time, social_awareness, desired_speed, state,
     length, width)

``state`` is the Frenet state ``[s, d, s', d', s'', d'']`` (eq. 1) in m, m/s, m/s^2;
``style`` a name of ``STYLES`` (or its code). Everything the planner would reject for any
configuration is refused here with :class:`InvalidValueError` or :class:`InvalidTypeError`
naming the item: wrong lengths, non-finite numbers, style parameters outside [0, 1], a
negative desired speed, a length or width other than 0 outside ``BODY_LENGTH_M`` or
``BODY_WIDTH_M``, unknown style names, ids that are not ``u32``, duplicate ids, a
missing host, more than ``MAX_VEHICLES`` vehicles. What depends on the planner's
configuration (off road, below the minimum speed, above ``v_max``) is judged by the host,
which answers with an ``invalid_input`` fallback and counts the reason in its diagnostics.
"""

import ctypes
import math
import numbers
import struct
from collections import abc
from typing import Any, Iterable, NamedTuple, Sequence

from . import wire
from .errors import InvalidTypeError, InvalidValueError

U32_MAX = 2**32 - 1
# Largest finite f32: a larger finite Python float would become inf on the wire.
F32_MAX = 3.4028234663852886e38

_DICT_KEYS = (
    "id",
    "state",
    "style",
    "aggressiveness",
    "reaction_time",
    "social_awareness",
    "desired_speed",
    "length",
    "width",
)
_DEFAULTS = {
    "style": "cooperative",
    "aggressiveness": 0.5,
    "reaction_time": 0.5,
    "social_awareness": 0.5,
    "desired_speed": 0.0,
    "length": 0.0,
    "width": 0.0,
}
STATE_NAMES = ("s", "d", "vs", "vd", "as", "ad")


class Vehicle(NamedTuple):
    """One vehicle, in the order of the wire fields (a tuple in that order works too)."""

    id: int
    style: Any
    aggressiveness: float
    reaction_time: float
    social_awareness: float
    desired_speed: float
    state: Sequence[float]
    length: float = 0.0
    width: float = 0.0


def _integer(x: Any, where: str, lo: int, hi: int, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise InvalidTypeError(where, f"{what} must be an int, not {type(x).__name__} {x!r}")
    x = int(x)
    if not lo <= x <= hi:
        raise InvalidValueError(where, f"{what} {x} is outside {lo}..={hi}")
    return x


def _fine(x: Any) -> bool:
    """The common case, checked first: a finite float that fits f32 (``x - x`` is 0 only
    if finite), without the ABC checks and the error texts, which cost most of a
    64-vehicle sample's validation."""
    return type(x) is float and x - x == 0.0 and -F32_MAX <= x <= F32_MAX


def _real(x: Any, where: str) -> float:
    if _fine(x):
        return x
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise InvalidTypeError(where, f"must be a number, not {type(x).__name__} {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise InvalidValueError(where, f"{x} is not finite")
    if abs(x) > F32_MAX:
        raise InvalidValueError(where, f"{x} does not fit a 32-bit float")
    return x


def _style(x: Any, where: str) -> int:
    if isinstance(x, str):
        try:
            return wire.STYLES.index(x)
        except ValueError:
            raise InvalidValueError(
                where, f"unknown style {x!r}; use one of {', '.join(wire.STYLES)}"
            ) from None
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise InvalidTypeError(
            where, f"style must be a name ({', '.join(wire.STYLES)}), not {type(x).__name__} {x!r}"
        )
    if not 0 <= int(x) < len(wire.STYLES):
        raise InvalidValueError(
            where, f"unknown style code {int(x)}; codes are 0..{len(wire.STYLES) - 1} ({', '.join(wire.STYLES)})"
        )
    return int(x)


def _unit(x: Any, where: str) -> float:
    v = _real(x, where)
    if not 0.0 <= v <= 1.0:
        raise InvalidValueError(where, f"{v} is outside [0, 1]")
    return v


def _vehicle_fields(v: Any, where: str) -> dict:
    if isinstance(v, dict):
        unknown = [k for k in v if k not in _DICT_KEYS]
        if unknown:
            raise InvalidValueError(
                where, f"unknown key(s) {', '.join(map(repr, unknown))}; keys are {', '.join(_DICT_KEYS)}"
            )
        for k in ("id", "state"):
            if k not in v:
                raise InvalidValueError(where, f"missing key {k!r}")
        return {**_DEFAULTS, **v}
    if isinstance(v, (str, bytes)) or not isinstance(v, abc.Sequence):
        raise InvalidTypeError(
            where,
            f"a vehicle must be a dict or a sequence of {len(Vehicle._fields) - 2} or {len(Vehicle._fields)} values, not {type(v).__name__}",
        )
    n = len(Vehicle._fields)
    if len(v) not in (n - 2, n):
        raise InvalidValueError(
            where,
            f"a vehicle sequence needs {n - 2} values ({', '.join(Vehicle._fields[:-2])}) "
            f"or {n} (with length, width), got {len(v)}",
        )
    return {**_DEFAULTS, **dict(zip(Vehicle._fields, v))}


def fill_vehicle(out: wire.WireVehicle, v: Any, where: str) -> int:
    """Validates one vehicle and writes it into ``out``; returns its id."""
    f = _vehicle_fields(v, where)
    vid = _integer(f["id"], f"{where}.id", 0, U32_MAX, "id")
    where = f"{where} (id {vid})"
    state = f["state"]
    if not isinstance(state, abc.Sequence) and hasattr(state, "tolist"):
        state = state.tolist()  # a NumPy array works too (NumPy is not needed)
    if isinstance(state, (str, bytes)) or not isinstance(state, abc.Sequence):
        raise InvalidTypeError(
            f"{where}.state",
            f"must be a sequence of 6 numbers [s, d, vs, vd, as, ad], not {type(state).__name__}",
        )
    if len(state) != 6:
        raise InvalidValueError(
            f"{where}.state", f"needs 6 numbers [s, d, vs, vd, as, ad], got {len(state)}"
        )
    values = [x if _fine(x) else _real(x, f"{where}.state[{i}] ({STATE_NAMES[i]})") for i, x in enumerate(state)]
    style = _style(f["style"], f"{where}.style")

    def unit(k: str) -> float:
        x = f[k]
        return x if _fine(x) and 0.0 <= x <= 1.0 else _unit(x, f"{where}.{k}")

    aggressiveness = unit("aggressiveness")
    reaction_time = unit("reaction_time")
    social_awareness = unit("social_awareness")
    desired_speed = f["desired_speed"]
    if not _fine(desired_speed):
        desired_speed = _real(desired_speed, f"{where}.desired_speed")
    if desired_speed < 0.0:
        raise InvalidValueError(
            f"{where}.desired_speed", f"{desired_speed} m/s is negative (0 selects the style's default)"
        )
    body = []
    for k, (lo, hi) in (("length", wire.BODY_LENGTH_M), ("width", wire.BODY_WIDTH_M)):
        x = f[k]
        if not _fine(x):
            x = _real(x, f"{where}.{k}")
        if x != 0.0 and not lo <= x <= hi:
            raise InvalidValueError(
                f"{where}.{k}", f"{x} m is outside [{lo}, {hi}] (0: not known, the planner's car)"
            )
        body.append(x)
    out.id = vid
    out.style = style
    out.aggressiveness = aggressiveness
    out.reaction_time = reaction_time
    out.social_awareness = social_awareness
    out.desired_speed = desired_speed
    out.state[:] = values
    out.length, out.width = body
    return vid


#: One ``WireVehicle`` as ``struct`` packs it (the ctypes layout: little-endian, no padding).
_PACK = struct.Struct("<II12f")
_VEHICLES_AT = wire.VehicleStates.vehicles.offset
if _PACK.size != ctypes.sizeof(wire.WireVehicle):  # the wire mirror changed: follow it here
    raise ImportError(f"_PACK is {_PACK.size} bytes, WireVehicle {ctypes.sizeof(wire.WireVehicle)}")
_KEY_SET = frozenset(_DICT_KEYS)
_STYLE_CODES = {name: i for i, name in enumerate(wire.STYLES)}
_LENGTH_LO, _LENGTH_HI = wire.BODY_LENGTH_M
_WIDTH_LO, _WIDTH_HI = wire.BODY_WIDTH_M
_AGG, _REACT, _SOCIAL = (_DEFAULTS[k] for k in ("aggressiveness", "reaction_time", "social_awareness"))
_DESIRED, _LENGTH, _WIDTH = (_DEFAULTS[k] for k in ("desired_speed", "length", "width"))


def _packed(v: Any):
    """The wire values of a vehicle given the common way (a dict of known keys, an int
    id, a list or tuple of six floats, floats everywhere else, every value in its range),
    in ``_PACK``'s order; ``None`` for anything else, which :func:`fill_vehicle` then
    judges (and converts, or refuses with the error naming the item). Both write the
    same bytes (``struct``'s f32 and ctypes' are the same C conversion; the layout test
    checks it)."""
    if type(v) is not dict or not _KEY_SET.issuperset(v):
        return None
    vid = v.get("id")
    state = v.get("state")
    if type(vid) is not int or not 0 <= vid <= U32_MAX:
        return None
    if type(state) is not list and type(state) is not tuple or len(state) != 6:
        return None
    code = _STYLE_CODES.get(v.get("style", "cooperative"))
    if code is None:
        return None
    g = v.get
    vals = (g("aggressiveness", _AGG), g("reaction_time", _REACT), g("social_awareness", _SOCIAL),
            g("desired_speed", _DESIRED), *state, g("length", _LENGTH), g("width", _WIDTH))
    for x in vals:
        if type(x) is not float or x - x != 0.0 or not -F32_MAX <= x <= F32_MAX:
            return None
    agg, react, social, desired = vals[:4]
    length, width = vals[10], vals[11]
    if not (0.0 <= agg <= 1.0 and 0.0 <= react <= 1.0 and 0.0 <= social <= 1.0 and desired >= 0.0):
        return None
    if length != 0.0 and not _LENGTH_LO <= length <= _LENGTH_HI:
        return None
    if width != 0.0 and not _WIDTH_LO <= width <= _WIDTH_HI:
        return None
    return (vid, code, *vals)


def build_states(vehicles: Iterable[Any], host_id: Any) -> wire.VehicleStates:
    """A zeroed :class:`wire.VehicleStates` with ``host_id``, ``count`` and the vehicles
    filled in, everything validated (the header is left to the sender)."""
    if isinstance(vehicles, (str, bytes, dict)) or not isinstance(vehicles, abc.Iterable):
        raise InvalidTypeError(
            "vehicles", f"must be a list of vehicles (dicts or tuples), not {type(vehicles).__name__}"
        )
    vehicles = list(vehicles)
    if len(vehicles) > wire.MAX_VEHICLES:
        raise InvalidValueError(
            "vehicles", f"{len(vehicles)} vehicles, the capacity is {wire.MAX_VEHICLES}"
        )
    hid = _integer(host_id, "host_id", 0, U32_MAX, "host id")
    out = wire.VehicleStates()
    seen = {}
    pack = _PACK.pack_into
    size = _PACK.size
    for i, v in enumerate(vehicles):
        fast = _packed(v)
        if fast is not None:
            pack(out, _VEHICLES_AT + i * size, *fast)
            vid = fast[0]
        else:
            vid = fill_vehicle(out.vehicles[i], v, f"vehicles[{i}]")
        if vid in seen:
            raise InvalidValueError(
                f"vehicles[{i}]", f"id {vid} is used by vehicles[{seen[vid]}] too; ids must be unique"
            )
        seen[vid] = i
    if hid not in seen:
        raise InvalidValueError("host_id", f"no vehicle has the host id {hid}")
    out.host_id = hid
    out.count = len(vehicles)
    return out
