"""Fuzzing at the service level: random and malformed payloads published over real Zenoh to a
running planner service (state key) and a running bridge (plan keys).

The codec's own fuzzing is in test_codec.py; here each payload goes through the whole path
(zenoh subscriber -> decoder -> the node's checks -> planning or SUMO), and after each one the
test waits until the node has accounted for it: accepted, or rejected and counted by reason.
Nothing may crash, and the node must still work afterwards.
"""

from __future__ import annotations

import copy
import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.service import keys
from riskgame.service.codec import REASONS, decode_plan, decode_state, encode_plan, encode_state
from riskgame.service.planner_node import PlannerService, ServiceConfig
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, put_json, query_status

from service_samples import make_plan, json_paths

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=600.0, speed_limit=25.0)
TIMEOUT = 10.0
# reasons the nodes add to the codec's: their own checks and the subscription's safety net
NODE_REASONS = {"wrong_world", "unknown_ego", "out_of_order", "step_jump", "wrong_ego", "bad_id", "handler_error"}
SERVICE_FUZZ = settings(max_examples=150, deadline=None, derandomize=False,
                        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                               HealthCheck.data_too_large])

json_scalars = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=12)
                | st.sampled_from(["a/b", "*", "@x", "", " ", "ego", "default", "NaN"]))
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


def _dump(obj) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()  # NaN and Infinity literals on purpose




INDEX = st.integers(0, 2**32)  # an index into a sequence not known yet (taken modulo its length)
HOSTILE = st.sampled_from([1e300, -1e300, 1e-300, 0.0, -0.0, 1e9, -1e9, 5e-324])

# A recipe does not depend on the message it is applied to (its step changes from one example to
# the next), so hypothesis can replay and shrink it: indices are taken modulo the lengths.
recipes = st.one_of(
    st.tuples(st.just("bytes"), st.binary(max_size=512)),
    st.tuples(st.just("json"), json_values),
    st.tuples(st.just("mutated"), st.lists(st.tuples(INDEX, st.booleans(), json_values), min_size=1, max_size=3)),
    st.tuples(st.just("truncated"), INDEX),
    st.tuples(st.just("flipped"), st.tuples(INDEX, st.integers(0, 255))),
    st.tuples(st.just("hostile"), st.lists(st.tuples(INDEX, HOSTILE), min_size=1, max_size=4)),
)


def realize(recipe, valid: dict) -> bytes:
    """The payload a recipe makes from a valid message: garbage, JSON of any shape, a mutated,
    truncated or bit-flipped valid message, or a valid one with hostile (finite) numbers."""
    kind, arg = recipe
    raw = _dump(valid)
    if kind == "bytes":
        return arg
    if kind == "json":
        return _dump(arg)
    if kind == "truncated":
        return raw[:arg % len(raw)]
    if kind == "flipped":
        b = bytearray(raw)
        b[arg[0] % len(b)] = arg[1]
        return bytes(b)
    obj = copy.deepcopy(valid)
    if kind == "mutated":
        for index, drop, value in arg:
            paths = json_paths(obj)
            if not paths:
                break
            path = paths[index % len(paths)]
            if drop:
                del _get(obj, path[:-1])[path[-1]]
            else:
                _set(obj, path, value)
        return _dump(obj)
    floats = [p for p in json_paths(obj) if type(_get(obj, p)) is float]
    for index, value in arg:
        _set(obj, floats[index % len(floats)], value)
    return _dump(obj)


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def _set(obj, path, value):
    _get(obj, path[:-1])[path[-1]] = value


def _wait(predicate, timeout=TIMEOUT, what="condition"):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.002)


# ------------------------------------------------------------------------------- the planner


def _state(step, world="default"):
    return WorldState(world, step, step * 0.1, 0.1, (
        VehicleState("ego", "ego", 400.0 + 2.5 * step, -4.8, 25.0, 0.0),
        VehicleState("h1", "human", 410.0 + 2.8 * step, -1.6, 28.0, 0.0)))


