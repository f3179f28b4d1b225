"""The bit-packing schema engine: sizes from the schema, MSB-first layout, precision, and validation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import FleetError, RejectedInput
from fleet.wire.bitpack import (
    Angle,
    Bool,
    DecodeError,
    EncodeError,
    Enum,
    Fixed,
    Int,
    LogFixed,
    Optional,
    Repeated,
    Schema,
    Struct,
    width_for,
)


def one(field: Any) -> Schema:
    return Schema(Struct("", [field]))


def roundtrip(schema: Schema, value: dict[str, Any]) -> dict[str, Any]:
    data = schema.encode(value)
    assert len(data) == -(-schema.bits(value) // 8)
    return schema.decode(data)


def test_width_for() -> None:
    assert [width_for(n) for n in (1, 2, 3, 4, 5, 8, 9, 65536, 65537)] == [0, 1, 2, 2, 3, 3, 4, 16, 17]


def test_msb_first_and_zero_padding() -> None:
    s = Schema(Struct("", [Int("a", 0, 15), Int("b", 0, 15), Bool("c")]))
    assert s.encode({"a": 0xA, "b": 0x5, "c": True}) == b"\xa5\x80"
    assert s.max_bits() == 9 and s.max_bytes() == 2


def test_error_types_sit_in_the_project_tree() -> None:
    assert issubclass(EncodeError, FleetError) and not issubclass(EncodeError, RejectedInput)
    assert issubclass(DecodeError, RejectedInput)


@given(lo=st.integers(-(10**6), 10**6), span=st.integers(0, 10**6), data=st.data())
def test_int_roundtrip_and_width(lo: int, span: int, data: st.DataObject) -> None:
    f = Int("v", lo, lo + span)
    assert f.max_bits() == width_for(span + 1)
    v = data.draw(st.integers(lo, lo + span))
    assert roundtrip(one(f), {"v": v}) == {"v": v}


@pytest.mark.parametrize("bad", [6, -1, 2.0, True, "3", None])
def test_int_refuses_out_of_bounds_and_non_integers(bad: Any) -> None:
    with pytest.raises(EncodeError) as exc:
        one(Int("v", 0, 5)).encode({"v": bad})
    assert str(exc.value).startswith("v: ") and "\n" not in str(exc.value)


def test_int_rejects_unused_codes_on_decode() -> None:
    s = one(Int("v", 0, 5))  # 3 bits: codes 6 and 7 are not values
    with pytest.raises(DecodeError) as exc:
        s.decode(bytes([7 << 5]))
    assert exc.value.reason == "out_of_range"


@given(st.floats(-2500.0, 2500.0))
def test_fixed_roundtrip_within_half_a_step(v: float) -> None:
    f = Fixed("v", -2500.0, 2500.0, 0.02)
    assert f.max_bits() == 18
    out = roundtrip(one(f), {"v": v})["v"]
    assert abs(out - v) <= 0.01 + 1e-9


def test_fixed_decodes_round_decimal_values() -> None:
    s = one(Fixed("r", 0.0, 12000.0, 0.1))
    assert s.decode(s.encode({"r": 432.17}))["r"] == 432.2


@pytest.mark.parametrize("bad", [2500.02, -2500.1, math.nan, math.inf, -math.inf, 10**400, "1", None, True])
def test_fixed_refuses_out_of_bounds_nan_and_non_numbers(bad: Any) -> None:
    with pytest.raises(EncodeError) as exc:
        one(Fixed("v", -2500.0, 2500.0, 0.02)).encode({"v": bad})
    assert str(exc.value).startswith("v: ")


def test_fixed_needs_whole_steps() -> None:
    with pytest.raises(ValueError, match="whole number"):
        Fixed("v", 0.0, 1.0, 0.3)


def test_fixed_rejects_unused_codes() -> None:
    f = Fixed("v", 0.0, 10.0, 1.0)  # 11 levels in 4 bits
    with pytest.raises(DecodeError):
        one(f).decode(bytes([15 << 4]))


@given(st.floats(1e-3, 1e5))
def test_logfixed_relative_error(v: float) -> None:
    f = LogFixed("s", 1e-3, 1e5, 10)
    out = roundtrip(one(f), {"s": v})["s"]
    assert abs(out / v - 1.0) <= f.max_rel_error * (1 + 1e-9)
    assert f.max_rel_error < 0.01


@given(st.floats(-1e6, 1e6))
def test_angle_wraps_and_rounds(a: float) -> None:
    f = Angle("a", 13)
    out = roundtrip(one(f), {"a": a})["a"]
    assert -math.pi <= out < math.pi
    assert abs(math.remainder(out - a, 2 * math.pi)) <= f.step / 2 + 1e-9 * max(1.0, abs(a))


def test_angle_refuses_nan_and_inf() -> None:
    for bad in (math.nan, math.inf):
        with pytest.raises(EncodeError):
            one(Angle("a", 13)).encode({"a": bad})


def test_bool_and_numpy_bool() -> None:
    s = one(Bool("b"))
    assert roundtrip(s, {"b": True}) == {"b": True}
    assert roundtrip(s, {"b": np.bool_(False)}) == {"b": False}
    with pytest.raises(EncodeError):
        s.encode({"b": 1})


def test_enum() -> None:
    f = Enum("mode", ["idle", "survey", "surface"])
    s = one(f)
    assert f.max_bits() == 2
    assert roundtrip(s, {"mode": "surface"}) == {"mode": "surface"}
    with pytest.raises(EncodeError, match="mode: 'dive' is not one of"):
        s.encode({"mode": "dive"})
    with pytest.raises(DecodeError) as exc:
        s.decode(bytes([3 << 6]))
    assert exc.value.reason == "bad_enum"


def test_optional_presence_bit() -> None:
    s = one(Optional(Int("v", 0, 255)))
    assert s.max_bits() == 9 and s.min_bits() == 1
    assert s.encode({"v": None}) == b"\x00"
    assert roundtrip(s, {"v": None}) == {"v": None}
    assert roundtrip(s, {"v": 200}) == {"v": 200}


def test_repeated_count_sized_from_max() -> None:
    f = Repeated(Int("xs", 0, 7), max_count=5)
    assert f.count_width == 3 and f.max_bits() == 3 + 5 * 3 and f.min_bits() == 3
    s = one(f)
    assert roundtrip(s, {"xs": [1, 2, 3]}) == {"xs": [1, 2, 3]}
    assert roundtrip(s, {"xs": []}) == {"xs": []}
    with pytest.raises(EncodeError, match="has 6 items"):
        s.encode({"xs": [0] * 6})
    with pytest.raises(DecodeError) as exc:
        s.decode(bytes([0b11100000, 0, 0]))  # count 7 > 5
    assert exc.value.reason == "bad_count"


def test_fixed_count_repeated_has_no_count_field() -> None:
    f = Repeated(Bool("acks"), max_count=3, min_count=3)
    assert f.count_width == 0 and f.max_bits() == 3


NESTED = Schema(
    Struct(
        "",
        [
            Int("version", 0, 15),
            Repeated(
                Struct("mates", [Bool("ack"), Struct("pose", [Fixed("dx_m", -10.0, 10.0, 0.5)])]), max_count=4
            ),
        ],
    )
)


def test_encode_error_names_the_field_path_in_one_line() -> None:
    value = {
        "version": 1,
        "mates": [{"ack": True, "pose": {"dx_m": 1.0}}, {"ack": False, "pose": {"dx_m": 30.0}}],
    }
    with pytest.raises(EncodeError) as exc:
        NESTED.encode(value)
    assert str(exc.value) == "mates[1].pose.dx_m: 30.0 is outside [-10, 10]"
    assert exc.value.path == "mates[1].pose.dx_m"


def test_missing_field_is_an_encode_error() -> None:
    with pytest.raises(EncodeError, match=r"mates\[0\].pose: is missing"):
        NESTED.encode({"version": 1, "mates": [{"ack": True}]})
    with pytest.raises(EncodeError, match="mates: expected a sequence"):
        NESTED.encode({"version": 1, "mates": "abc"})


def test_sizes_from_schema_and_value() -> None:
    assert NESTED.max_bits() == 4 + 3 + 4 * (1 + 6)
    v = {"version": 1, "mates": [{"ack": True, "pose": {"dx_m": 1.0}}] * 2}
    assert NESTED.bits(v) == 4 + 3 + 2 * 7
    assert roundtrip(NESTED, v) == v


def test_decode_rejects_truncated_trailing_and_padding() -> None:
    v = {"version": 1, "mates": [{"ack": True, "pose": {"dx_m": 1.0}}] * 2}
    data = NESTED.encode(v)  # 21 bits -> 3 bytes, 3 padding bits
    with pytest.raises(DecodeError) as exc:
        NESTED.decode(data[:-1])
    assert exc.value.reason == "truncated"
    with pytest.raises(DecodeError) as exc:
        NESTED.decode(data + b"\x00")
    assert exc.value.reason == "trailing"
    with pytest.raises(DecodeError) as exc:
        NESTED.decode(data[:-1] + bytes([data[-1] | 1]))
    assert exc.value.reason == "padding"
    with pytest.raises(DecodeError) as exc:
        NESTED.decode("abc")  # type: ignore[arg-type]
    assert exc.value.reason == "not_bytes"


@settings(max_examples=300)
@given(st.binary(max_size=40))
def test_decoding_random_bytes_raises_only_decode_error(data: bytes) -> None:
    s = Schema(
        Struct(
            "",
            [
                Enum("e", ["a", "b", "c"]),
                Optional(Fixed("f", -1.0, 1.0, 0.01)),
                Repeated(Struct("r", [Int("i", -3, 3), LogFixed("s", 0.1, 10.0, 5), Angle("a", 7)]), 6),
            ],
        )
    )
    try:
        value = s.decode(data)
    except DecodeError:
        return
    assert s.encode(value) == data  # anything accepted is the canonical encoding of what it decoded to
