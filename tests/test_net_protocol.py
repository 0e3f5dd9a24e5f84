"""Wire protocol: round trips, validation messages, and fuzzing of `decode`."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from net.protocol import (
    MAX_PAYLOAD_BYTES,
    PROTOCOL_VERSION,
    Actuation,
    AxisGains,
    Command,
    Gains,
    Measurement,
    ProtocolError,
    Setpoint,
    State,
    Status,
    _state_fast,
    decode,
)

HEADER = {"seq": 5, "sender": "node-1", "t": 12.25}
G = AxisGains(kp=1.2, ki=1.0, kd=0.01)


def make_state(**over: Any) -> State:
    kwargs: dict[str, Any] = dict(
        HEADER,
        x=1e-4,
        xdot=-2e-3,
        theta=0.3,
        thetadot=0.0,
        ex=1e-5,
        etheta=-0.01,
        ux=0.2,
        utheta=-0.001,
        gains_axial=G,
        gains_rotation=[0.5, 0.0, 0.0],
        sp_seq=41,
        stale_drops=2,
        rejects=0,
        sim_t=3.5,
        tip_x=9e-5,
    )
    kwargs.update(over)
    return State(**kwargs)


EXAMPLES = [
    Setpoint(**HEADER, x=1e-4, theta=-0.25),
    Setpoint(**HEADER, x=-0.5, theta=4 * math.pi),
    make_state(),
    make_state(tip_x=None, sp_seq=-1),
    make_state(sp_loss=0.05),
    Gains(**HEADER, axial=G, rotation=G, source="drl"),
    Gains(**HEADER, axial=[0.0, 0.0, 1000.0], source="zn"),
    Status(**HEADER, role="slave", state="running", rate_hz=1000.0, note="ok"),
    Status(**HEADER, role="router", state="up", rate_hz=0.0),
    make_state(sp_x=1.1e-4, sp_theta=0.3, x_t=12.2, mode="hold", sp_sender="master-1"),
    Command(**HEADER, command="estop", reason="button"),
    Measurement(**HEADER, x=1e-4, theta=0.1, x_true=1.01e-4, xdot=-1e-3, theta_true=0.1,
                thetadot=0.0, sim_t=2.0, tip_x=0.9e-4),
    Measurement(**HEADER, x=0.0, theta=0.0, x_true=0.0, xdot=0.0, theta_true=0.0,
                thetadot=0.0, sim_t=0.0),
    Actuation(**HEADER, ux=-0.25, utheta=1e-3),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_a_message_decodes_from_a_fresh_copy_of_its_bytes_as_the_memo_gives_it(msg: Any) -> None:
    """The decode memo hands the in-process bus's subscribers the message that was encoded;
    decoding an independent copy of the bytes (what a transport delivers) gives an equal
    message whose every field has the same type."""
    raw = msg.encode()
    fresh = decode(bytes(bytearray(raw)))
    assert decode(raw) is msg
    assert fresh == msg and fresh is not msg
    for name in vars(msg):
        assert type(getattr(fresh, name)) is type(getattr(msg, name)), name


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg: Any) -> None:
    raw = msg.encode()
    assert decode(raw) == msg
    assert decode(raw, type(msg)) == msg
    assert decode(bytearray(raw)) == msg
    assert decode(memoryview(raw)) == msg
    wire = msgpack.unpackb(raw)
    assert wire["v"] == PROTOCOL_VERSION and wire["type"] == msg.TYPE
    assert {"seq", "sender", "t"} <= wire.keys()


def test_state_wire_layout() -> None:
    wire = msgpack.unpackb(make_state().encode())
    assert wire["gains"] == {"axial": [1.2, 1.0, 0.01], "rotation": [0.5, 0.0, 0.0]}
    assert "tip_x" not in msgpack.unpackb(make_state(tip_x=None).encode())


def test_unknown_keys_are_ignored_but_unknown_version_is_not() -> None:
    wire = msgpack.unpackb(EXAMPLES[0].encode())
    wire["future_field"] = [1, 2, 3]
    assert decode(msgpack.packb(wire)) == EXAMPLES[0]
    wire["v"] = 2
    with pytest.raises(ProtocolError, match=r"message\.v = 2: expected protocol version 1"):
        decode(msgpack.packb(wire))


def test_optional_fields_accept_nil() -> None:
    wire = msgpack.unpackb(make_state().encode())
    wire["tip_x"] = None
    assert decode(msgpack.packb(wire)).tip_x is None


def test_expected_type_mismatch() -> None:
    with pytest.raises(ProtocolError, match="message.type = 'setpoint': expected 'state'"):
        decode(EXAMPLES[0].encode(), State)


def test_numpy_scalars_are_accepted_and_normalised() -> None:
    sp = Setpoint(seq=np.int64(3), sender="m", t=np.float32(0.5), x=np.float64(0.1), theta=0)
    assert type(sp.seq) is int and type(sp.t) is float and type(sp.theta) is float
    assert decode(sp.encode()) == sp


CONSTRUCTOR_ERRORS = [
    (Setpoint, {"x": math.nan}, "Setpoint.x = nan: expected a finite float in [-0.5, 0.5] m"),
    (Setpoint, {"x": 0.6}, "Setpoint.x = 0.6: expected a finite float in [-0.5, 0.5] m"),
    (Setpoint, {"x": True}, "Setpoint.x = True: expected a finite float"),
    (Setpoint, {"theta": 13.0}, "Setpoint.theta = 13.0: expected a finite float in [-12.5664"),
    (Setpoint, {"theta": "0"}, "Setpoint.theta = '0': expected a finite float"),
    (Setpoint, {"seq": -1}, "Setpoint.seq = -1: expected an int in [0, 2**64-1]"),
    (Setpoint, {"seq": 2**64}, "Setpoint.seq = 18446744073709551616: expected an int"),
    (Setpoint, {"seq": 1.0}, "Setpoint.seq = 1.0: expected an int"),
    (Setpoint, {"seq": False}, "Setpoint.seq = False: expected an int"),
    (Setpoint, {"sender": ""}, "Setpoint.sender = '': expected a str of 1..64 characters"),
    (Setpoint, {"sender": "s" * 65}, "Setpoint.sender = 'sss"),
    (Setpoint, {"t": math.inf}, "Setpoint.t = inf: expected a finite float s"),
    (Setpoint, {"t": 10**400}, "Setpoint.t = 1000"),
    (State, {"xdot": math.nan}, "State.xdot = nan: expected a finite float m/s"),
    (State, {"utheta": -math.inf}, "State.utheta = -inf: expected a finite float N·m"),
    (State, {"gains_axial": [1, 2]}, "State.gains.axial = [1, 2]: expected a [kp, ki, kd] list"),
    (State, {"gains_rotation": [1, 2, -3]}, "State.gains.rotation.kd = -3: expected a finite"),
    (State, {"gains_axial": [1e4, 0, 0]}, "State.gains.axial.kp = 10000.0: expected a finite "),
    (State, {"sp_seq": -2}, "State.sp_seq = -2: expected an int in [-1, 2**64-1]"),
    (State, {"stale_drops": -1}, "State.stale_drops = -1: expected an int in [0, 2**64-1]"),
    (State, {"rejects": 0.5}, "State.rejects = 0.5: expected an int in [0, 2**64-1]"),
    (State, {"sim_t": -1.0}, "State.sim_t = -1.0: expected a finite float >= 0 s"),
    (State, {"tip_x": math.nan}, "State.tip_x = nan: expected a finite float (or None)"),
    (State, {"sp_loss": 1.5}, "State.sp_loss = 1.5: expected a finite float in [0, 1] (or None)"),
    (Gains, {"axial": [0, 0, -1]}, "Gains.gains.axial.kd = -1: expected a finite float in [0, "),
    (Gains, {"rotation": "x"}, "Gains.gains.rotation = 'x': expected a [kp, ki, kd] list"),
    (Gains, {"source": ""}, "Gains.source = '': expected a str of 1..32 characters"),
    (Gains, {"source": "s" * 33}, "Gains.source = 'sss"),
    (Status, {"role": "boss"}, "Status.role = 'boss': expected one of 'master', 'slave'"),
    (Status, {"state": "x" * 33}, "expected a str of 1..32 characters"),
    (Status, {"rate_hz": -1.0}, "Status.rate_hz = -1.0: expected a finite float >= 0 Hz"),
    (Status, {"note": "n" * 257}, "expected a str of 0..256 characters"),
    (AxisGains, {"ki": math.nan}, "AxisGains.ki = nan: expected a finite float in [0, 1000]"),
]

VALID_KWARGS: dict[type, dict[str, Any]] = {
    Setpoint: dict(HEADER, x=0.0, theta=0.0),
    State: {},
    Gains: dict(HEADER, axial=G, source="fixed"),
    Status: dict(HEADER, role="master", state="idle", rate_hz=50.0),
    AxisGains: dict(kp=1.0, ki=1.0, kd=1.0),
}


@pytest.mark.parametrize(("cls", "bad", "message"), CONSTRUCTOR_ERRORS)
def test_constructor_errors_name_field_value_and_range(cls: type, bad: dict[str, Any], message: str) -> None:
    with pytest.raises(ProtocolError) as err:
        if cls is State:
            make_state(**bad)
        else:
            cls(**{**VALID_KWARGS[cls], **bad})
    assert message in str(err.value)


# AxisGains is not a message, and ints >= 2**64 do not fit in msgpack.
WIRE_ERRORS = [
    case
    for case in CONSTRUCTOR_ERRORS
    if case[0] is not AxisGains and not any(isinstance(v, int) and v >= 2**64 for v in case[1].values())
]


@pytest.mark.parametrize(("cls", "bad", "message"), WIRE_ERRORS)
def test_decode_errors_match_constructor_errors(cls: type, bad: dict[str, Any], message: str) -> None:
    good = make_state() if cls is State else cls(**VALID_KWARGS[cls])
    wire = msgpack.unpackb(good.encode())
    for key, value in bad.items():
        if key.startswith("gains_"):
            wire["gains"][key.removeprefix("gains_")] = value
        elif key in ("axial", "rotation"):
            wire["gains"][key] = value
        else:
            wire[key] = value
    with pytest.raises(ProtocolError) as err:
        decode(msgpack.packb(wire))
    assert message in str(err.value)


DECODE_ERRORS = [
    (b"", "expected one msgpack map"),
    (b"\xc1", "expected one msgpack map"),
    (msgpack.packb([1, 2]), "message = [1, 2]: expected a msgpack map"),
    (msgpack.packb({"type": "setpoint"}), "message.v is missing: expected protocol version 1"),
    (msgpack.packb({"v": True, "type": "setpoint"}), "message.v = True: expected protocol"),
    (msgpack.packb({"v": 1}), "message.type is missing: expected one of 'actuation', 'command', 'gains', 'measurement', 'setpoint'"),
    (msgpack.packb({"v": 1, "type": "nope"}), "message.type = 'nope': expected one of"),
    (msgpack.packb({"v": 1, "type": "setpoint"}), "Setpoint.seq is missing: expected an int"),
    (
        msgpack.packb({"v": 1, "type": "setpoint", "seq": 0, "sender": "m", "t": 0.0, "x": 0.0}),
        "Setpoint.theta is missing: expected a finite float in [-12.5664, 12.5664] rad",
    ),
    (
        msgpack.packb({"v": 1, "type": "gains", "seq": 0, "sender": "m", "t": 0.0}),
        'Gains.gains is missing: expected a map {"axial"',
    ),
    (
        msgpack.packb({"v": 1, "type": "gains", "seq": 0, "sender": "m", "t": 0.0, "gains": {}}),
        "Gains.gains.axial is missing: expected a [kp, ki, kd] list",
    ),
    (msgpack.packb({1: 2}), "expected one msgpack map (ValueError: int is not allowed"),
    (b"\x81\xa1a\xd9\x01\xff", "UnicodeDecodeError"),
    (b"\x91" * 10_000, "StackError"),
    (b"\xdd\xff\xff\xff\xff", "exceeds max_array_len"),
    (EXAMPLES[0].encode() + b"\x00", "ExtraData"),
    (b"\x00" * (MAX_PAYLOAD_BYTES + 1), "payload size = 65537 bytes: expected at most 65536"),
    ("text", "payload = 'text': expected bytes"),
]


@pytest.mark.parametrize(("payload", "message"), DECODE_ERRORS)
def test_decode_errors(payload: Any, message: str) -> None:
    with pytest.raises(ProtocolError) as err:
        decode(payload)
    assert message in str(err.value)


def test_long_values_are_truncated_in_messages() -> None:
    with pytest.raises(ProtocolError) as err:
        Setpoint(**{**VALID_KWARGS[Setpoint], "sender": "s" * 10_000})
    assert len(str(err.value)) < 200


def test_protocol_error_is_a_value_error() -> None:
    assert issubclass(ProtocolError, ValueError)


# --------------------------------------------------------------------------- fuzzing


def check_decode(payload: bytes) -> None:
    """The fuzz property: ProtocolError or a message that round-trips."""
    try:
        msg = decode(payload)
    except ProtocolError as err:
        assert str(err)
        return
    assert decode(msg.encode()) == msg


FUZZ = settings(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    database=None,
)

scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=80)
    | st.binary(max_size=40)
)
structures = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=6)
    ),
    max_leaves=20,
)

FIELD_NAMES = sorted(
    {"v", "type", "seq", "sender", "t", "x", "theta", "xdot", "thetadot", "ex", "etheta"}
    | {"ux", "utheta", "gains", "sp_seq", "stale_drops", "rejects", "sim_t", "tip_x", "sp_loss"}
    | {"source", "role", "state", "rate_hz", "note", "axial", "rotation"}
)
field_values = (
    scalars
    | st.sampled_from(["setpoint", "state", "gains", "status", "master", "slave", "drl"])
    | st.lists(st.floats(min_value=-1, max_value=2e3) | st.integers(-5, 5), max_size=4)
    | st.dictionaries(
        st.sampled_from(["axial", "rotation", "x"]),
        st.lists(st.floats(min_value=-1, max_value=2e3), min_size=2, max_size=4) | scalars,
        max_size=3,
    )
)
plausible_maps = st.fixed_dictionaries(
    {
        "v": st.sampled_from([1, 1, 1, 2, 0, True, 1.0, "1"]),
        "type": st.sampled_from(["setpoint", "state", "gains", "status", "other", 3]),
    },
).flatmap(
    lambda head: st.dictionaries(st.sampled_from(FIELD_NAMES), field_values, max_size=22).map(
        lambda body: {**body, **head}
    )
)


@settings(FUZZ, max_examples=400)
@given(st.binary(max_size=600))
def test_fuzz_random_bytes(payload: bytes) -> None:
    check_decode(payload)


@settings(FUZZ, max_examples=300)
@given(structures)
def test_fuzz_random_msgpack_structures(obj: Any) -> None:
    check_decode(msgpack.packb(obj, use_bin_type=True))


@settings(FUZZ, max_examples=300)
@given(plausible_maps)
def test_fuzz_plausible_maps(obj: dict[str, Any]) -> None:
    check_decode(msgpack.packb(obj, use_bin_type=True))


@settings(FUZZ, max_examples=300)
@given(st.sampled_from(EXAMPLES), st.data())
def test_fuzz_mutated_bytes(msg: Any, data: st.DataObject) -> None:
    raw = bytearray(msg.encode())
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "truncate", "insert", "delete"]))
        pos = data.draw(st.integers(0, max(0, len(raw) - 1)))
        if op == "flip" and raw:
            raw[pos] ^= data.draw(st.integers(1, 255))
        elif op == "truncate":
            del raw[pos:]
        elif op == "insert":
            raw[pos:pos] = data.draw(st.binary(min_size=1, max_size=8))
        elif raw:
            del raw[pos]
    check_decode(bytes(raw))


@settings(FUZZ, max_examples=300)
@given(st.sampled_from(EXAMPLES), st.data())
def test_fuzz_mutated_fields(msg: Any, data: st.DataObject) -> None:
    wire = msgpack.unpackb(msg.encode())
    for _ in range(data.draw(st.integers(1, 3))):
        key = data.draw(st.sampled_from(sorted(wire)) | st.sampled_from(FIELD_NAMES))
        if data.draw(st.booleans()):
            wire.pop(key, None)
        else:
            wire[key] = data.draw(field_values)
    check_decode(msgpack.packb(wire, use_bin_type=True))


@settings(FUZZ, max_examples=400)
@given(st.sampled_from([m for m in EXAMPLES if isinstance(m, State)]), st.data())
def test_state_fast_path_agrees_with_the_validating_decoder(msg: State, data: st.DataObject) -> None:
    """Whatever the wire map, the fast path either declines (None) or builds exactly the State
    the validating decoder builds; it never accepts what the validating decoder rejects."""
    wire = msgpack.unpackb(msg.encode())
    for _ in range(data.draw(st.integers(0, 3))):
        key = data.draw(st.sampled_from(sorted(wire)) | st.sampled_from(FIELD_NAMES))
        if data.draw(st.booleans()):
            wire.pop(key, None)
        else:
            wire[key] = data.draw(field_values | st.floats(allow_nan=True, allow_infinity=True))
    fast = _state_fast(State, wire)
    try:
        checked = State._from_wire_checked(wire)
    except ProtocolError:
        assert fast is None
        return
    assert fast is None or fast == checked


def test_state_fast_path_takes_the_common_message() -> None:
    for msg in (make_state(), make_state(tip_x=None, sp_seq=-1, sp_sender="m-1", mode="hold",
                                         sp_loss=0.25)):
        wire = msgpack.unpackb(msg.encode())
        assert _state_fast(State, wire) == msg


def test_state_make_builds_what_the_constructor_builds_and_refuses_what_it_refuses() -> None:
    kw: dict[str, Any] = dict(HEADER, x=1e-4, xdot=0.0, theta=0.1, thetadot=0.0, ex=1e-6,
                              etheta=0.0, ux=0.2, utheta=0.0, gains_axial=[1.2, 1.0, 0.01],
                              gains_rotation=[1.2, 1.0, 0.01], sp_seq=3, stale_drops=0,
                              rejects=0, sim_t=1.0, tip_x=None, mode="running", sp_sender="m",
                              sp_loss=0.0, sp_x=1.01e-4, sp_theta=0.1, x_t=None)
    made = State.make(**kw)
    assert made == State(**kw)
    assert {n: type(v) for n, v in vars(made).items()} == \
        {n: type(v) for n, v in vars(State(**kw)).items()}
    for field, bad in (("x", math.nan), ("ux", math.inf), ("sp_x", -math.inf), ("t", math.nan),
                       ("gains_axial", [1.0, math.nan, 0.0]), ("mode", "flying"),
                       ("sp_loss", 1.5), ("sim_t", -1.0)):
        with pytest.raises(ProtocolError, match=field.split("_axial")[0]):
            State.make(**{**kw, field: bad})


def test_state_make_takes_axis_gains_as_they_are_with_the_same_result_as_lists() -> None:
    """The slave passes the same AxisGains pair in every State until the gains change: the
    State (and its bytes on the wire) must be the one the [kp, ki, kd] lists give."""
    kw: dict[str, Any] = dict(HEADER, x=1e-4, xdot=0.0, theta=0.1, thetadot=0.0, ex=1e-6,
                              etheta=0.0, ux=0.2, utheta=0.0, sp_seq=3, stale_drops=0,
                              rejects=0, sim_t=1.0, mode="running", sp_loss=0.0, sp_x=1.01e-4)
    ga, gr = AxisGains(kp=1.2, ki=1.0, kd=0.01), AxisGains(kp=0.5, ki=0.25, kd=0.0)
    with_objects = State.make(**kw, gains_axial=ga, gains_rotation=gr)
    with_lists = State.make(**kw, gains_axial=ga.as_list(), gains_rotation=gr.as_list())
    assert with_objects == with_lists == State(**kw, gains_axial=ga, gains_rotation=gr)
    assert with_objects.gains_axial is ga
    assert with_objects.encode() == with_lists.encode()
    with pytest.raises(ProtocolError, match="State.x"):  # the other fields are still checked
        State.make(**{**kw, "x": math.nan}, gains_axial=ga, gains_rotation=gr)


def test_setpoint_make_builds_what_the_constructor_builds_and_refuses_what_it_refuses() -> None:
    assert Setpoint.make(**HEADER, x=1e-4, theta=0.0) == Setpoint(**HEADER, x=1e-4, theta=0.0)
    for bad in ({"x": math.nan}, {"x": 0.6}, {"theta": math.inf}, {"seq": -1}):
        with pytest.raises(ProtocolError):
            Setpoint.make(**{**HEADER, "x": 1e-4, "theta": 0.0, **bad})