@pytest.fixture(scope="module")
def planner_network():
    """A PlannerService planning on its own thread in one peer session; a client in another."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(listen=[endpoint])) as s_planner, zenoh.open(make_config(connect=[endpoint])) as client:
        with LivelinessWatch(client, keys.planner_alive_wildcard("default")) as alive:
            svc = PlannerService(s_planner, ServiceConfig(), ROAD)
            stop = threading.Event()
            worker = threading.Thread(target=svc.run, args=(stop,), daemon=True)
            worker.start()
            assert alive.wait_alive(TIMEOUT, keys.planner_alive_key("default", "ego"))
            plans: queue.Queue = queue.Queue()
            sub = client.declare_subscriber(keys.plan_key("default", "ego"),
                                            lambda s: plans.put(decode_plan(s.payload.to_bytes())))
            pub = client.declare_publisher(keys.state_key("default"), congestion_control=zenoh.CongestionControl.BLOCK)
            # the subscription is up once a plan answers a state
            for _ in range(100):
                put_json(pub, None, encode_state(_state(1)))
                try:
                    plans.get(timeout=0.1)
                    break
                except queue.Empty:
                    pass
            yield {"svc": svc, "client": client, "pub": pub, "plans": plans, "worker": worker, "sent": [1]}
            stop.set()
            worker.join(5)
            sub.undeclare()
            svc.close()


def _planner_accounted(svc) -> int:
    with svc._lock:
        states = svc.counters["states"] + svc.counters["ego_absent"]
    return states + svc.rejects.total


@SERVICE_FUZZ
@given(recipe=recipes)
def test_random_payloads_on_the_state_key_never_stop_a_running_planner_and_each_is_counted(planner_network, recipe):
    """Each payload published on riskgame/default/state (built from a valid state of the next
    step, so that well-formed ones are planned) is either taken for planning or counted as
    rejected under one reason; the planning thread survives whatever it was given."""
    net = planner_network
    svc = net["svc"]
    net["sent"][0] += 1
    kind, payload = recipe[0], realize(recipe, json.loads(encode_state(_state(net["sent"][0]))))
    before = _planner_accounted(svc)
    put_json(net["pub"], None, payload)
    _wait(lambda: _planner_accounted(svc) == before + 1, what=f"the planner to account for a {kind} payload")
    assert net["worker"].is_alive(), "the planning thread died"
    assert set(svc.rejects.snapshot()) <= set(REASONS) | NODE_REASONS


def test_a_state_the_planner_cannot_plan_for_is_refused_and_the_service_goes_on(planner_network):
    """Regression found by the fuzzing above: a well-formed state at time 1e300 made the plan's
    times equal (1e300 + 0.1 == 1e300), encode_plan refused it, and the exception ended the
    planning thread (the process stayed up, holding its liveliness token, planning nothing).
    Then it was counted as plan_failed; now it never reaches the planner: its time is not
    step * dt, so it is rejected as implausible, and the next state is planned."""
    net = planner_network
    svc, plans = net["svc"], net["plans"]
    failed, implausible = svc.counters["plan_failed"], svc.rejects.snapshot().get("implausible", 0)
    # steps right after the last one taken (the fuzzing above consumed step numbers; a state more
    # than max_step_gap ahead would first be held back as a step_jump)
    with svc._lock:
        last = svc._last_step
    bad = _state(last + 1)
    net["sent"][0] = last + 2
    bad = WorldState(bad.world, bad.step, 1e300, bad.dt, bad.vehicles)
    put_json(net["pub"], None, encode_state(bad))
    _wait(lambda: svc.rejects.snapshot().get("implausible", 0) == implausible + 1, what="the rejection")
    put_json(net["pub"], None, encode_state(_state(net["sent"][0])))
    try:
        plan = plans.get(timeout=TIMEOUT)
        while plan.step < net["sent"][0]:  # a plan for an earlier state may still be on its way
            plan = plans.get(timeout=TIMEOUT)
    except queue.Empty:
        raise AssertionError(f"no plan for step {net['sent'][0]}: last step {svc._last_step}, "
                             f"{svc.status()['counters']}") from None
    assert plan.step == net["sent"][0] and net["worker"].is_alive()
    assert svc.counters["plan_failed"] == failed


def test_after_the_state_fuzzing_the_planner_still_plans_and_its_status_counts_every_rejection(planner_network):
    """Runs after the fuzzing above (same module fixture): a new run (step 0, then 1) is planned
    at once, and the status queryable reports the rejections by reason, adding up."""
    net = planner_network
    svc, plans = net["svc"], net["plans"]
    while not plans.empty():
        plans.get()
    for step in (0, 1):
        put_json(net["pub"], None, encode_state(_state(step)))
        deadline = time.monotonic() + TIMEOUT
        while True:
            plan = plans.get(timeout=max(0.01, deadline - time.monotonic()))
            if plan.step == step:
                break
        assert not plan.solver.fallback or plan.solver.reason
    [status] = query_status(net["client"], keys.planner_status_key("default", "ego"))
    rejected = status["counters"]["rejected"]
    assert sum(rejected.values()) == svc.rejects.total > 0
    assert "handler_error" not in rejected, rejected
    assert net["worker"].is_alive()


# -------------------------------------------------------------------------------- the bridge


@pytest.fixture(scope="module")
def bridge_network(tmp_path_factory):
    """A real `riskgame sim merge` process (real time, no planner: SUMO drives) and a client."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_dir = tmp_path_factory.mktemp("fuzz-bridge")
    with open(log_dir / "sim.out", "w") as out:
        sim = subprocess.Popen([sys.executable, "-m", "riskgame.service.cli", "sim", "merge", "--listen", endpoint,
                                "--realtime", "--rate", "1", "--steps", "3000", "--log", str(log_dir)],
                               stdout=out, stderr=subprocess.STDOUT)
    try:
        with zenoh.open(make_config(connect=[endpoint])) as client:
            with LivelinessWatch(client, keys.bridge_alive_key("default")) as alive:
                assert alive.wait_alive(60.0), "the bridge did not come up"
            pubs = {e: client.declare_publisher(keys.plan_key("default", e)) for e in ("ego", "h0", "nobody")}
            net = {"client": client, "pubs": pubs, "sim": sim, "log_dir": log_dir}
            # the bridge's plan subscription is up once a valid plan is counted
            for _ in range(100):
                put_json(pubs["ego"], None, _dump(_plan_for(0)))
                if _bridge_accounted(net) > 0:
                    break
                time.sleep(0.05)
            yield net
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=60)


