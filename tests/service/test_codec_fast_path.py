"""The decoders' fast path (``codec._read_canonical``: a payload in the codec's own form, decoded
by msgspec alone): taken for what riskgame's encoders write, and indistinguishable from the full
path (``codec._load`` + ``codec._convert``) for any payload: the same message, or the same
rejection (reason and detail)."""

from __future__ import annotations

import dataclasses
import gc
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskgame.models.scene import (
    HumanEstimate,
    Plan,
    ShieldReport,
    SolverReport,
    TrajectoryPoint,
    VehicleState,
    WorldState,
)
from riskgame.service import codec
from riskgame.service.codec import MessageError, decode_plan, decode_state, encode_plan, encode_state, encode_verify
from riskgame.service.heap import freeze_heap

from service_samples import make_plan, make_state, make_verify, json_paths

KINDS = {"state": (codec.STATE_SCHEMA, codec.StateMsg), "plan": (codec.PLAN_SCHEMA, codec.PlanMsg),
         "verify": (codec.VERIFY_SCHEMA, codec.VerifyMsg)}
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def ascii_state() -> WorldState:
    """The sample state with ASCII ids (a non-ASCII id is written as an escape: the full path)."""
    s = make_state()
    return dataclasses.replace(s, vehicles=tuple(dataclasses.replace(v, id=f"h{i}") if not v.id.isascii() else v
                                                 for i, v in enumerate(s.vehicles)))


def full_plan() -> Plan:
    """The sample plan with every optional part: a shield report, theta maps (NaN and inf as null)."""
    p = make_plan()
    solver = dataclasses.replace(p.solver, theta_game={"ego": 0.5, "h3": math.nan}, theta_bound={"h3": math.inf},
                                 bound_rebounds=2)
    shield = ShieldReport(intervened=True, rule="rss_longitudinal", against="h3", min_margin_m=-0.25, decel=3.5,
                          unresolved=False, first_danger_s=1.2)
    return dataclasses.replace(p, solver=solver, shield=shield)


PAYLOADS = {"state": encode_state(ascii_state()), "plan": encode_plan(full_plan()),
            "verify": encode_verify(make_verify())}


def _outcome(fn):
    try:
        return ("ok", fn())
    except MessageError as err:
        return ("rejected", err.reason, err.detail)
    except TypeError as err:
        return ("TypeError", str(err))


def assert_same(payload, which: str) -> None:
    """``codec._read`` (the fast path first) and the full path alone give the same outcome."""
    schema, kind = KINDS[which]
    fast = _outcome(lambda: codec._read(payload, schema, kind))
    full = _outcome(lambda: codec._convert(codec._load(payload, schema), kind))
    assert fast == full


# ------------------------------------------------------------------------------ the fast path


@pytest.mark.parametrize("which", sorted(PAYLOADS))
def test_what_the_encoders_write_takes_the_fast_path(which):
    schema, kind = KINDS[which]
    msg = codec._read_canonical(PAYLOADS[which], kind)
    assert msg is not None and msg == codec._convert(codec._load(PAYLOADS[which], schema), kind)


def test_a_planners_plan_takes_the_fast_path():
    """A real plan (a solved game, a shield report, theta maps) is in the codec's own form."""
    from riskgame.planner.core import PlannerConfig
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.loop import PlannerLoop
    from riskgame.sumo_scenarios.roads import road_for_scenario

    loop = PlannerLoop("ego", road_for_scenario("merge"), PlannerConfig(target_lane=0, theta_ego=1.0), FixedTheta(-1.0))
    state = WorldState("w", 3, 0.3, 0.1, (VehicleState("ego", "ego", 450.0, -4.8, 20.0, 0.0),
                                          VehicleState("h0", "human", 458.0, -1.6, 22.0, 0.0)))
    payload = encode_plan(loop.step(state).plan)
    assert codec._read_canonical(payload, codec.PlanMsg) is not None
    assert_same(payload, "plan")


