"""The message types (msgspec structs) of the codec: they mirror the model objects, their JSON is
the contract's (compact, ASCII, the fields in order, floats read back exactly), odd inputs are
refused by the encoder exactly where the decoder would refuse them, and the JSON Schema in
``docs/contracts/schema/`` is the one generated from the types."""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskgame.models.scene import HumanEstimate, ShieldReport, SolverReport, TrajectoryPoint, VehicleState, WorldState
from riskgame.service import codec
from riskgame.service.codec import REASONS, MessageError, decode_state, encode_state

from service_samples import make_plan, make_status, make_verify

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "docs" / "contracts" / "schema"


def _names(kind) -> tuple[str, ...]:
    if dataclasses.is_dataclass(kind):
        return tuple(f.name for f in dataclasses.fields(kind))
    return tuple(f.name for f in msgspec.structs.fields(kind))


@pytest.mark.parametrize("msg, model", [(codec.VehicleMsg, VehicleState), (codec.PointMsg, TrajectoryPoint),
                                        (codec.HumanMsg, HumanEstimate), (codec.ShieldMsg, ShieldReport),
                                        (codec.SolverMsg, SolverReport)])
def test_message_parts_have_the_model_fields_in_order(msg, model):
    assert _names(msg) == _names(model)  # decode_state builds VehicleState from VehicleMsg by field


def test_state_message_defaults_are_the_models():
    v = msgspec.convert({"id": "a", "role": "human", "x": 1, "y": 2, "speed": 3, "heading": 0}, codec.VehicleMsg)
    assert VehicleState(*msgspec.structs.astuple(v)) == VehicleState("a", "human", 1.0, 2.0, 3.0, 0.0)


def _vehicle(i: int, **kw) -> VehicleState:
    base = dict(id=f"h{i}", role="human", x=100.0 + 7.3 * i, y=-1.6 + 0.1 * i, speed=27.0 - i / 3, heading=0.01 * i,
                accel=-0.5, edge="hw", lane_index=i % 3, lane_pos=55.5 + i, lateral_offset=0.0, length=4.5, width=1.8)
    base.update(kw)
    return VehicleState(**base)


def _as_json(state: WorldState) -> dict:
    """The contract's object of a state, built by hand (field order of messages.md)."""
    return {"schema": "riskgame.state/1", "world": state.world, "step": state.step, "time": state.time,
            "dt": state.dt, "vehicles": [dataclasses.asdict(v) for v in state.vehicles]}


def test_bridge_like_state_is_the_contract_json():
    for n in (0, 1, 11, 100):
        state = WorldState("default", 7, 0.7000000000000001, 0.1, tuple(_vehicle(i) for i in range(n)))
        data = encode_state(state)
        assert data.isascii() and b" " not in data
        assert json.loads(data) == _as_json(state)
        assert list(json.loads(data)) == ["schema", "world", "step", "time", "dt", "vehicles"]
        # for the numbers a bridge sends (no exponent), the bytes are json's
        assert data == json.dumps(_as_json(state), separators=(",", ":")).encode()
        assert decode_state(data) == state


def test_non_ascii_and_lone_surrogates_are_escaped_as_json_does():
    for edge in ("é", "mañana-😀", "\ud800"):
        state = WorldState("default", 1, 0.1, 0.1, (_vehicle(0, edge=edge),))
        data = encode_state(state)
        assert data.isascii()
        assert data == json.dumps(_as_json(state), separators=(",", ":")).encode()
        assert decode_state(data) == state


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


@settings(max_examples=300, deadline=None)
@given(xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6))
def test_floats_read_back_exactly_and_json_reads_the_same_numbers(xs):
    state = WorldState("w", 3, xs[0], 0.1, (_vehicle(0, x=xs[1], y=xs[2], speed=xs[3], heading=xs[4], accel=xs[5]),))
    data = encode_state(state)
    assert json.loads(data) == _as_json(state)  # 1e16 for 1e+16: the same number for any JSON reader
    v = decode_state(data).vehicles[0]
    assert [_bits(a) for a in (v.x, v.y, v.speed, v.heading, v.accel)] == [_bits(a) for a in xs[1:]]


