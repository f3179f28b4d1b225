"""A small DCCL-like bit-packing schema engine.

Every field declares its bounds and precision, so its width in bits follows from the schema alone, as in
DCCL (the Dynamic Compact Control Language that Goby uses for acoustic messages):

* :class:`Int`: an integer in ``[lo, hi]`` (unsigned or signed), sent as ``value - lo`` in
  ``ceil(log2(hi - lo + 1))`` bits;
* :class:`Fixed`: a fixed-point number in ``[lo, hi]`` at ``resolution``, rounded to the nearest step;
* :class:`LogFixed`: a positive number in ``[lo, hi]`` quantised uniformly in ``log`` (constant relative
  precision; for standard deviations);
* :class:`Angle`: an angle in ``bits`` bits over a full turn, wrapped (never out of range);
* :class:`Bool`, :class:`Enum` (one of a fixed list of labels);
* :class:`Repeated`: a bounded list (a count field sized from ``max_count - min_count``, none when they
  are equal), :class:`Optional`: a presence bit then the value, :class:`Struct`: named fields in order.

A :class:`Schema` wraps a root :class:`Struct`: :meth:`Schema.encode` packs a mapping MSB first into bytes
(zero-padded to a whole byte) and :meth:`Schema.decode` unpacks and validates every field (range, enum
index, count). Structs are mappings on both sides (``dict`` out).

Errors: a value the schema cannot carry (out of bounds, NaN, wrong type, missing) raises
:class:`EncodeError` naming the field path (``teammates[1].since_contact.dx_m``) in one line. Anything
wrong with bytes being decoded raises :class:`DecodeError` (a :class:`~fleet.errors.RejectedInput`, so it
is counted at the boundary) with a short ``reason`` (``truncated``, ``out_of_range``, ``bad_enum``,
``bad_count``, ``trailing``, ``padding``), never ``IndexError``/``ValueError``.

Values are packed into one Python ``int`` (arbitrary precision): fast enough for packets of a few hundred
bytes and no dependency.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from numbers import Integral, Real
from typing import Any

from fleet.errors import FleetError, RejectedInput

__all__ = [
    "Angle",
    "Bool",
    "DecodeError",
    "EncodeError",
    "Enum",
    "Field",
    "Fixed",
    "Int",
    "LogFixed",
    "Optional",
    "Repeated",
    "Schema",
    "Struct",
    "width_for",
]


class EncodeError(FleetError):
    """A value cannot be encoded by its schema: out of declared bounds, NaN, wrong type or missing.

    Attributes:
        path: Dotted path of the field (``a.b[2].c``), empty at the root.
        detail: What is wrong, in words.
    """

    def __init__(self, detail: str, path: str = "") -> None:
        super().__init__(f"{path}: {detail}" if path else detail)
        self.path = path
        self.detail = detail

    def under(self, prefix: str) -> EncodeError:
        """The same error with ``prefix`` prepended to its path."""
        path = (
            prefix
            if not self.path
            else (f"{prefix}{self.path}" if self.path[0] == "[" else f"{prefix}.{self.path}")
        )
        return EncodeError(self.detail, path)


class DecodeError(RejectedInput):
    """Bytes that do not decode to a valid message.

    Attributes:
        reason: Short slug for counting (``truncated``, ``out_of_range``, ``bad_enum``, ``bad_count``,
            ``trailing``, ``padding``; packet codecs add their own, such as ``crc`` and ``version``).
    """

    def __init__(self, message: str, reason: str = "invalid") -> None:
        super().__init__(message)
        self.reason = reason


def width_for(n_values: int) -> int:
    """Bits needed for ``n_values`` distinct values (0 for a single value)."""
    return (n_values - 1).bit_length() if n_values > 1 else 0


class _Writer:
    __slots__ = ("acc", "n")

    def __init__(self) -> None:
        self.acc = 0
        self.n = 0

    def put(self, value: int, nbits: int) -> None:
        self.acc = (self.acc << nbits) | value
        self.n += nbits


class _Reader:
    __slots__ = ("data", "pos", "total")

    def __init__(self, data: bytes) -> None:
        self.data = int.from_bytes(data, "big")
        self.total = 8 * len(data)
        self.pos = 0

    def take(self, nbits: int) -> int:
        end = self.pos + nbits
        if end > self.total:
            raise DecodeError(f"truncated: needs more than {self.total // 8} bytes", "truncated")
        self.pos = end
        return (self.data >> (self.total - end)) & ((1 << nbits) - 1)


def _finite_real(value: Any) -> float:
    if type(value) is float:  # fast path: the ABC check below costs more than the rest of a field
        if value != value:
            raise EncodeError("is NaN")
        return value
    if isinstance(value, bool) or not isinstance(value, Real):
        raise EncodeError(f"expected a number, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond float range
        raise EncodeError(f"{value!r} is outside the float range") from None
    if math.isnan(v):
        raise EncodeError("is NaN")
    return v


class Field:
    """Base of all field types. ``name`` is the key in the enclosing :class:`Struct`."""

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name

    def max_bits(self) -> int:
        """Largest encoded size of this field, in bits."""
        raise NotImplementedError

    def min_bits(self) -> int:
        """Smallest encoded size of this field, in bits."""
        return self.max_bits()

    def bits(self, value: Any) -> int:
        """Encoded size of ``value``, in bits (the value is not validated)."""
        return self.max_bits()

    def pack(self, w: _Writer, value: Any) -> None:
        raise NotImplementedError

    def unpack(self, r: _Reader) -> Any:
        raise NotImplementedError


class Int(Field):
    """An integer in ``[lo, hi]`` (either may be negative), sent as ``value - lo``."""

    __slots__ = ("hi", "lo", "width")

    def __init__(self, name: str, lo: int, hi: int) -> None:
        super().__init__(name)
        if hi < lo:
            raise ValueError(f"Int {name}: hi {hi} < lo {lo}")
        self.lo, self.hi = int(lo), int(hi)
        self.width = width_for(self.hi - self.lo + 1)

    def max_bits(self) -> int:
        return self.width

    def pack(self, w: _Writer, value: Any) -> None:
        if type(value) is not int and (isinstance(value, bool) or not isinstance(value, Integral)):
            raise EncodeError(f"expected an integer, got {type(value).__name__} {value!r}")
        v = int(value)
        if not self.lo <= v <= self.hi:
            raise EncodeError(f"{v} is outside [{self.lo}, {self.hi}]")
        w.put(v - self.lo, self.width)

    def unpack(self, r: _Reader) -> int:
        v = r.take(self.width) + self.lo
        if v > self.hi:
            raise DecodeError(f"{self.name}: {v} is outside [{self.lo}, {self.hi}]", "out_of_range")
        return v


class Fixed(Field):
    """A fixed-point number in ``[lo, hi]``, rounded to the nearest multiple of ``resolution`` above ``lo``.

    ``hi - lo`` must be a whole number of steps, so that every value in ``[lo, hi]`` has a nearest level.

    The decoded value is within ``resolution / 2`` of the encoded one. Values outside ``[lo, hi]``, NaN
    and infinities are an :class:`EncodeError`.
    """

    __slots__ = ("_lo_steps", "_scale", "hi", "levels", "lo", "resolution", "width")

    def __init__(self, name: str, lo: float, hi: float, resolution: float) -> None:
        super().__init__(name)
        if not (resolution > 0 and hi > lo):
            raise ValueError(f"Fixed {name}: need resolution > 0 and hi > lo")
        self.lo, self.hi, self.resolution = float(lo), float(hi), float(resolution)
        steps = (self.hi - self.lo) / self.resolution
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"Fixed {name}: hi - lo must be a whole number of resolution steps")
        self.levels = round(steps) + 1
        # Decode as (k + lo_steps) / scale when 1/resolution and lo/resolution are whole numbers, so that
        # 0.1 m steps decode to 432.2 rather than 432.20000000000005.
        inv = 1.0 / self.resolution
        lo_steps = self.lo * inv
        exact = abs(inv - round(inv)) < 1e-9 * inv and abs(lo_steps - round(lo_steps)) < 1e-6
        self._scale = float(round(inv)) if exact else 0.0
        self._lo_steps = float(round(lo_steps)) if exact else 0.0
        self.width = width_for(self.levels)

    def max_bits(self) -> int:
        return self.width

    def pack(self, w: _Writer, value: Any) -> None:
        v = _finite_real(value)
        x = (v - self.lo) / self.resolution
        # Bounds checked on the level, with float slack of 1e-6 step (a bound itself always encodes).
        if not -1e-6 <= x <= self.levels - 1 + 1e-6:
            raise EncodeError(f"{v!r} is outside [{self.lo:g}, {self.hi:g}]")
        w.put(min(max(round(x), 0), self.levels - 1), self.width)

    def unpack(self, r: _Reader) -> float:
        k = r.take(self.width)
        if k >= self.levels:
            raise DecodeError(f"{self.name}: level {k} is outside [0, {self.levels - 1}]", "out_of_range")
        if self._scale:
            return (k + self._lo_steps) / self._scale
        return self.lo + k * self.resolution


class LogFixed(Field):
    """A positive number in ``[lo, hi]`` quantised uniformly in ``log`` over ``2**bits`` levels.

    The relative error is at most ``exp(step / 2) - 1`` with ``step = log(hi / lo) / (2**bits - 1)``.
    """

    __slots__ = ("hi", "lo", "log_lo", "max_rel_error", "step", "width")

    def __init__(self, name: str, lo: float, hi: float, bits: int) -> None:
        super().__init__(name)
        if not (0 < lo < hi and bits >= 1):
            raise ValueError(f"LogFixed {name}: need 0 < lo < hi and bits >= 1")
        self.lo, self.hi, self.width = float(lo), float(hi), int(bits)
        self.log_lo = math.log(self.lo)
        self.step = (math.log(self.hi) - self.log_lo) / ((1 << self.width) - 1)
        self.max_rel_error = math.expm1(self.step / 2)

    def max_bits(self) -> int:
        return self.width

    def pack(self, w: _Writer, value: Any) -> None:
        v = _finite_real(value)
        if not self.lo * (1.0 - 1e-12) <= v <= self.hi * (1.0 + 1e-12):
            raise EncodeError(f"{v!r} is outside [{self.lo:g}, {self.hi:g}]")
        k = round((math.log(v) - self.log_lo) / self.step)
        w.put(min(max(k, 0), (1 << self.width) - 1), self.width)

    def unpack(self, r: _Reader) -> float:
        return math.exp(self.log_lo + r.take(self.width) * self.step)


class Angle(Field):
    """An angle in rad over a full turn in ``bits`` bits; any finite value is wrapped, decoded in [-pi, pi)."""

    __slots__ = ("modulus", "step", "width")

    def __init__(self, name: str, bits: int) -> None:
        super().__init__(name)
        self.width = int(bits)
        self.modulus = 1 << self.width
        self.step = 2.0 * math.pi / self.modulus

    def max_bits(self) -> int:
        return self.width

    def pack(self, w: _Writer, value: Any) -> None:
        v = _finite_real(value)
        if math.isinf(v):
            raise EncodeError("is infinite")
        w.put(round(v / self.step) % self.modulus, self.width)

    def unpack(self, r: _Reader) -> float:
        k = r.take(self.width)
        if k >= self.modulus >> 1:
            k -= self.modulus
        return k * self.step


class Bool(Field):
    """One bit."""

    __slots__ = ()

    def max_bits(self) -> int:
        return 1

    def pack(self, w: _Writer, value: Any) -> None:
        if value is True or value is False:
            w.put(int(value), 1)
        elif type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):  # numpy.bool_
            w.put(int(bool(value)), 1)
        else:
            raise EncodeError(f"expected a bool, got {type(value).__name__} {value!r}")

    def unpack(self, r: _Reader) -> bool:
        return r.take(1) == 1


class Enum(Field):
    """One of a fixed sequence of labels (strings, enum members, any hashable), sent as its index."""

    __slots__ = ("index", "labels", "width")

    def __init__(self, name: str, labels: Sequence[Hashable]) -> None:
        super().__init__(name)
        self.labels = tuple(labels)
        if not self.labels or len(set(self.labels)) != len(self.labels):
            raise ValueError(f"Enum {name}: labels must be non-empty and distinct")
        self.index = {v: i for i, v in enumerate(self.labels)}
        self.width = width_for(len(self.labels))

    def max_bits(self) -> int:
        return self.width

    def pack(self, w: _Writer, value: Any) -> None:
        try:
            k = self.index[value]
        except (KeyError, TypeError):
            raise EncodeError(f"{value!r} is not one of {list(self.labels)!r}") from None
        w.put(k, self.width)

    def unpack(self, r: _Reader) -> Any:
        k = r.take(self.width)
        if k >= len(self.labels):
            raise DecodeError(f"{self.name}: enum index {k} >= {len(self.labels)}", "bad_enum")
        return self.labels[k]


class Optional(Field):
    """A presence bit, then ``field`` when the value is not None. Takes the name of ``field``."""

    __slots__ = ("field",)

    def __init__(self, field: Field) -> None:
        super().__init__(field.name)
        self.field = field

    def max_bits(self) -> int:
        return 1 + self.field.max_bits()

    def min_bits(self) -> int:
        return 1

    def bits(self, value: Any) -> int:
        return 1 if value is None else 1 + self.field.bits(value)

    def pack(self, w: _Writer, value: Any) -> None:
        if value is None:
            w.put(0, 1)
        else:
            w.put(1, 1)
            self.field.pack(w, value)

    def unpack(self, r: _Reader) -> Any:
        return self.field.unpack(r) if r.take(1) else None


class Repeated(Field):
    """A list of ``min_count`` to ``max_count`` items of ``item``; takes the name of ``item``.

    The count is sent in ``width_for(max_count - min_count + 1)`` bits (none when the two are equal).
    """

    __slots__ = ("count_width", "item", "max_count", "min_count")

    def __init__(self, item: Field, max_count: int, min_count: int = 0) -> None:
        super().__init__(item.name)
        if not 0 <= min_count <= max_count:
            raise ValueError(f"Repeated {item.name}: need 0 <= min_count <= max_count")
        self.item, self.min_count, self.max_count = item, int(min_count), int(max_count)
        self.count_width = width_for(self.max_count - self.min_count + 1)

    def max_bits(self) -> int:
        return self.count_width + self.max_count * self.item.max_bits()

    def min_bits(self) -> int:
        return self.count_width + self.min_count * self.item.min_bits()

    def bits(self, value: Any) -> int:
        return self.count_width + sum(self.item.bits(v) for v in value)

    def pack(self, w: _Writer, value: Any) -> None:
        if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
            raise EncodeError(f"expected a sequence, got {type(value).__name__}")
        n = len(value)
        if not self.min_count <= n <= self.max_count:
            raise EncodeError(f"has {n} items, allowed {self.min_count} to {self.max_count}")
        w.put(n - self.min_count, self.count_width)
        item = self.item
        for i, v in enumerate(value):
            try:
                item.pack(w, v)
            except EncodeError as exc:
                raise exc.under(f"[{i}]") from None

    def unpack(self, r: _Reader) -> list[Any]:
        n = r.take(self.count_width) + self.min_count
        if n > self.max_count:
            raise DecodeError(f"{self.name}: count {n} > max {self.max_count}", "bad_count")
        item = self.item
        return [item.unpack(r) for _ in range(n)]


class Struct(Field):
    """Named fields in declaration order; the value is a mapping from field name to value."""

    __slots__ = ("fields",)

    def __init__(self, name: str, fields: Sequence[Field]) -> None:
        super().__init__(name)
        self.fields = tuple(fields)
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"Struct {name}: duplicate field names")

    def max_bits(self) -> int:
        return sum(f.max_bits() for f in self.fields)

    def min_bits(self) -> int:
        return sum(f.min_bits() for f in self.fields)

    def bits(self, value: Any) -> int:
        return sum(f.bits(value[f.name]) for f in self.fields)

    def pack(self, w: _Writer, value: Any) -> None:
        if not isinstance(value, Mapping):
            raise EncodeError(f"expected a mapping, got {type(value).__name__}")
        for f in self.fields:
            try:
                v = value[f.name]
            except KeyError:
                raise EncodeError("is missing", f.name) from None
            try:
                f.pack(w, v)
            except EncodeError as exc:
                raise exc.under(f.name) from None

    def unpack(self, r: _Reader) -> dict[str, Any]:
        return {f.name: f.unpack(r) for f in self.fields}


class Schema:
    """A complete message: a root :class:`Struct` packed MSB first and zero-padded to a whole byte."""

    __slots__ = ("_max_bits", "_min_bits", "root")

    def __init__(self, root: Struct) -> None:
        self.root = root
        self._max_bits = root.max_bits()
        self._min_bits = root.min_bits()

    def max_bits(self) -> int:
        """Largest message, in bits (before padding)."""
        return self._max_bits

    def min_bits(self) -> int:
        """Smallest message, in bits (before padding)."""
        return self._min_bits

    def min_bytes(self) -> int:
        """Smallest message, in bytes."""
        return -(-self._min_bits // 8)

    def max_bytes(self) -> int:
        """Largest message, in bytes."""
        return -(-self._max_bits // 8)

    def bits(self, value: Mapping[str, Any]) -> int:
        """Size of ``value``'s encoding, in bits (before padding)."""
        return self.root.bits(value)

    def encode(self, value: Mapping[str, Any]) -> bytes:
        """Pack ``value``; raises :class:`EncodeError` naming the first field that cannot be carried."""
        w = _Writer()
        self.root.pack(w, value)
        pad = -w.n % 8
        return (w.acc << pad).to_bytes((w.n + pad) // 8, "big")

    def decode(self, data: bytes | bytearray | memoryview) -> dict[str, Any]:
        """Unpack and validate ``data``: exactly one message, padding bits zero, no trailing bytes.

        Raises:
            DecodeError: For anything wrong with ``data``.
        """
        if not isinstance(data, bytes | bytearray | memoryview):
            raise DecodeError(f"expected bytes, got {type(data).__name__}", "not_bytes")
        r = _Reader(bytes(data))
        value = self.root.unpack(r)
        rest = r.total - r.pos
        if rest >= 8:
            raise DecodeError(f"{rest // 8} trailing bytes after the message", "trailing")
        if rest and r.take(rest):
            raise DecodeError("non-zero padding bits", "padding")
        return value
