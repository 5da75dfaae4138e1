"""The message codec: exact round trips, every rejection reason, fuzzed decoders."""

from __future__ import annotations

import copy
from functools import partial
import json
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskgame.models.scene import Plan, SolverReport, TrajectoryPoint, VehicleState, WorldState
from riskgame.planner.plausibility import StateLimits
from riskgame.service import codec
from riskgame.service.codec import (
    MAX_POINTS,
    MAX_VEHICLES,
    REASONS,
    MessageError,
    VerifyReport,
    decode_plan,
    decode_state,
    decode_status,
    decode_verify,
    encode_plan,
    encode_state,
    encode_status,
    encode_verify,
)

from service_samples import make_plan, make_state, make_status, make_verify, json_paths


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _dump(obj: object) -> bytes:
    return json.dumps(obj, allow_nan=True).encode("utf-8")


# --------------------------------------------------------------------------------- round trips


def test_state_round_trip_is_exact(state):
    decoded = decode_state(encode_state(state))
    assert decoded == state
    for a, b in zip(decoded.vehicles, state.vehicles):
        for name in ("x", "y", "speed", "heading", "accel", "lane_pos", "lateral_offset"):
            assert _bits(getattr(a, name)) == _bits(getattr(b, name))  # -0.0, 5e-324 survive
    assert isinstance(decoded.vehicles, tuple)


def test_plan_round_trip_is_exact(plan):
    decoded = decode_plan(encode_plan(plan))
    assert decoded == plan
    assert decoded.horizon == 30
    assert [_bits(p.t) for p in decoded.trajectory] == [_bits(p.t) for p in plan.trajectory]


def test_verify_round_trip(verify):
    assert decode_verify(encode_verify(verify)) == verify


def test_status_round_trip(status):
    decoded = decode_status(encode_status(status))
    assert decoded == {"schema": "riskgame.status/1", **status}


def test_encoding_is_compact_ascii_json_with_schema_first(state):
    data = encode_state(state)
    text = data.decode("ascii")
    assert text.startswith('{"schema":"riskgame.state/1",')
    assert "\\u00e9" in text  # non-ASCII ids escaped, payload stays ASCII
    assert encode_state(state) == data  # deterministic


def test_plan_payload_has_the_contract_fields(plan):
    obj = json.loads(encode_plan(plan))
    assert list(obj) == ["schema", "world", "ego", "step", "time", "dt", "horizon", "trajectory",
                         "predictions", "humans", "theta_ego", "solver"]
    assert obj["humans"]["h3"] == {"cmetric": 6.2, "theta": -1.1, "class": "aggressive", "window_s": 5.0}
    assert obj["solver"] == {"method": "ileq", "iterations": 7, "converged": True, "solve_ms": 4.1,
                             "breakdown_clamped": ["h3"], "fallback": False, "reason": None}


def test_numpy_scalars_encode_as_plain_numbers():
    np = pytest.importorskip("numpy")
    state = WorldState("default", np.int64(3), np.float64(0.3), np.float32(0.1), (
        VehicleState("ego", "ego", np.float64(1.5), 2.0, 3.0, 0.0, lane_index=np.int32(1)),))
    decoded = decode_state(encode_state(state))
    assert decoded.step == 3 and type(decoded.step) is int
    assert decoded.dt == float(np.float32(0.1))
    plan = make_plan()
    plan = Plan(**{**plan.__dict__, "solver": SolverReport(converged=np.bool_(True))})
    assert decode_plan(encode_plan(plan)).solver.converged is True


CONTRACT_STATE = b"""{"schema": "riskgame.state/1", "world": "default", "step": 120, "time": 12.0, "dt": 0.1,
 "vehicles": [
   {"id": "ego", "role": "ego", "x": 412.3, "y": -1.6, "speed": 24.1, "heading": 0.02,
    "accel": 0.4, "edge": "main1", "lane_index": 0, "lane_pos": 212.3, "lateral_offset": 0.1,
    "length": 5.0, "width": 1.8},
   {"id": "h3", "role": "human", "x": 430, "y": 1.6, "speed": 27, "heading": 0}
 ]}"""

