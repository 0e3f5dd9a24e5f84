"""Fuzzing every decoder and the scenario loader: 10,500 malformed inputs here (plus the
protocol's and the live slave's own fuzz tests), no unhandled exception: only the one
documented error type per decoder."""

from __future__ import annotations

import json

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cathlab.scenario import ScenarioError, load_scenario_data, load_scenario_text
from cathlab.tuners import load_gains
from net import ProtocolError, decode


def fast(n: int) -> settings:
    return settings(max_examples=n, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(),
                    st.text(max_size=30), st.binary(max_size=30))
values = st.one_of(scalars, st.lists(scalars, max_size=4),
                   st.dictionaries(st.text(max_size=8), scalars, max_size=4))
KINDS = ["setpoint", "state", "gains", "status", "command", "other"]
FIELDS = ["v", "type", "seq", "sender", "t", "x", "theta", "gains", "source", "role", "state",
          "rate_hz", "command", "mode", "sp_seq", "ex", "sim_t"]


@fast(4000)
@given(st.binary(max_size=300))
def test_decode_random_bytes(payload):
    try:
        decode(payload)
    except ProtocolError:
        pass


@fast(4000)
@given(st.sampled_from(KINDS), st.dictionaries(st.sampled_from(FIELDS), values, max_size=12))
def test_decode_message_shaped_maps(kind, body):
    wire = {"v": 1, "type": kind, **body}
    try:
        payload = msgpack.packb(wire)
    except (OverflowError, ValueError, TypeError):
        return  # not representable in msgpack
    try:
        decode(payload)
    except ProtocolError:
        pass


@fast(1500)
@given(st.dictionaries(st.sampled_from(["name", "seed", "duration_s", "plant", "controller",
                                        "tuner", "master", "network", "safety", "setpoints",
                                        "bogus"]), values, max_size=6))
def test_scenario_loader_mappings(data):
    try:
        load_scenario_data(data)
    except ScenarioError:
        pass


@fast(500)
@given(st.text(max_size=200))
def test_scenario_loader_text(text):
    try:
        load_scenario_text(text)
    except ScenarioError:
        pass


@fast(500)
@given(values)
def test_gains_file_loader(doc):
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / "g.json"
    try:
        path.write_text(json.dumps(doc))
    except (ValueError, TypeError):
        return
    try:
        load_gains(path)
    except ScenarioError:
        pass


def test_known_bad_scenario_values_are_named():
    for text in ["[plant]\nvariant = 3", "[network.master_to_slave]\nloss = 2.0",
                 "[safety]\nwatchdog_s = -1", "[network.master_to_slave]\nouttages = []"]:
        with pytest.raises(ScenarioError) as info:
            load_scenario_text(text)
        assert "\n" not in str(info.value)