def _bridge_status(net) -> dict:
    [status] = query_status(net["client"], keys.bridge_status_key("default"), timeout=5.0)
    return status["counters"]


def _bridge_accounted(net) -> int:
    c = _bridge_status(net)
    return c["plans_received"] + c["late_plans"] + sum(c["rejected"].values())


def _plan_for(step: int) -> dict:
    """A valid plan for ego answering ``step``: the bridge applies it at the next step."""
    base = make_plan()
    t0 = step * 0.1
    traj = [{"t": t0 + 0.1 * k, "x": 30.0 + 2.0 * k, "y": -8.0, "speed": 20.0, "heading": 0.0, "accel": 0.0}
            for k in range(1, 31)]
    obj = json.loads(encode_plan(base))
    obj.update(step=step, time=t0, trajectory=traj)
    return obj


@SERVICE_FUZZ
@given(recipe=recipes, ego=st.sampled_from(["ego", "ego", "h0", "nobody"]))
def test_random_payloads_on_plan_keys_never_stop_a_running_bridge_and_each_is_counted(bridge_network, recipe, ego):
    """Each payload on riskgame/default/plan/<ego> (the driven ego, a human's id, an unknown id),
    built from a valid plan answering the bridge's current step (so well-formed ones are applied
    to SUMO, hostile numbers included), is taken by the bridge or counted as rejected under one
    reason; the bridge process keeps stepping."""
    net = bridge_network
    step = _bridge_status(net)["steps"]
    kind, payload = recipe[0], realize(recipe, _plan_for(step))
    before = _bridge_accounted(net)
    put_json(net["pubs"][ego], None, payload)
    _wait(lambda: _bridge_accounted(net) == before + 1, what=f"the bridge to account for a {kind} payload")
    assert net["sim"].poll() is None, "the bridge process died"


