"""The JSON form of every message round-trips, validates against its own JSON Schema, and bad input is refused."""

from __future__ import annotations

import json

import jsonschema
import pytest

from fleet.wire.codec import MessageDecodeError
from fleet.wire.json_form import from_json, json_schema, to_json
from fleet.wire.messages import MESSAGE_TYPES, AcousticRx, Message
from tests.unit.fleet.wire.test_codec import samples


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_json_round_trip_and_schema(message: Message) -> None:
    obj = to_json(message)
    text = json.dumps(obj)  # plain JSON: no bytes, no arrays
    schema = json_schema(type(message))
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(json.loads(text), schema)
    assert from_json(json.loads(text), type(message)) == message


def test_every_message_type_has_a_titled_schema() -> None:
    titles = {json_schema(cls)["title"] for cls in MESSAGE_TYPES}
    assert titles == {f"fleet.{cls.__name__}" for cls in MESSAGE_TYPES}


def test_bad_json_forms_are_refused_with_a_reason() -> None:
    rx = next(m for m in samples() if isinstance(m, AcousticRx))
    obj = to_json(rx)
    with pytest.raises(MessageDecodeError):
        from_json({**obj, "payload": "not base64!"}, AcousticRx)
    with pytest.raises(MessageDecodeError):
        from_json({**obj, "extra": 1}, AcousticRx)
    with pytest.raises(MessageDecodeError):
        from_json([1, 2], AcousticRx)
    with pytest.raises(MessageDecodeError):
        from_json({**obj, "fate": "lost"}, AcousticRx)
