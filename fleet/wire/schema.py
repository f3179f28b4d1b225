"""Field codecs compiled from the messages' type annotations: message <-> plain msgpack-ready values.

Fields are encoded by their declared type: ``str``, ``int``, ``float`` (finite), ``bool``, ``bytes``,
``X | None``, ``Literal``, ``tuple[X, ...]``, nested message dataclasses, and numpy arrays as
``[dtype.str, shape, raw bytes]`` (C order; numeric dtypes only). Decoding checks all of it: the set of
fields (a field with a default may be missing: a message from an older sender decodes with the default;
an unknown field is refused), every type, finiteness, array dtype, size and dimensions. Arrays decode as
read-only views of the received bytes. No I/O and no msgpack here.
"""


from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Callable
from typing import Any, Final, Literal

import numpy as np

from fleet.wire.messages import MESSAGE_TYPES

__all__ = [
]

_MAX_NDIM: Final = 8
_ARRAY_KINDS: Final = frozenset("biufc")  # bool, int, uint, float, complex: never object or structured



# ------------------------------------------------------------------------------------ field codecs


class _Bad(Exception):
    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


_Enc = Callable[[Any, str], Any]
_Dec = Callable[[Any, str], Any]


def _type_name(v: Any) -> str:
    return type(v).__name__


def _scalar(tp: type) -> tuple[_Enc, _Dec]:
    if tp is bool:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, bool | np.bool_):
                return bool(v)
            raise _Bad("type", f"expected bool, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if not isinstance(v, bool):
                raise _Bad("type", f"expected bool, got {_type_name(v)}")
            return v

    elif tp is int:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_):
                return int(v)
            raise _Bad("type", f"expected int, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if isinstance(v, bool) or not isinstance(v, int):
                raise _Bad("type", f"expected int, got {_type_name(v)}")
            return v

    elif tp is float:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_):
                f = float(v)
                if not math.isfinite(f):
                    raise _Bad("non_finite", f"expected a finite number, got {f!r}")
                return f
            raise _Bad("type", f"expected float, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise _Bad("type", f"expected float, got {_type_name(v)}")
            f = float(v)
            if not math.isfinite(f):
                raise _Bad("non_finite", f"expected a finite number, got {f!r}")
            return f

    elif tp is str:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, str):
                return v
            raise _Bad("type", f"expected str, got {_type_name(v)}")

        dec = enc

    elif tp is bytes:

        def enc(v: Any, p: str) -> Any:
            if isinstance(v, bytes | bytearray | memoryview):
                return bytes(v)
            raise _Bad("type", f"expected bytes, got {_type_name(v)}")

        def dec(v: Any, p: str) -> Any:
            if not isinstance(v, bytes):
                raise _Bad("type", f"expected bytes, got {_type_name(v)}")
            return v

    else:  # pragma: no cover - programming error in a message definition
        raise TypeError(f"unsupported field type {tp!r}")
    return enc, dec


def _array(dtype_arg: Any) -> tuple[_Enc, _Dec]:
    want: type | None = None
    args = typing.get_args(dtype_arg)
    if args:
        scalar = typing.get_origin(args[0]) or args[0]
        if isinstance(scalar, type) and issubclass(scalar, np.generic):
            want = scalar

    def check(a: np.ndarray[Any, Any]) -> None:
        if a.dtype.kind not in _ARRAY_KINDS or a.dtype.fields is not None:
            raise _Bad("array", f"dtype {a.dtype} is not a numeric dtype")
        if want is not None and not issubclass(a.dtype.type, want):
            raise _Bad("array", f"expected dtype {want.__name__}, got {a.dtype}")
        if a.ndim > _MAX_NDIM:
            raise _Bad("array", f"{a.ndim} dimensions, at most {_MAX_NDIM}")

    def enc(v: Any, p: str) -> Any:
        if not isinstance(v, np.ndarray):
            raise _Bad("type", f"expected a numpy array, got {_type_name(v)}")
        check(v)
        return [v.dtype.str, list(v.shape), np.ascontiguousarray(v).tobytes()]

    def dec(v: Any, p: str) -> Any:
        if not (isinstance(v, list) and len(v) == 3):
            raise _Bad("array", "expected [dtype, shape, data]")
        dtype_str, shape, data = v
        if not isinstance(dtype_str, str) or not isinstance(data, bytes) or not isinstance(shape, list):
            raise _Bad("array", "expected [dtype: str, shape: list, data: bytes]")
        if len(shape) > _MAX_NDIM or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise _Bad("array", f"bad shape {shape!r}")
        try:
            dtype = np.dtype(dtype_str)
        except TypeError as exc:
            raise _Bad("array", f"bad dtype {dtype_str!r}") from exc
        if dtype.kind not in _ARRAY_KINDS or dtype.fields is not None or dtype.itemsize == 0:
            raise _Bad("array", f"dtype {dtype_str!r} is not a numeric dtype")
        if math.prod(shape) * dtype.itemsize != len(data):
            raise _Bad("array", f"{len(data)} bytes do not hold shape {shape} of {dtype}")
        a = np.frombuffer(data, dtype=dtype).reshape(shape)
        check(a)
        return a

    return enc, dec