def test_the_fast_path_builds_the_same_plan_and_state(monkeypatch):
    """Decoded by the fast path or by the full one: equal model objects, the same bytes again."""
    fast_plan, fast_state = decode_plan(PAYLOADS["plan"]), decode_state(PAYLOADS["state"])
    monkeypatch.setattr(codec, "_read_canonical", lambda payload, kind: None)
    full_plan_, full_state = decode_plan(PAYLOADS["plan"]), decode_state(PAYLOADS["state"])
    assert fast_state == full_state
    assert encode_plan(fast_plan) == encode_plan(full_plan_) == PAYLOADS["plan"]
    assert dataclasses.replace(fast_plan, solver=None) == dataclasses.replace(full_plan_, solver=None)
    assert math.isnan(fast_plan.solver.theta_game["h3"]) and fast_plan.solver.theta_bound == {"h3": math.inf}
    assert type(fast_plan.trajectory) is tuple and all(type(p) is TrajectoryPoint for p in fast_plan.trajectory)
    assert all(type(v) is tuple for v in fast_plan.predictions.values())
    assert all(type(h) is HumanEstimate for h in fast_plan.humans.values())
    assert isinstance(fast_plan.solver, SolverReport) and fast_plan.solver.bound_rebounds == 2


def _variants(payload: bytes) -> dict[str, bytes]:
    """A canonical payload in forms that must leave the fast path: each the full path's to judge."""
    body = payload[1:]
    return {
        "duplicate key first": b'{"world":"other",' + body,
        "duplicate key last": payload[:-1] + b',"world":"other"}',
        "duplicate schema": payload[:-1] + b',"schema":"riskgame.plan/2"}',
        "unknown field": payload[:-1] + b',"extra":1}',
        "NaN in an unknown field": payload[:-1] + b',"extra":NaN}',
        "Infinity in an unknown field": payload[:-1] + b',"extra":[-Infinity]}',
        "overflow in an unknown field": payload[:-1] + b',"extra":1e400}',
        "long integer in an unknown field": payload[:-1] + b',"extra":' + b"1" * 5000 + b"}",
        "deep nesting in an unknown field": payload[:-1] + b',"extra":' + b"[" * 5000 + b"]" * 5000 + b"}",
        "spaces": payload.replace(b",", b", ", 3),
        "leading whitespace": b" " + payload,
        "trailing newline": payload + b"\n",
        "byte order mark": b"\xef\xbb\xbf" + payload,
        "invalid UTF-8": payload[:-1] + b',"extra":"\xff"}',
        "trailing garbage": payload + b"x",
        "truncated": payload[:-1],
        "escaped ASCII": payload.replace(b'"world"', b'"w\\u006frld"', 1),
        "lone surrogate": payload[:-1] + b',"extra":"\\ud800"}',
        "minor version": payload.replace(b'/1"', b'/1.7"', 1),
        "major version": payload.replace(b'/1"', b'/2"', 1),
        "other schema": payload.replace(b'riskgame.', b'riskgame.x', 1),
        "exponent form": payload.replace(b"0.1", b"1e-1", 1),
        "integer for a float": payload.replace(b'"dt":0.1', b'"dt":1', 1),
    }


#: in the codec's form, the schema checked after the fast path (as the full path checks it)
SCHEMA_VARIANTS = ("minor version", "major version", "other schema")


@pytest.mark.parametrize("which", sorted(PAYLOADS))
def test_every_other_form_is_judged_by_the_full_path(which):
    schema, kind = KINDS[which]
    for name, payload in _variants(PAYLOADS[which]).items():
        if name not in SCHEMA_VARIANTS and payload != PAYLOADS[which]:
            assert codec._read_canonical(payload, kind) is None, name
        assert_same(payload, which)
    for wrapped in (bytearray(PAYLOADS[which]), memoryview(PAYLOADS[which])):
        assert codec._read_canonical(wrapped, kind) is None
        assert_same(wrapped, which)


def test_non_ascii_text_is_judged_by_the_full_path():
    payload = encode_state(make_state())  # an id with an é: written as \\u00e9
    assert codec._read_canonical(payload, codec.StateMsg) is None
    assert_same(payload, "state")
    assert decode_state(payload) == make_state()