def test_numpy_scalars_and_any_iterable_of_vehicles():
    state = WorldState("default", np.int64(3), np.float64(0.3), np.float32(0.1),
                       (_vehicle(0, lane_index=np.int32(1), x=np.float32(1.5), length=np.float64(4.0)),))
    got = decode_state(encode_state(state))
    assert (got.step, got.dt, got.vehicles[0].lane_index, got.vehicles[0].x) == (3, float(np.float32(0.1)), 1, 1.5)
    assert type(got.step) is int and type(got.vehicles[0].x) is float
    gen = WorldState("default", 1, 0.0, 0.1, (_vehicle(i) for i in range(2)))
    assert decode_state(encode_state(gen)).vehicles == (_vehicle(0), _vehicle(1))


def _outcome(fn):
    try:
        return "ok", fn()
    except MessageError as err:
        assert err.reason in REASONS and "\n" not in str(err) and str(err) == f"{err.reason}: {err.detail}"
        return "refused", err.reason


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)


def _receiver_verdict(state: WorldState):
    """What a receiver makes of the state written by plain json (the reference writer)."""
    try:
        text = json.dumps(_as_json(state), default=_json_default, separators=(",", ":"))
    except (TypeError, ValueError):
        return "refused", None  # json cannot write it: nor can the encoder
    return _outcome(lambda: decode_state(text.encode()))


def _consistent(state: WorldState) -> None:
    """encode_state refuses exactly what the decoder would refuse (with its reason), and what it
    writes decodes to the state (numbers as Python floats and ints)."""
    sent = _outcome(lambda: encode_state(state))
    got = _receiver_verdict(state)
    if sent[0] == "ok":
        assert got[0] == "ok", (state, got)
        assert decode_state(sent[1]) == got[1]
    else:
        assert got[0] == "refused", (state, sent)
        if got[1] is not None:
            assert sent[1] == got[1], (state, sent, got)


ODD_VALUES = [
    ("x", math.nan), ("y", math.inf), ("speed", -math.inf), ("x", 5), ("x", True), ("x", None), ("x", "1.0"),
    ("x", np.float64(1.5)), ("x", np.float32(0.1)), ("x", 2**1100), ("x", -0.0), ("x", 5e-324),
    ("heading", 1.7976931348623157e308), ("lane_index", -1), ("lane_index", -2), ("lane_index", 2**63),
    ("lane_index", 1.0), ("lane_index", True), ("lane_index", np.int64(2)), ("length", 0.0), ("length", -0.0),
    ("width", -1.0), ("length", 5), ("id", "a/b"), ("id", ""), ("id", 'q"uote'), ("id", "back\\slash"), ("id", "é"),
    ("id", 7), ("id", "x" * 300), ("id", "a\n"), ("id", "@a"), ("id", "\x7f"), ("role", "robot"), ("role", 1),
    ("edge", ""), ("edge", 'e"dge'), ("edge", "\x00"), ("edge", "é"), ("edge", "x" * 2000), ("edge", None),
    ("accel", np.float64("nan")),
]


@pytest.mark.parametrize("field, value", ODD_VALUES, ids=[f"{f}={v!r}"[:40] for f, v in ODD_VALUES])
def test_odd_vehicle_values(field, value):
    _consistent(WorldState("default", 3, 0.3, 0.1, (_vehicle(0), _vehicle(1, **{field: value}), _vehicle(2))))


@pytest.mark.parametrize(
    "world, step, time, dt",
    [("default", -1, 0.0, 0.1), ("default", 2**63, 0.0, 0.1), ("default", True, 0.0, 0.1), ("default", 1.0, 0.0, 0.1),
     ("default", 1, math.nan, 0.1), ("default", 1, 0.0, 0.0), ("default", 1, 0.0, -0.1), ("default", 1, 0.0, math.inf),
     ("default", 1, 1, 0.1), ("a/b", 1, 0.0, 0.1), ("", 1, 0.0, 0.1), ("wörld", 1, 0.0, 0.1), (None, 1, 0.0, 0.1)],
)
def test_odd_state_values(world, step, time, dt):
    _consistent(WorldState(world, step, time, dt, (_vehicle(0),)))
    _consistent(WorldState(world, step, time, dt, ()))


