"""Messages validate at the edge: non-finite floats, wrong lengths, bad ids are rejected."""

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.middleware.fleet.messages import (
    AgentDiag,
    ChaosRequest,
    Command,
    SharedState,
    VehicleState,
)

pytestmark = pytest.mark.unit

DEC = msgspec.msgpack.Decoder(SharedState)


def _raw(**over):
    base = {
        "k": 3,
        "t": 0.03,
        "id": "auv1",
        "position": [1.0, 2.0, 3.0],
        "velocity": [0.0, 0.0, 0.0],
    }
    base.update(over)
    return msgspec.msgpack.encode(base)


def test_valid_round_trip():
    msg = SharedState(k=1, t=0.5, id="a", position=(1.0, 2.0, 3.0), velocity=(0.0, 0.0, 0.0))
    assert DEC.decode(msgspec.msgpack.encode(msg)) == msg


@pytest.mark.parametrize(
    "over",
    [
        {"position": [math.nan, 0.0, 0.0]},
        {"velocity": [0.0, math.inf, 0.0]},
        {"position": [1.0, 2.0]},
        {"id": "../../etc"},
        {"id": "x" * 65},
        {"id": ""},
        {"id": "auv1\n"},  # a trailing newline (the old ``^...$`` regex let it through)
        {"id": "auv 1"},
        {"k": -5},
        {"t": "soon"},
        {"v": 2},  # another schema version: not guessed at
        {"v": 0},
    ],
)
def test_hostile_fields_rejected(over):
    with pytest.raises(msgspec.ValidationError):
        DEC.decode(_raw(**over))


def test_schema_version_error_names_the_field():
    with pytest.raises(msgspec.ValidationError, match=r"\$\.v"):
        DEC.decode(_raw(v=2))
    assert DEC.decode(_raw(v=1)).v == 1 and DEC.decode(_raw()).v == 1  # absent: this version


def test_command_length_is_bounded():
    dec = msgspec.msgpack.Decoder(Command)
    with pytest.raises(msgspec.ValidationError):
        dec.decode(msgspec.msgpack.encode({"k": 1, "t": 0.0, "id": "a", "u": [0.0] * 17}))


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes_never_escape_as_other_errors(data):
    for t in (SharedState, VehicleState, Command):
        try:
            msgspec.msgpack.decode(data, type=t)
        except (msgspec.DecodeError, msgspec.ValidationError):
            pass


@pytest.mark.parametrize(
    "cls,over,field",
    [
        (SharedState, {"id": "a/b"}, "id"),
        (Command, {"id": "a b", "u": [0.0]}, "id"),
        (AgentDiag, {"id": "é"}, "id"),
        (
            ChaosRequest,
            {"origin": "x;y", "fault": {"kind": "drop", "rate": 0.5, "links": ["a->b"]}},
            "origin",
        ),
    ],
)
def test_bad_id_error_names_the_field_and_value(cls, over, field):
    """Ids are checked once per distinct id (a cache of good ones) yet every bad one fails,
    whichever message carries it, and before or after good ids were seen."""
    base = {"k": 1, "t": 0.0, "id": "ok_1", "position": [0.0] * 3, "velocity": [0.0] * 3}
    dec = msgspec.msgpack.Decoder(cls)
    good = {**base, **over, field: "ok_1"}
    if cls is ChaosRequest:
        good = {"fault": over["fault"], "origin": "ok_1"}
        bad = {"fault": over["fault"], "origin": over["origin"]}
    else:
        bad = {**base, **over}
    for _ in range(2):
        assert getattr(dec.decode(msgspec.msgpack.encode(good)), field) == "ok_1"
        with pytest.raises(msgspec.ValidationError, match=f"{field} {over[field]!r} is not"):
            dec.decode(msgspec.msgpack.encode(bad))


def test_constructing_a_message_with_a_bad_id_fails():
    with pytest.raises(ValueError, match="id 'a b'"):
        Command(k=0, t=0.0, id="a b", u=(0.0,))