@pytest.mark.parametrize("which", sorted(PAYLOADS))
def test_rules_across_fields_still_apply_on_the_fast_path(which):
    """A payload in the codec's form that breaks a rule across fields (an id, the order of times,
    the horizon) is rejected as before: the fast path skips only the envelope's second reading."""
    obj = json.loads(PAYLOADS[which])
    if which == "state":
        obj["vehicles"][1]["id"] = obj["vehicles"][0]["id"]
        reason = "duplicate_id"
    elif which == "plan":
        obj["trajectory"][3]["t"] = obj["trajectory"][2]["t"]
        reason = "non_monotone"
    else:
        obj["world"] = "a/b"
        reason = "bad_id"
    schema, kind = KINDS[which]
    payload = codec._ENCODER.encode(codec._convert(obj, kind))  # the codec's own form
    assert codec._read_canonical(payload, kind) is not None
    decode = {"state": decode_state, "plan": decode_plan, "verify": codec.decode_verify}[which]
    with pytest.raises(MessageError) as err:
        decode(payload)
    assert err.value.reason == reason
    assert_same(payload, which)


@FUZZ
@given(data=st.data(), which=st.sampled_from(sorted(PAYLOADS)))
def test_fuzz_edited_bytes_give_the_same_outcome_either_way(data, which):
    payload = bytearray(PAYLOADS[which])
    for _ in range(data.draw(st.integers(1, 3))):
        at = data.draw(st.integers(0, len(payload)))
        edit = data.draw(st.sampled_from(("flip", "insert", "delete", "truncate")))
        if edit == "flip" and at < len(payload):
            payload[at] = data.draw(st.integers(0, 255))
        elif edit == "insert":
            token = data.draw(st.sampled_from([b",", b":", b'"', b"{", b"}", b"[", b"]", b"0", b"-", b"e9", b"NaN",
                                               b'"t":', b'"x":1e400,', b" ", b"\\", b"\x00", b"\xc3\xa9"]))
            payload[at:at] = token
        elif edit == "delete" and at < len(payload):
            del payload[at]
        elif edit == "truncate":
            del payload[at:]
    assert_same(bytes(payload), which)


json_scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6)
json_values = st.recursive(json_scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c,
                                                                                              max_size=3),
                           max_leaves=8)




@FUZZ
@given(data=st.data(), which=st.sampled_from(sorted(PAYLOADS)))
def test_fuzz_edited_values_give_the_same_outcome_either_way(data, which):
    """A value of the message replaced (any JSON value, non-finite included), written compactly as
    msgspec writes (so the edit often stays in the codec's form and takes the fast path)."""
    obj = json.loads(PAYLOADS[which])
    path = data.draw(st.sampled_from(json_paths(obj)))
    target = obj
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = data.draw(json_values)
    payload = json.dumps(obj, separators=(",", ":"), allow_nan=True).encode("utf-8")
    assert_same(payload, which)
    try:  # the same edit in msgspec's spelling of numbers, when it has one
        respelled = codec._ENCODER.encode(obj)
    except (TypeError, ValueError, UnicodeEncodeError, OverflowError):
        return
    assert_same(respelled, which)


# ----------------------------------------------------------------------- the encoders' checks


@settings(max_examples=300, deadline=None)
@given(times=st.lists(st.floats(-1e6, 1e6) | st.sampled_from([0.0, -0.0, 1.0]), max_size=8))
def test_increasing_times_are_refused_at_the_first_step_that_does_not_increase(times):
    points = [codec.PointMsg(t=t, x=0.0, y=0.0, speed=0.0) for t in times]
    first_bad = next((i for i in range(1, len(times)) if not times[i] > times[i - 1]), None)
    if first_bad is None:
        codec._increasing(points, "trajectory")
        return
    with pytest.raises(MessageError) as err:
        codec._increasing(points, "trajectory")
    assert err.value.reason == "non_monotone" and err.value.detail.startswith(f"trajectory[{first_bad}].t:")


# --------------------------------------------------------------------------------- the heap


def test_freeze_heap_takes_what_is_alive_out_of_the_collectors_reach():
    alive = [object()]  # a tracked container
    assert gc.is_tracked(alive) and any(o is alive for o in gc.get_objects())
    try:
        assert freeze_heap() >= 1
        assert not any(o is alive for o in gc.get_objects())  # frozen: no collection walks it
        later = [object()]
        assert any(o is later for o in gc.get_objects())  # what comes after is collected as ever
    finally:
        gc.unfreeze()