def test_an_off_road_vehicle_is_a_valid_state():
    """Regression found by the plan fuzzing above: a hostile plan moved the ego off the road,
    the bridge reported it as SUMO does (edge "", lane_index -1, the bridge's documented
    convention), the codec refused lane_index -1 when encoding the next state, and the bridge
    process died. An off-road vehicle now round-trips."""
    ws = WorldState("default", 5, 0.5, 0.1, (VehicleState("ego", "ego", 1e9, -1e9, 0.0, 0.0, 0.0, "", -1, 0.0, 0.0),))
    assert decode_state(encode_state(ws)) == ws


def test_after_the_plan_fuzzing_the_bridge_still_steps_and_reports_every_rejection_by_reason(bridge_network):
    """Runs after the fuzzing above: the bridge process is alive and still stepping, its
    status reports the rejections by codec or node reason (no handler errors), and it stops
    cleanly on SIGTERM with its status file written."""
    net = bridge_network
    c0 = _bridge_status(net)
    _wait(lambda: _bridge_status(net)["steps"] > c0["steps"] + 3, what="the bridge to keep stepping")
    c = _bridge_status(net)
    assert set(c["rejected"]) <= set(REASONS) | NODE_REASONS and "handler_error" not in c["rejected"], c["rejected"]
    assert sum(c["rejected"].values()) > 0 and c["plans_received"] > 0
    assert c["plans_applied"] > 0  # fuzzed plans reached SUMO and drove the ego
    sim = net["sim"]
    sim.send_signal(signal.SIGTERM)
    assert sim.wait(timeout=60) == 0, (net["log_dir"] / "sim.out").read_text()
    status = json.loads((net["log_dir"] / "bridge_status.json").read_text())
    assert status["counters"]["steps"] >= c["steps"]
    assert not math.isnan(status["counters"]["sim_time"])


# ---------------------------------------------------- valid states among hostile ones (issue 18)

MERGE = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0,
                  ramp_shape=((200.0, -36.8), (360.0, -6.4), (401.48, -4.8)), ramp_speed_limit=20.0)
VALID_STATES = 60


def _scene(step: int, ego: bool = True) -> WorldState:
    """The merge at ``step``: the ego on the acceleration lane, four humans on the highway."""
    vs = [VehicleState(f"h{i}", "human", 360.0 + 25.0 * i + 26.0 * 0.1 * step, (-1.6, 1.6)[i % 2], 26.0, 0.0,
                       0.0, "main1", i % 2, 100.0, 0.0, 4.5, 1.8) for i in range(4)]
    if ego:
        vs.insert(0, VehicleState("ego", "ego", 400.0 + 2.4 * step, -4.8, 24.0, 0.0, 0.0, "acc", 0, 10.0, 0.0))
    return WorldState("default", step, step * 0.1, 0.1, tuple(vs))


def _obj(step: int) -> dict:
    return json.loads(encode_state(_scene(step)))


def _with(step: int, path: tuple, value) -> bytes:
    obj = _obj(step)
    _set(obj, path, value)
    return _dump(obj)


def _flood(step: int, extra: int = 3000) -> bytes:
    obj = _obj(step)
    base = obj["vehicles"][1]
    obj["vehicles"] += [{**base, "id": f"flood{i}", "x": 10.0 + 5.0 * i} for i in range(extra)]
    return _dump(obj)