def test_duplicate_ids_and_odd_containers():
    _consistent(WorldState("default", 1, 0.0, 0.1, (_vehicle(0), _vehicle(0))))
    assert _outcome(lambda: encode_state(WorldState("default", 1, 0.0, 0.1, (_vehicle(0), _vehicle(0))))) == \
        ("refused", "duplicate_id")
    _consistent(WorldState("default", 1, 0.0, 0.1, [_vehicle(0), _vehicle(1)]))  # a list
    assert _outcome(lambda: encode_state(WorldState("default", 1, 0.0, 0.1, (_vehicle(0), "not a vehicle")))) == \
        ("refused", "bad_type")
    assert _outcome(lambda: encode_state(WorldState("default", 1, 0.0, 0.1, None))) == ("refused", "bad_type")


def test_too_many_vehicles_and_too_large_a_payload(monkeypatch):
    too_many = WorldState("default", 1, 0.0, 0.1, tuple(_vehicle(i) for i in range(codec.MAX_VEHICLES + 1)))
    assert _outcome(lambda: encode_state(too_many)) == ("refused", "too_large")
    monkeypatch.setattr(codec, "MAX_PAYLOAD_BYTES", 500)
    assert _outcome(lambda: encode_state(WorldState("default", 1, 0.0, 0.1, tuple(_vehicle(i) for i in range(4))))) \
        == ("refused", "too_large")


numbers = (
    st.floats()
    | st.integers(-(2**1030), 2**1030)
    | st.booleans()
    | st.sampled_from([-0.0, 0.0, 5e-324, np.float64(2.5), np.float32(0.5), None])
)
texts = st.text(max_size=6) | st.sampled_from(["h1", "ego", "hw", ":j0_0#1", "a/b", "", "é"])
vehicles = st.builds(
    VehicleState,
    id=texts, role=st.sampled_from(["ego", "human", "other"]) | texts,
    x=numbers, y=numbers, speed=numbers, heading=numbers, accel=numbers,
    edge=texts, lane_index=st.integers(-2, 2**64) | st.booleans() | st.floats(0, 3),
    lane_pos=numbers, lateral_offset=numbers, length=numbers, width=numbers,
)  # fmt: skip
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(vs=st.lists(vehicles, max_size=4), step=st.integers(-1, 2**64) | st.booleans(), time=numbers, dt=numbers)
def test_fuzz_any_state(vs, step, time, dt):
    _consistent(WorldState("default", step, time, dt, tuple(vs)))


def test_plan_verify_and_status_payloads_are_the_contract_json():
    plan = make_plan()
    obj = json.loads(codec.encode_plan(plan))
    assert list(obj) == ["schema", "world", "ego", "step", "time", "dt", "horizon", "trajectory", "predictions",
                         "humans", "theta_ego", "solver"]
    assert list(obj["humans"]["h3"]) == ["cmetric", "theta", "class", "window_s"]
    verify = json.loads(codec.encode_verify(make_verify()))
    assert list(verify)[:5] == ["schema", "world", "ego", "step", "status"]
    skipped = codec.VerifyReport("default", "ego", 3, None, None, (), None, 0.0, status="skipped", reason="busy")
    assert json.loads(codec.encode_verify(skipped)) == {"schema": "riskgame.verify/1", "world": "default", "ego": "ego",
                                                        "step": 3, "status": "skipped", "ms": 0.0, "reason": "busy"}
    status = make_status()
    assert json.loads(codec.encode_status(status)) == {"schema": "riskgame.status/1", **status}


# ------------------------------------------------------------------------------- JSON Schema


def test_committed_json_schema_is_the_generated_one():
    """``make schema`` regenerates docs/contracts/schema/ from the types; this fails until it is run."""
    generated = codec.json_schemas()
    committed = {p.name: json.loads(p.read_text()) for p in sorted(SCHEMA_DIR.glob("*.json"))}
    assert committed == {f"{name.rpartition('/')[0]}.json": schema for name, schema in generated.items()}


def test_json_schema_describes_the_messages():
    state = codec.json_schemas()["riskgame.state/1"]
    top = state["$defs"]["StateMsg"]
    assert top["required"][0] == "schema" and set(top["required"]) == {"schema", "world", "step", "time", "dt",
                                                                        "vehicles"}
    vehicle = state["$defs"]["VehicleMsg"]
    assert vehicle["properties"]["role"]["enum"] == ["ego", "human"]
    assert vehicle["properties"]["length"]["exclusiveMinimum"] == 0.0
    assert "[m]" in vehicle["properties"]["x"]["description"]
    human = codec.json_schemas()["riskgame.plan/1"]["$defs"]["HumanMsg"]
    assert "class" in human["properties"] and "class" in human["required"]