CONTRACT_PLAN = b"""{"schema": "riskgame.plan/1", "world": "default", "ego": "ego", "step": 120, "time": 12.0,
 "dt": 0.1, "horizon": 1,
 "trajectory": [{"t": 12.1, "x": 414.7, "y": -1.6, "speed": 24.2, "heading": 0.02, "accel": 0.5}],
 "predictions": {"h3": [{"t": 12.1, "x": 430.0, "y": 1.6, "speed": 27.0}]},
 "humans": {"h3": {"cmetric": 6.2, "theta": -1.1, "class": "aggressive", "window_s": 5.0}},
 "theta_ego": 0.5,
 "solver": {"method": "ileq", "iterations": 7, "converged": true, "solve_ms": 4.1,
            "breakdown_clamped": [], "fallback": false, "reason": null}}"""

CONTRACT_VERIFY = b"""{"schema": "riskgame.verify/1", "world": "default", "ego": "ego", "step": 120,
 "max_abs_gain_diff": 3e-9, "max_abs_traj_diff_m": 1e-8, "nash_gap": [1e-10, 2e-10],
 "ibr_iterations": 6, "ms": 850.0}"""


def test_contract_examples_decode():
    state = decode_state(CONTRACT_STATE)
    assert state.by_id()["ego"].lane_pos == 212.3
    human = state.by_id()["h3"]
    assert (human.x, human.accel, human.edge, human.length) == (430.0, 0.0, "", 5.0)  # defaults
    assert isinstance(human.x, float)
    plan = decode_plan(CONTRACT_PLAN)
    assert plan.predictions["h3"] == (TrajectoryPoint(12.1, 430.0, 1.6, 27.0, 0.0, 0.0),)
    assert plan.humans["h3"].cls == "aggressive"
    assert plan.solver == SolverReport("ileq", 7, True, 4.1, (), False, None)
    assert decode_verify(CONTRACT_VERIFY) == make_verify()


def test_minimal_plan_takes_model_defaults():
    plan = decode_plan(_dump({"schema": "riskgame.plan/1", "world": "w", "ego": "e", "step": 0,
                              "time": 0.0, "dt": 0.1, "trajectory": [{"t": 0.1, "x": 0, "y": 0, "speed": 0}]}))
    assert (plan.predictions, plan.humans, plan.theta_ego, plan.solver) == ({}, {}, 0.0, SolverReport())


def test_minor_versions_and_unknown_fields_are_accepted(state):
    obj = json.loads(encode_state(state))
    obj["schema"] = "riskgame.state/1.7"
    obj["future_field"] = {"anything": [1, 2]}
    obj["vehicles"][0]["yaw_rate"] = 0.1
    assert decode_state(_dump(obj)) == state


def test_decoders_accept_bytearray_and_memoryview(state):
    data = encode_state(state)
    assert decode_state(bytearray(data)) == decode_state(memoryview(data)) == state


def test_decoder_refuses_str_as_a_programming_error(state):
    with pytest.raises(TypeError):
        decode_state(encode_state(state).decode())


# ---------------------------------------------------------------------------------- rejections


def _state_obj() -> dict:
    return json.loads(encode_state(make_state()))


def _plan_obj() -> dict:
    return json.loads(encode_plan(make_plan()))


def _set(obj: dict, path: tuple, value: object) -> dict:
    obj = copy.deepcopy(obj)
    target = obj
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return obj


def _drop(obj: dict, path: tuple) -> dict:
    obj = copy.deepcopy(obj)
    target = obj
    for key in path[:-1]:
        target = target[key]
    del target[path[-1]]
    return obj


