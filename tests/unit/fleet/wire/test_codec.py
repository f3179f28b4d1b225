"""The msgpack codec of the fleet's Zenoh messages: every type round-trips; bad bytes are rejected and counted."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import RejectedInput
from fleet.wire.codec import MessageDecodeError, MessageDecoder, MessageEncodeError, decode, encode
from fleet.wire.messages import (
    MESSAGE_TYPES,
    AcousticRx,
    AcousticTx,
    FaultCommand,
    FaultsApplied,
    FaultSpec,
    FrameBatch,
    GpsFix,
    LossSpec,
    MapImage,
    Message,
    MissionClock,
    PacketEvent,
    Plan,
    PoseGraph,
    Setpoint,
    SimFrame,
    Status,
    Truth,
    TxReport,
)


def samples() -> list[Message]:
    rng = np.random.default_rng(5)
    spec = FaultSpec(
        link=("a", "b"),
        both_ways=False,
        loss=LossSpec(kind="gilbert", params=(("p_good_to_bad", 0.1), ("p_bad_to_good", 0.25))),
        rate=1,
        blackout=None,
        range_limit_m=2500.0,
    )
    frame = SimFrame(
        vehicle="a",
        index=4,
        t_s=4.0,
        dt_s=1.0,
        dvl_forward_mps=1.01,
        dvl_left_mps=-0.02,
        compass_heading_rad=3.1,
        depth_m=0.1,
        gps=GpsFix(t_s=4.0, east_m=70.5, north_m=-30.2, sigma_m=1.7),
        recording=False,
    )
    return [
        AcousticTx(payload=bytes(range(40)), send_time_s=10.0, rate=1, seq=3),
        AcousticTx(payload=b""),
        AcousticRx(
            packet_id=7,
            sender="a",
            receiver="b",
            fate="partial",
            reason="frame_loss",
            send_time_s=10.0,
            arrival_time_s=12.34,
            rate=1,
            n_bytes=130,
            airtime_s=3.0,
            payload=None,
            frames=(b"x" * 64, b"y" * 2),
            frame_mask=(True, False, True),
        ),
        TxReport(
            seq=3,
            packet_id=7,
            sender="a",
            accepted=False,
            reason="too_large",
            send_time_s=10.0,
            rate=0,
            n_bytes=40,
            n_frames=2,
            airtime_s=5.0,
        ),
        PacketEvent(
            kind="rx",
            packet_id=7,
            sender="a",
            receiver="b",
            fate="dropped",
            reason="collision",
            send_time_s=10.0,
            due_time_s=12.3,
            published_s=12.31,
            rate=1,
            n_bytes=40,
            airtime_s=1.6,
            range_3d_true_m=1500.0,
        ),
        FaultCommand(request_id="r1", link=("a", "b"), loss_model="gilbert", loss_probability=0.5, rate=1),
        FaultCommand(request_id="r2", action="clear"),
        FaultsApplied(request_id="r1", ok=True, error=None, applied_at_s=11.0, active=(spec,)),
        Truth(vehicle="a", t_s=1.5, east_m=-3.0, north_m=4.0, depth_m=5.0, heading_rad=0.3),
        Setpoint(
            vehicle="a", t_s=3.0, seq=3, yaw_rad=-1.5, speed_mps=1.0, surface=False, recording=True
        ),
        Setpoint(
            vehicle="a", t_s=9.0, seq=9, yaw_rad=0.0, speed_mps=0.0, surface=True, recording=False, finished=True
        ),
        frame,
        SimFrame(
            vehicle="a",
            index=1,
            t_s=1.0,
            dt_s=1.0,
            dvl_forward_mps=0.0,
            dvl_left_mps=0.0,
            compass_heading_rad=0.0,
            depth_m=0.0,
        ),
        FrameBatch(vehicle="a", first_index=4, frames=(frame, frame), latest_index=10),
        MissionClock(epoch_wall_s=1.7e9, time_scale=50.0),
        MapImage(
            vehicle="a",
            t_s=2.0,
            origin_east_m=50.0,
            origin_north_m=-310.0,
            cell_m=1.0,
            image=rng.integers(0, 256, (250, 200), dtype=np.uint8),
            covered_fraction=0.4,
            mean_confidence=0.7,
            mean_image=rng.integers(0, 256, (250, 200), dtype=np.uint8),
        ),
        PoseGraph(
            vehicle="a",
            t_s=3.0,
            times_s=np.arange(5.0),
            poses=rng.normal(size=(5, 3)),
            cov_xy_m2=np.tile(np.eye(2, dtype=np.float32), (5, 1, 1)),
            teammates=("b",),
            teammate_poses=rng.normal(size=(1, 4)),
            ranges=np.array([[1.0, 0.5, 1500.0]]),
            range_teammates=("b",),
            t_sw_s=1.0,
            odometry=np.array([[0.5, 1.5]]),
            odometry_teammates=("b",),
            range_fates=("acknowledged",),
        ),
        PoseGraph(vehicle="b", t_s=0.0),  # empty arrays
        Plan(
            vehicle="a",
            t_s=4.0,
            planner="adaptive",
            waypoints=rng.normal(size=(7, 2)),
            track_index=2,
            spacing_m=38.0,
            leg_starts=np.array([0, 2, 5], dtype=np.int64),
        ),
        Status(
            vehicle="a",
            t_s=5.0,
            mode="survey",
            east_m=1.0,
            north_m=2.0,
            heading_rad=-1.0,
            cov_xy_m2=np.array([[2.0, 0.1], [0.1, 3.0]]),
            path_length_m=100.0,
            acomms_sent=4,
            acomms_received=3,
            router_connected=False,
            recording=True,
        ),
    ]


def test_every_message_type_has_a_sample() -> None:
    assert {type(m) for m in samples()} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_round_trip(message: Message) -> None:
    data = encode(message)
    back = decode(data)
    assert type(back) is type(message)
    assert back == message
    assert decode(data, type(message)) == message


def test_arrays_keep_dtype_shape_and_byte_order() -> None:
    big = np.arange(6, dtype=">f8").reshape(2, 3)
    m = PoseGraph(vehicle="a", t_s=0.0, poses=big)
    back = decode(encode(m), PoseGraph)
    assert back.poses.dtype == np.dtype(">f8") and back.poses.shape == (2, 3)
    np.testing.assert_array_equal(back.poses, big)
    assert not back.poses.flags.writeable  # a view of the received bytes
    # a non-contiguous array is sent in C order
    m2 = PoseGraph(vehicle="a", t_s=0.0, poses=np.arange(12.0).reshape(3, 4)[:, :3])
    np.testing.assert_array_equal(decode(encode(m2), PoseGraph).poses, m2.poses)


def test_numpy_scalars_encode_as_plain_numbers() -> None:
    m = Truth(vehicle="a", t_s=np.float32(1.5), east_m=np.int64(3), north_m=0.0, depth_m=0.0)  # type: ignore[arg-type]
    back = decode(encode(m), Truth)
    assert back.t_s == 1.5 and type(back.east_m) is float


def test_equality_compares_arrays_by_value() -> None:
    a = Plan(vehicle="a", t_s=0.0, planner="p", waypoints=np.array([[1.0, np.nan]]))
    assert a == Plan(vehicle="a", t_s=0.0, planner="p", waypoints=np.array([[1.0, np.nan]]))
    assert a != Plan(vehicle="a", t_s=0.0, planner="p", waypoints=np.array([[1.0, 2.0]]))
    assert a != Plan(
        vehicle="a", t_s=0.0, planner="p", waypoints=np.array([[1.0, np.nan]], dtype=np.float32)
    )


@pytest.mark.parametrize(
    "message",
    [
        Truth(vehicle="a", t_s=float("nan"), east_m=0.0, north_m=0.0, depth_m=0.0),
        Truth(vehicle=3, t_s=0.0, east_m=0.0, north_m=0.0, depth_m=0.0),  # type: ignore[arg-type]
        AcousticTx(payload="text"),  # type: ignore[arg-type]
        Plan(vehicle="a", t_s=0.0, planner="p", waypoints=np.zeros(3)),  # wrong ndim
        MapImage(vehicle="a", t_s=0, origin_east_m=0, origin_north_m=0, cell_m=1, image=np.zeros((2, 2))),  # type: ignore[arg-type]
        PoseGraph(vehicle="a", t_s=0.0, poses=np.array([["x", "y", "z"]])),
        FaultCommand(request_id="r", action="explode"),  # type: ignore[arg-type]
    ],
)
def test_bad_messages_do_not_encode(message: Message) -> None:
    with pytest.raises(MessageEncodeError):
        encode(message)


def _envelope(t: str, d: object, v: object = 1) -> bytes:
    out: bytes = msgpack.packb({"v": v, "t": t, "d": d}, use_bin_type=True)
    return out


def _truth_fields(**over: object) -> dict[str, object]:
    d: dict[str, object] = {
        "vehicle": "a",
        "t_s": 1.0,
        "east_m": 0.0,
        "north_m": 0.0,
        "depth_m": 0.0,
        "heading_rad": 0.0,
    }
    d.update(over)
    return d


def _array_plan(arr: object) -> bytes:
    return _envelope(
        "Plan",
        {"vehicle": "a", "t_s": 0.0, "planner": "p", "waypoints": arr, "track_index": 0, "spacing_m": 0.0},
    )


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        ("not bytes", "not_bytes"),
        (b"\xc1", "malformed"),
        (b"", "malformed"),
        (encode(samples()[0])[:-3], "malformed"),
        (encode(samples()[0]) + b"\x00", "malformed"),
        (msgpack.packb([1, 2, 3]), "envelope"),
        (_envelope("Truth", _truth_fields(), v=2), "version"),
        (_envelope("Truth", _truth_fields(), v=True), "version"),
        (_envelope("Nope", {}), "unknown_type"),
        (_envelope("Truth", {k: v for k, v in _truth_fields().items() if k != "t_s"}), "fields"),
        (_envelope("Truth", _truth_fields(extra=1)), "fields"),
        (_envelope("Truth", _truth_fields(t_s="1")), "type"),
        (_envelope("Truth", _truth_fields(t_s=True)), "type"),
        (_envelope("Truth", _truth_fields(t_s=float("inf"))), "non_finite"),
        (_envelope("Truth", [1, 2]), "type"),
        (_array_plan(["<f8", [1, 2], b"\x00" * 8]), "array"),  # size mismatch
        (_array_plan(["|O", [1, 2], b"\x00" * 16]), "array"),  # object dtype
        (_array_plan(["nonsense", [1, 2], b"\x00" * 16]), "array"),
        (_array_plan(["<f8", [-1, 2], b""]), "array"),
        (_array_plan(["<f8", [2], b"\x00" * 16]), "array"),  # wrong ndim
        (_array_plan(["<i8", [1, 2], b"\x00" * 16]), "array"),  # wrong dtype
        (_array_plan("x"), "array"),
        (_envelope("Plan", {"vehicle": "a", "t_s": 0.0, "planner": "p", "leg_starts": ["<f8", [2], b"\x00" * 16]}), "array"),
        (_envelope("Status", {"vehicle": "a", "t_s": 0.0, "mode": "m", "east_m": 0.0, "north_m": 0.0,
                              "heading_rad": 0.0, "recording": 1}), "type"),
        (_envelope("PoseGraph", {"vehicle": "a", "t_s": 0.0, "range_fates": ["lost?"]}), "type"),
        (_envelope("PoseGraph", {"vehicle": "a", "t_s": 0.0, "odometry": ["<f8", [3], b"\x00" * 24]}), "array"),
    ],
)
def test_bad_bytes_are_rejected_with_a_reason(data: object, reason: str) -> None:
    with pytest.raises(MessageDecodeError) as info:
        decode(data)  # type: ignore[call-overload]
    assert info.value.reason == reason
    assert isinstance(info.value, RejectedInput)


def _without(message: Message, *names: str) -> bytes:
    """``message`` as a sender that predates the fields ``names`` encodes it."""
    obj = msgpack.unpackb(encode(message), raw=False)
    for n in names:
        del obj["d"][n]
    out: bytes = msgpack.packb(obj, use_bin_type=True)
    return out


@pytest.mark.parametrize(
    ("cls", "names"),
    [
        (MapImage, ("mean_image",)),
        (PoseGraph, ("odometry", "odometry_teammates", "range_fates")),
        (Plan, ("leg_starts",)),
        (Status, ("recording",)),
    ],
)
def test_older_senders_messages_decode_with_the_defaults(cls: type, names: tuple[str, ...]) -> None:
    message = next(m for m in samples() if type(m) is cls and all(np.size(getattr(m, n)) for n in names))
    got = decode(_without(message, *names), cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for f in fields.values():
        want = getattr(message, f.name)
        if f.name in names:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            want = default
        have = getattr(got, f.name)
        if isinstance(want, np.ndarray):
            assert have.dtype == want.dtype and have.shape == want.shape and np.array_equal(have, want)
        else:
            assert have == want
    assert decode(encode(got), cls) == got


def test_a_missing_field_without_a_default_is_still_refused() -> None:
    with pytest.raises(MessageDecodeError) as info:
        decode(_without(next(m for m in samples() if isinstance(m, Status)), "mode"), Status)
    assert info.value.reason == "fields"


def test_wrong_message_type_is_rejected() -> None:
    with pytest.raises(MessageDecodeError) as info:
        decode(encode(samples()[0]), Truth)
    assert info.value.reason == "unexpected_type"


def test_decoder_counts_rejections_when_not_strict() -> None:
    dec = MessageDecoder(strict=False)
    good = encode(Truth(vehicle="a", t_s=0.0, east_m=0.0, north_m=0.0, depth_m=0.0))
    assert dec.decode(good, Truth) is not None
    assert dec.decode(b"\xc1", Truth) is None
    assert dec.decode(good[:5], Truth) is None
    assert dec.decode(encode(samples()[0]), Truth) is None
    assert isinstance(dec.decode(good), Truth)  # any message type
    assert dec.accepted == 2
    assert dec.rejections.as_dict() == {"malformed": 2, "unexpected_type": 1}


def test_decoder_raises_when_strict() -> None:
    dec = MessageDecoder(strict=True)
    with pytest.raises(MessageDecodeError):
        dec.decode(b"\xc1", Truth)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash(data: bytes) -> None:
    try:
        decode(data)
    except MessageDecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(samples()),
    st.integers(min_value=0, max_value=10_000),
    st.integers(min_value=0, max_value=255),
)
def test_corrupted_and_truncated_messages_never_crash(message: Message, pos: int, byte: int) -> None:
    data = bytearray(encode(message))
    i = pos % len(data)
    truncated = bytes(data[:i])
    data[i] = byte
    for candidate in (bytes(data), truncated):
        try:
            back = decode(candidate)
        except MessageDecodeError:
            continue
        assert dataclasses.is_dataclass(back)
