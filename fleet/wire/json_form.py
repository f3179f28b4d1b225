"""The JSON form of the fleet's messages and its JSON Schema, for files (MCAP recordings and journals).

Zenoh carries msgpack (:mod:`fleet.wire.codec`); a file that Foxglove, PlotJuggler or a person should read
carries JSON with a JSON Schema instead. The JSON form is the codec's own field values
(:mod:`fleet.wire.schema`) with two changes JSON needs: ``bytes`` become base64 strings
(``contentEncoding: base64``, as Foxglove's schemas write binary fields) and numpy arrays become
``{"dtype": "<u1", "shape": [r, c], "data": "<base64>"}`` (C order). :func:`from_json` undoes both and
then validates with the codec, so what reads back is a message the codec would have accepted; anything
else raises :class:`~fleet.wire.codec.MessageDecodeError`.

:func:`json_schema` is generated from the same type annotations (draft 2020-12, every field required
unless it has a default, no other fields), titled ``fleet.<ClassName>``.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import types
import typing
from collections.abc import Callable
from functools import cache
from typing import Any, Literal, TypeVar

import numpy as np

from fleet.wire.codec import MessageDecodeError
from fleet.wire.messages import Message
from fleet.wire.schema import _CLASS_CODECS, _Bad

__all__ = ["from_json", "json_schema", "to_json"]

M = TypeVar("M")
_Conv = Callable[[Any], Any]


def _b64(v: bytes) -> str:
    return base64.b64encode(v).decode("ascii")


def _unb64(v: Any) -> bytes:
    if not isinstance(v, str):
        raise _Bad("type", f"expected a base64 string, got {type(v).__name__}")
    try:
        return base64.b64decode(v.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError) as exc:
        raise _Bad("type", f"not base64: {exc}") from exc


def _array_out(v: list[Any]) -> dict[str, Any]:
    return {"dtype": v[0], "shape": v[1], "data": _b64(v[2])}


def _array_in(v: Any) -> list[Any]:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
        raise _Bad("array", "expected {dtype, shape, data}")
    return [v["dtype"], v["shape"], _unb64(v["data"])]


def _ident(v: Any) -> Any:
    return v


def _each(conv: _Conv) -> _Conv:
    def f(v: Any) -> Any:
        return [conv(x) for x in v] if isinstance(v, list) else v

    return f


def _opt(conv: _Conv) -> _Conv:
    def f(v: Any) -> Any:
        return None if v is None else conv(v)

    return f


@cache
def _converters(tp: Any) -> tuple[_Conv, _Conv]:
    """(codec value -> JSON value, JSON value -> codec value) for one annotated type."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        hints = typing.get_type_hints(tp)
        conv = {f.name: _converters(hints[f.name]) for f in dataclasses.fields(tp)}

        def out(v: Any) -> Any:
            return {k: conv[k][0](x) for k, x in v.items()} if isinstance(v, dict) else v

        def inp(v: Any) -> Any:
            return {k: (conv[k][1](x) if k in conv else x) for k, x in v.items()} if isinstance(v, dict) else v

        return out, inp
    if origin is np.ndarray:
        return _array_out, _array_in
    if origin in (typing.Union, types.UnionType):
        member = next(a for a in typing.get_args(tp) if a is not type(None))
        o, i = _converters(member)
        return _opt(o), _opt(i)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            o, i = _converters(args[0])
            return _each(o), _each(i)
        parts = [_converters(a) for a in args]

        def fout(v: Any) -> Any:
            return [c[0](x) for c, x in zip(parts, v, strict=False)] if isinstance(v, list) else v

        def finp(v: Any) -> Any:
            return [c[1](x) for c, x in zip(parts, v, strict=False)] if isinstance(v, list) else v

        return fout, finp
    if tp is bytes:
        return _b64, _unb64
    return _ident, _ident


def to_json(message: Message) -> dict[str, Any]:
    """The JSON form of a message (a dict of JSON values).

    Raises:
        MessageEncodeError: As :func:`fleet.wire.codec.encode` (a NaN, a wrong type).
    """
    from fleet.wire.codec import MessageEncodeError

    cls = type(message)
    try:
        body = _CLASS_CODECS[cls][0](message, "")
    except KeyError as exc:
        raise MessageEncodeError(f"{cls.__name__} is not a message type") from exc
    except _Bad as exc:
        raise MessageEncodeError(f"{cls.__name__}.{exc}") from None
    out: dict[str, Any] = _converters(typing.cast(Any, cls))[0](body)
    return out


def from_json(obj: Any, cls: type[M]) -> M:
    """The message of type ``cls`` from its JSON form, validated by the codec.

    Raises:
        MessageDecodeError: Anything wrong with ``obj`` (see its ``reason``).
    """
    try:
        body = _converters(typing.cast(Any, cls))[1](obj)
        decoded: M = _CLASS_CODECS[cls][1](body, "")
        return decoded
    except _Bad as exc:
        raise MessageDecodeError(f"{cls.__name__}: {exc}", exc.reason) from None
    except (TypeError, ValueError) as exc:
        raise MessageDecodeError(f"{cls.__name__}: {exc}", "type") from exc


# ------------------------------------------------------------------------------------------ schema


def _schema_of(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _class_schema(tp)
    if origin is np.ndarray:
        return {"type": "object", "properties": {
            "dtype": {"type": "string"}, "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
            "data": {"type": "string", "contentEncoding": "base64"}}, "required": ["dtype", "shape", "data"]}
    if origin is Literal:
        return {"enum": list(typing.get_args(tp))}
    if origin in (typing.Union, types.UnionType):
        member = next(a for a in typing.get_args(tp) if a is not type(None))
        return {"anyOf": [_schema_of(member), {"type": "null"}]}
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _schema_of(args[0])}
        return {"type": "array", "prefixItems": [_schema_of(a) for a in args], "minItems": len(args),
                "maxItems": len(args)}
    simple = {bool: {"type": "boolean"}, int: {"type": "integer"}, float: {"type": "number"},
              str: {"type": "string"}, bytes: {"type": "string", "contentEncoding": "base64"}}
    return dict(simple[tp])


def _class_schema(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    required = [f.name for f in fields
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    return {"title": f"fleet.{cls.__name__}", "type": "object",
            "properties": {f.name: _schema_of(hints[f.name]) for f in fields},
            "required": required, "additionalProperties": False}


@cache
def _cached_schema(cls: type) -> dict[str, Any]:
    return _class_schema(cls)


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema of ``cls``'s JSON form (a copy; titled ``fleet.<ClassName>``)."""
    import copy

    return copy.deepcopy(_cached_schema(cls))