def _duplicate_key(step: int) -> bytes:
    raw = encode_state(_scene(step))
    return raw.replace(b'"world":"default"', b'"world":"default","world":"default"', 1)


# (expected reason, payload made from the valid state of the step about to be sent); each would,
# if it were accepted, take that step and make the valid state after it out of order
HOSTILE = [
    ("not_json", lambda k: b"\xff\x00 not json at all"),
    ("not_json", lambda k: encode_state(_scene(k))[:57]),
    ("bad_type", lambda k: b"[1, 2, 3]"),
    ("bad_type", lambda k: _with(k, ("step",), str(k))),
    ("bad_type", lambda k: _with(k, ("vehicles", 1, "x"), "410.0")),
    ("bad_type", lambda k: _with(k, ("vehicles", 2, "speed"), True)),
    ("bad_type", lambda k: _with(k, ("vehicles",), {"ego": {}})),
    ("non_finite", lambda k: _with(k, ("vehicles", 1, "y"), math.nan)),
    ("non_finite", lambda k: _with(k, ("vehicles", 3, "speed"), math.inf)),
    ("non_finite", lambda k: encode_state(_scene(k)).replace(b'"dt":0.1', b'"dt":1e400')),
    ("implausible", lambda k: _with(k, ("vehicles", 1, "y"), 1e308)),  # the number of issue 18
    ("implausible", lambda k: _with(k, ("vehicles", 2, "x"), -1e300)),
    ("implausible", lambda k: _with(k, ("vehicles", 1, "y"), 400.0)),  # off the road's extent
    ("implausible", lambda k: _with(k, ("vehicles", 0, "speed"), 1e9)),
    ("implausible", lambda k: _with(k, ("vehicles", 4, "accel"), -1e5)),
    ("implausible", lambda k: _with(k, ("vehicles", 3, "length"), 1e6)),
    ("implausible", lambda k: _with(k, ("vehicles", 3, "heading"), 1e308)),
    ("implausible", lambda k: _with(k, ("time",), 1e300)),
    ("implausible", lambda k: _with(k, ("time",), k * 0.1 + 50.0)),
    ("implausible", lambda k: _with(k, ("dt",), 1e-300)),
    ("implausible", _flood),
    ("duplicate_id", lambda k: _with(k, ("vehicles", 2, "id"), "h0")),
    ("duplicate_key", _duplicate_key),
    ("bad_id", lambda k: _with(k, ("vehicles", 1, "id"), "h/1")),
    ("bad_id", lambda k: _with(k, ("world",), "a*b")),
    ("bad_value", lambda k: _with(k, ("vehicles", 1, "role"), "robot")),
    ("bad_value", lambda k: _with(k, ("step",), -k)),
    ("bad_value", lambda k: _with(k, ("vehicles", 2, "length"), -4.5)),
    ("bad_value", lambda k: _with(k, ("dt",), 0.0)),
    ("bad_schema", lambda k: _with(k, ("schema",), "riskgame.state/2")),
    ("missing_field", lambda k: _dump({key: v for key, v in _obj(k).items() if key != "vehicles"})),
    ("too_large", lambda k: b"[" * 100_000),
    ("wrong_world", lambda k: _with(k, ("world",), "other")),
    ("step_jump", lambda k: _dump({**_obj(k), "step": k + 10**6, "time": (k + 10**6) * 0.1})),
    ("out_of_order", lambda k: _dump({**_obj(k), "step": k - 2, "time": (k - 2) * 0.1})),
]