def _points(n: int, step: float = 0.1) -> list:
    return [{"t": 1.0 + step * k, "x": 0.0, "y": 0.0, "speed": 0.0} for k in range(n)]


# (reason, decoder, payload, text the one-line message must contain)
REJECTIONS = [
    ("too_large", decode_state, b" " * (codec.MAX_PAYLOAD_BYTES + 1), "payload"),
    ("too_large", decode_state, b"[" * 100_000, "nested"),
    ("too_large", decode_state, _dump(_set(_state_obj(), ("vehicles",), [_state_obj()["vehicles"][0]] * (MAX_VEHICLES + 1))), "vehicles"),
    ("too_large", decode_plan, _dump(_set(_plan_obj(), ("trajectory",), _points(MAX_POINTS + 1))), "trajectory"),
    ("too_large", decode_plan, _dump(_set(_plan_obj(), ("predictions", "h3"), _points(MAX_POINTS + 1))), "predictions['h3']"),
    ("too_large", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "edge"), "e" * 5000)), "vehicles[0].edge"),
    ("not_json", decode_state, b"\xff\xfe{}", "UTF-8"),
    ("not_json", decode_state, b'{"schema": "riskgame.state/1",', "line 1"),
    ("not_json", decode_state, b"", "payload"),
    ("not_json", decode_state, b'{"step": ' + b"9" * 5000 + b"}", "integer"),
    ("duplicate_key", decode_state, b'{"schema": "riskgame.state/1", "schema": "riskgame.state/1"}', "'schema'"),
    ("non_finite", decode_state, _dump(_set(_state_obj(), ("time",), math.nan)), "time: NaN"),
    ("non_finite", decode_state, _dump(_set(_state_obj(), ("vehicles", 1, "x"), math.inf)), "vehicles[1].x: Infinity"),
    ("non_finite", decode_plan, _dump(_set(_plan_obj(), ("trajectory", 2, "y"), -math.inf)), "trajectory[2].y: -Infinity"),
    ("non_finite", decode_state, json.dumps(_state_obj()).replace('"time": 12.0', '"time": 1e400').encode(), "time: 1e400"),
    ("non_finite", decode_plan, _dump({**_plan_obj(), "unknown": {"deep": [0, math.nan]}}), "unknown.deep[1]: NaN"),
    ("non_finite", decode_verify, b"NaN", "payload: NaN"),
    ("non_finite", decode_state, _dump(_set(_state_obj(), ("time",), 10**400)), "time"),
    ("bad_schema", decode_state, _dump(_set(_state_obj(), ("schema",), "riskgame.plan/1")), "schema"),
    ("bad_schema", decode_state, _dump(_set(_state_obj(), ("schema",), "riskgame.state/2")), "version"),
    ("bad_schema", decode_state, _dump(_set(_state_obj(), ("schema",), "riskgame.state/one")), "version"),
    ("bad_schema", decode_plan, _dump(_set(_state_obj(), ("schema",), "riskgame.state")), "schema"),
    ("missing_field", decode_state, _dump(_drop(_state_obj(), ("schema",))), "schema"),
    ("missing_field", decode_state, _dump(_drop(_state_obj(), ("dt",))), "dt"),
    ("missing_field", decode_state, _dump(_drop(_state_obj(), ("vehicles", 1, "speed"))), "vehicles[1].speed"),
    ("missing_field", decode_plan, _dump(_drop(_plan_obj(), ("trajectory",))), "trajectory"),
    ("missing_field", decode_plan, _dump(_drop(_plan_obj(), ("humans", "h3", "cmetric"))), "humans['h3'].cmetric"),
    ("missing_field", decode_verify, _dump(_drop(json.loads(encode_verify(make_verify())), ("nash_gap",))), "nash_gap"),
    ("missing_field", decode_status, _dump(_drop(json.loads(encode_status(make_status())), ("counters",))), "counters"),
    ("bad_type", decode_state, b"[1, 2]", "JSON object"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("schema",), 1)), "schema"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("step",), 1.5)), "step"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("step",), True)), "step"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "x"), "1.0")), "vehicles[0].x"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "heading"), None)), "vehicles[0].heading"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "speed"), False)), "vehicles[0].speed"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("vehicles",), {"ego": {}})), "vehicles"),
    ("bad_type", decode_state, _dump(_set(_state_obj(), ("vehicles", 2), "h4")), "vehicles[2]"),
    ("bad_type", decode_plan, _dump(_set(_plan_obj(), ("solver", "converged"), 1)), "solver.converged"),
    ("bad_type", decode_plan, _dump(_set(_plan_obj(), ("solver",), [])), "solver"),
    ("bad_type", decode_plan, _dump(_set(_plan_obj(), ("predictions",), [])), "predictions"),
    ("bad_type", decode_plan, _dump(_set(_plan_obj(), ("trajectory", 3), [1, 2, 3])), "trajectory[3]"),
    ("bad_type", decode_status, _dump(_set(json.loads(encode_status(make_status())), ("config",), "x")), "config"),
    ("bad_value", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "role"), "robot")), "vehicles[0].role"),
    ("bad_value", decode_state, _dump(_set(_state_obj(), ("dt",), 0.0)), "dt"),
    ("bad_value", decode_state, _dump(_set(_state_obj(), ("step",), -1)), "step"),
    ("bad_value", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "width"), -1.8)), "vehicles[0].width"),
    ("bad_value", decode_state, _dump(_set(_state_obj(), ("vehicles", 0, "lane_index"), 2**63)), "vehicles[0].lane_index"),
    ("bad_value", decode_plan, _dump(_set(_plan_obj(), ("horizon",), 31)), "horizon"),
    ("bad_value", decode_plan, _dump(_set(_plan_obj(), ("trajectory",), [])), "trajectory"),
    ("bad_value", decode_verify, _dump(_set(json.loads(encode_verify(make_verify())), ("ms",), -1.0)), "ms"),
    ("bad_id", decode_state, _dump(_set(_state_obj(), ("world",), "")), "world"),
    ("bad_id", decode_state, _dump(_set(_state_obj(), ("vehicles", 1, "id"), "h/3")), "'h/3'"),
    ("bad_id", decode_state, _dump(_set(_state_obj(), ("vehicles", 1, "id"), "h*")), "'h*'"),
    ("bad_id", decode_plan, _dump(_set(_plan_obj(), ("ego",), "ego 1")), "'ego 1'"),
    ("bad_id", decode_plan, _dump(_set(_plan_obj(), ("ego",), "@ego")), "'@ego'"),
    ("bad_id", decode_plan, _dump(_set(_plan_obj(), ("humans", "h#5"), _plan_obj()["humans"]["h5"])), "'h#5'"),
    ("bad_id", decode_plan, _dump(_set(_plan_obj(), ("predictions", "h$"), [])), "'h$'"),
    ("bad_id", decode_verify, _dump(_set(json.loads(encode_verify(make_verify())), ("ego",), "e?")), "'e?'"),
    ("bad_id", decode_state, _dump(_set(_state_obj(), ("world",), "w\ud800")), "world"),
    ("duplicate_id", decode_state, _dump(_set(_state_obj(), ("vehicles", 2, "id"), "ego")), "vehicles[2].id"),
    ("non_monotone", decode_plan, _dump(_set(_plan_obj(), ("trajectory", 4, "t"), 12.0)), "trajectory[4].t"),
    ("non_monotone", decode_plan, _dump(_set(_plan_obj(), ("predictions", "h3"), _points(3, step=0.0))), "predictions['h3'][1].t"),
    # plausibility, when the receiver asks for it (the planner service does, with its road's extent)
    ("implausible", partial(decode_state, limits=StateLimits()), _dump(_set(_state_obj(), ("vehicles", 1, "y"), 1e308)),
     "vehicles[1] ('h3').y: 1e+308 outside"),
    ("implausible", partial(decode_state, limits=StateLimits()), _dump(_set(_state_obj(), ("time",), 99.0)),
     "time: 99.0 is not step * dt"),
]