def _compile(tp: Any) -> tuple[_Enc, _Dec]:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _compile_class(tp)
    if origin is np.ndarray:
        return _array(typing.get_args(tp)[1])
    if origin is Literal:
        allowed = typing.get_args(tp)

        def lit(v: Any, p: str) -> Any:
            if isinstance(v, bool) or v not in allowed:
                raise _Bad("type", f"expected one of {', '.join(map(repr, allowed))}, got {v!r}")
            return v

        return lit, lit
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(members) != 1:  # pragma: no cover - programming error
            raise TypeError(f"only X | None unions are supported, got {tp!r}")
        inner_enc, inner_dec = _compile(members[0])

        def opt_enc(v: Any, p: str) -> Any:
            return None if v is None else inner_enc(v, p)

        def opt_dec(v: Any, p: str) -> Any:
            return None if v is None else inner_dec(v, p)

        return opt_enc, opt_dec
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            item_enc, item_dec = _compile(args[0])

            def var_enc(v: Any, p: str) -> Any:
                if not isinstance(v, tuple | list):
                    raise _Bad("type", f"expected a tuple, got {_type_name(v)}")
                return [item_enc(x, f"{p}[{i}]") for i, x in enumerate(v)]

            def var_dec(v: Any, p: str) -> Any:
                if not isinstance(v, list):
                    raise _Bad("type", f"expected a list, got {_type_name(v)}")
                return tuple(item_dec(x, f"{p}[{i}]") for i, x in enumerate(v))

            return var_enc, var_dec
        parts = [_compile(a) for a in args]

        def fix_enc(v: Any, p: str) -> Any:
            if not isinstance(v, tuple | list) or len(v) != len(parts):
                raise _Bad("type", f"expected a tuple of {len(parts)}, got {v!r}")
            return [e(x, f"{p}[{i}]") for i, ((e, _), x) in enumerate(zip(parts, v, strict=True))]

        def fix_dec(v: Any, p: str) -> Any:
            if not isinstance(v, list) or len(v) != len(parts):
                raise _Bad("type", f"expected a list of {len(parts)}, got {v!r}")
            return tuple(d(x, f"{p}[{i}]") for i, ((_, d), x) in enumerate(zip(parts, v, strict=True)))

        return fix_enc, fix_dec
    if isinstance(tp, type):
        return _scalar(tp)
    raise TypeError(f"unsupported field type {tp!r}")  # pragma: no cover - programming error


_CLASS_CODECS: dict[type, tuple[_Enc, _Dec]] = {}


def _compile_class(cls: type) -> tuple[_Enc, _Dec]:
    cached = _CLASS_CODECS.get(cls)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    codecs = {n: _compile(hints[n]) for n in names}
    ndims: dict[str, int] = getattr(cls, "_array_ndim", {})
    name_set = frozenset(names)
    required = frozenset(
        f.name for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )

    def join(p: str, n: str) -> str:
        return f"{p}.{n}" if p else n

    def enc(v: Any, p: str) -> Any:
        if not isinstance(v, cls):
            raise _Bad("type", f"expected {cls.__name__}, got {_type_name(v)}")
        out: dict[str, Any] = {}
        for n in names:
            x = getattr(v, n)
            if n in ndims and isinstance(x, np.ndarray) and x.ndim != ndims[n]:
                raise _Bad("array", f"{join(p, n)}: expected {ndims[n]} dimensions, got shape {x.shape}")
            try:
                out[n] = codecs[n][0](x, join(p, n))
            except _Bad as exc:
                raise _Bad(exc.reason, f"{join(p, n)}: {exc}") from None
        return out

    def dec(v: Any, p: str) -> Any:
        if not isinstance(v, dict):
            raise _Bad("type", f"{p or cls.__name__}: expected a map of fields, got {_type_name(v)}")
        keys = set(v)
        if not (required <= keys <= name_set):
            missing, extra = sorted(required - keys), sorted(map(str, keys - name_set))
            raise _Bad("fields", f"{p or cls.__name__}: missing fields {missing}, unknown fields {extra}")
        kwargs: dict[str, Any] = {}
        for n in names:
            if n not in v:  # an older sender's message: the field's default
                continue
            try:
                x = codecs[n][1](v[n], join(p, n))
            except _Bad as exc:
                raise _Bad(exc.reason, f"{join(p, n)}: {exc}") from None
            if n in ndims and x.ndim != ndims[n]:
                raise _Bad("array", f"{join(p, n)}: expected {ndims[n]} dimensions, got shape {x.shape}")
            kwargs[n] = x
        return cls(**kwargs)

    _CLASS_CODECS[cls] = (enc, dec)
    return enc, dec


_BY_NAME: Final[dict[str, type]] = {cls.__name__: cls for cls in MESSAGE_TYPES}
for _cls in MESSAGE_TYPES:
    _compile_class(_cls)


# ------------------------------------------------------------------------------------------- public