def test_every_valid_state_among_hostile_ones_gets_a_finite_plan_in_time(live_planner):
    """Issue 18, live: a real PlannerService (CMetric thetas, as `riskgame serve` runs) on real
    Zenoh is sent 60 valid states of one run, each preceded by 1-4 hostile messages (wrong types,
    NaN and infinity, absurd finite values such as y = 1e308, a flood of 3,000 vehicles, duplicate
    ids and keys, bad key chunks, non-JSON, a step far ahead, an older step). Every valid state is
    answered by a finite plan within the bridge's lock-step wait for a plan (``plan_timeout_s``),
    every hostile message is rejected under the reason it was sent for, the counters add up to what
    was sent, and the planning thread never fails. Before: 12 of 60 got a plan."""
    from collections import Counter
    import random

    from riskgame.planner.cmetric_source import CMetricTheta
    from riskgame.planner.estimates import is_neutral_fallback
    from riskgame.service.bridge_node import PacingConfig

    budget = PacingConfig().plan_timeout_s
    rng = random.Random(18)
    with live_planner(MERGE, CMetricTheta.default(), first_state=_scene(1)) as net:
        svc, pub, plans = net["svc"], net["pub"], net["plans"]
        c0 = svc.status()["counters"]
        put_json(pub, None, encode_state(_scene(0, ego=False)))  # a new run: the ego departs at step 1
        sent: Counter = Counter()
        late, bad_plans, waits = [], [], []
        order = list(range(len(HOSTILE)))
        rng.shuffle(order)
        cursor = 0
        for k in range(1, VALID_STATES + 1):
            for _ in range(rng.randint(1, 4)):
                reason, make = HOSTILE[order[cursor % len(order)]]
                cursor += 1
                if reason == "out_of_order" and k < 3:
                    continue  # no older step of this run yet (step 0 would start a new run)
                put_json(pub, None, make(k))
                sent[reason] += 1
            t0 = time.monotonic()
            put_json(pub, None, encode_state(_scene(k)))
            try:
                plan = plans.get(timeout=30.0)
            except queue.Empty:
                counters = {key: svc.status()["counters"].get(key) for key in
                            ("states", "plans", "superseded", "ego_absent", "plan_failed")}
                raise AssertionError(f"no plan for the valid state of step {k}; rejected: "
                                     f"{svc.rejects.snapshot()}; counters {counters}; planning thread "
                                     f"alive: {net['worker'].is_alive()}") from None
            if isinstance(plan, Exception):
                raise plan
            waited = time.monotonic() - t0
            waits.append(waited)
            assert plan.step == k, (plan.step, k, svc.rejects.snapshot())
            if waited > budget:
                late.append((k, round(waited, 2)))
            pts = plan.trajectory
            if plan.solver.fallback or not all(math.isfinite(v) for p in pts for v in (p.t, p.x, p.y, p.speed)):
                bad_plans.append((k, plan.solver.reason))
        c = svc.status()["counters"]
        assert net["worker"].is_alive()
    print(f"\nFUZZ {VALID_STATES} valid states among {sum(sent.values())} hostile messages "
          f"({len(HOSTILE)} kinds): {c['plans'] - c0['plans']} planned; wait for a plan median "
          f"{sorted(waits)[len(waits) // 2] * 1e3:.0f} ms, max {max(waits) * 1e3:.0f} ms (budget {budget:g} s)")
    assert cursor >= len(HOSTILE), "every hostile kind was sent"
    assert not bad_plans, bad_plans
    assert not late, f"plans later than the bridge waits ({budget} s): {late}"
    delta = {key: c[key] - c0[key] for key in ("states", "plans", "fallback_plans", "plan_failed", "superseded",
                                               "ego_absent", "estimate_failures")}
    assert delta == {"states": VALID_STATES, "plans": VALID_STATES, "fallback_plans": 0, "plan_failed": 0,
                     "superseded": 0, "ego_absent": 1, "estimate_failures": 0}, delta
    assert c["rejected"] == dict(sent), (c["rejected"], dict(sent))
    # the CMetric estimates survived the hostile frames: the humans have scores, none failed
    assert any(e.cmetric is not None for e in plan.humans.values()), plan.humans
    assert not any(is_neutral_fallback(e) and "fail" in e.cls for e in plan.humans.values()), plan.humans