@pytest.mark.parametrize(("reason", "decode", "payload", "names"), REJECTIONS,
                         ids=[f"{r[0]}-{i}" for i, r in enumerate(REJECTIONS)])
def test_rejection(reason, decode, payload, names):
    with pytest.raises(MessageError) as info:
        decode(payload)
    err = info.value
    assert err.reason == reason, str(err)
    text = str(err)
    assert "\n" not in text and text == f"{reason}: {err.detail}"
    assert names in text


def test_every_reason_has_a_rejection_test():
    assert {r[0] for r in REJECTIONS} == set(REASONS)


def test_encoders_refuse_what_decoders_would_drop(state, plan, verify, status):
    bad_vehicle = VehicleState("h/9", "human", 0.0, 0.0, 0.0, 0.0)
    cases = [
        ("non_finite", lambda: encode_state(WorldState("default", 1, math.nan, 0.1, ()))),
        ("non_finite", lambda: encode_plan(Plan(**{**plan.__dict__, "theta_ego": math.inf}))),
        ("bad_id", lambda: encode_state(WorldState("default", 1, 0.0, 0.1, (bad_vehicle,)))),
        ("duplicate_id", lambda: encode_state(WorldState("default", 1, 0.0, 0.1, state.vehicles[:1] * 2))),
        ("non_monotone", lambda: encode_plan(Plan(**{**plan.__dict__, "trajectory": plan.trajectory[::-1]}))),
        ("bad_value", lambda: encode_verify(VerifyReport(**{**verify.__dict__, "ibr_iterations": -1}))),
        ("bad_type", lambda: encode_state(WorldState("default", 1.0, 0.0, 0.1, ()))),
        ("bad_type", lambda: encode_state(WorldState("default", 1, "0.0", 0.1, ()))),
        ("bad_type", lambda: encode_status({**status, "config": {"path": object()}})),
        ("non_finite", lambda: encode_status({**status, "config": {"gain": [1.0, math.nan]}})),
        ("bad_schema", lambda: encode_status({**status, "schema": "riskgame.status/2"})),
        ("missing_field", lambda: encode_status({k: v for k, v in status.items() if k != "uptime_s"})),
    ]
    for reason, encode in cases:
        with pytest.raises(MessageError) as info:
            encode()
        assert info.value.reason == reason, str(info.value)
    with pytest.raises(MessageError, match=r"config\.gain\[1\]"):
        encode_status({**status, "config": {"gain": [1.0, math.nan]}})


def test_check_false_skips_validation_but_not_json_rules(state):
    vehicles = state.vehicles[:1] * 2
    data = encode_state(WorldState("default", 1, 0.0, 0.1, vehicles), check=False)
    with pytest.raises(MessageError, match="duplicate_id"):
        decode_state(data)
    with pytest.raises(MessageError, match="non_finite"):
        encode_state(WorldState("default", 1, math.inf, 0.1, ()), check=False)


@pytest.mark.parametrize("depth", [10, 500, 900, 990, 5000])
@pytest.mark.parametrize("decode", [decode_state, decode_status])
def test_deep_nesting_in_ignored_fields_raises_only_message_errors(decode, depth):
    payload = b'{"x":' + b"[" * depth + b"NaN" + b"]" * depth + b"}"
    with pytest.raises(MessageError) as info:
        decode(payload)
    assert info.value.reason in ("non_finite", "too_large")


def test_encoder_reports_a_circular_status_as_bad_type(status):
    config: dict = {}
    config["self"] = config
    with pytest.raises(MessageError, match="bad_type: riskgame.status/1: not JSON-serializable"):
        encode_status({**status, "config": config})


def test_message_error_is_a_value_error_with_one_line():
    err = MessageError("bad_type", "a\nb")
    assert isinstance(err, ValueError)
    assert str(err) == "bad_type: a b"


# ------------------------------------------------------------------------------------- fuzzing

DECODERS = (decode_state, decode_plan, decode_verify, decode_status)
RESULT_TYPES = {decode_state: WorldState, decode_plan: Plan, decode_verify: VerifyReport, decode_status: dict}

json_scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12)
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _decode_only_message_error(decode, payload: bytes) -> None:
    try:
        result = decode(payload)
    except MessageError as err:
        assert err.reason in REASONS
        assert "\n" not in str(err)
    else:
        assert isinstance(result, RESULT_TYPES[decode])


@FUZZ
@given(payload=st.binary(max_size=256), which=st.sampled_from(DECODERS))
def test_fuzz_arbitrary_bytes(payload, which):
    _decode_only_message_error(which, payload)


@FUZZ
@given(value=json_values, which=st.sampled_from(DECODERS))
def test_fuzz_arbitrary_json(value, which):
    _decode_only_message_error(which, _dump(value))




VALID = {
    decode_state: json.loads(encode_state(make_state())),
    decode_plan: json.loads(encode_plan(make_plan())),
    decode_verify: json.loads(encode_verify(make_verify())),
    decode_status: json.loads(encode_status(make_status())),
}


@FUZZ
@given(data=st.data(), which=st.sampled_from(DECODERS))
def test_fuzz_mutated_valid_messages(data, which):
    obj = copy.deepcopy(VALID[which])
    for _ in range(data.draw(st.integers(1, 3))):
        paths = json_paths(obj)
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        if data.draw(st.booleans()):
            obj = _set(obj, path, data.draw(json_values))
        else:
            obj = _drop(obj, path)
    _decode_only_message_error(which, _dump(obj))


@FUZZ
@given(data=st.data())
def test_fuzz_mutated_states_decoded_with_plausibility_bounds(data):
    """What the planner service decodes with: any mutation of a valid state, absurd finite
    numbers included, is a state within the bounds or a MessageError, nothing else."""
    limits = StateLimits()
    obj = copy.deepcopy(VALID[decode_state])
    obj["vehicles"][2]["y"], obj["vehicles"][2]["speed"] = 0.0, 20.0  # the sample's extremes
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(json_paths(obj)))
        obj = _set(obj, path, data.draw(json_values | st.sampled_from([1e308, -1e308, 1e300, 5e-324, 2**62])))
    try:
        state = decode_state(_dump(obj), limits=limits)
    except MessageError as err:
        assert err.reason in REASONS and "\n" not in str(err)
    else:
        from riskgame.planner.plausibility import state_problem
        assert state_problem(state, limits) is None


@FUZZ
@given(data=st.data(), which=st.sampled_from(DECODERS))
def test_fuzz_truncated_and_flipped_bytes(data, which):
    payload = bytearray(_dump(VALID[which]))
    cut = data.draw(st.integers(0, len(payload)))
    if data.draw(st.booleans()):
        payload = payload[:cut]
    elif payload:
        payload[min(cut, len(payload) - 1)] = data.draw(st.integers(0, 255))
    _decode_only_message_error(which, bytes(payload))


@settings(max_examples=200, deadline=None)
@given(
    xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=4, max_size=4),
    step=st.integers(0, 2**63 - 1),
)
def test_fuzz_round_trip_floats_exactly(xs, step):
    state = WorldState("w", step, xs[0], 0.1, (VehicleState("v", "human", xs[1], xs[2], xs[3], xs[0]),))
    decoded = decode_state(encode_state(state))
    assert decoded == state
    assert [_bits(x) for x in (decoded.time, decoded.vehicles[0].x)] == [_bits(xs[0]), _bits(xs[1])]
