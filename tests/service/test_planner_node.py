"""The planner service over a real Zenoh session on loopback (no SUMO): plans answer states,
bad input is dropped and counted by reason, the status queryable and liveliness token work."""

from __future__ import annotations

import queue
import threading
import time

import pytest
import zenoh

from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.service import keys
from riskgame.service.codec import decode_plan, encode_state
from riskgame.service.planner_node import PlannerService, ServiceConfig
from riskgame.service.zenoh_session import (LivelinessWatch, free_port, make_config, put_json, query_status)

ROAD = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=600.0, speed_limit=25.0)


def state(step, ego_x=400.0, world="default", ego_id="ego"):
    return WorldState(world, step, step * 0.1, 0.1, (
        VehicleState(ego_id, "ego", ego_x + 2.5 * step, -4.8, 25.0, 0.0),
        VehicleState("h1", "human", ego_x + 10 + 2.8 * step, -1.6, 28.0, 0.0)))


@pytest.fixture
def network(request):
    """A planner service in one peer session, a test client in another, over tcp loopback."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = getattr(request, "param", ServiceConfig())
    with zenoh.open(make_config(listen=[endpoint])) as s_planner, \
            zenoh.open(make_config(connect=[endpoint])) as s_client:
        with LivelinessWatch(s_client, keys.planner_alive_wildcard("default")) as alive:
            svc = PlannerService(s_planner, config, ROAD)
            stop = threading.Event()
            worker = threading.Thread(target=svc.run, args=(stop,), daemon=True)
            worker.start()
            assert alive.wait_alive(10.0, keys.planner_alive_key("default", "ego"))
            plans: queue.Queue = queue.Queue()
            sub = s_client.declare_subscriber(keys.plan_key("default", "ego"),
                                              lambda s: plans.put(decode_plan(s.payload.to_bytes())))
            pub = s_client.declare_publisher(keys.state_key("default"))
            yield svc, s_client, pub, plans
            stop.set()
            worker.join(5)
            sub.undeclare()
            svc.close()


def _publish_until_answered(pub, msg: bytes, plans, step, tries=50):
    """Publish (again) until the planner answers ``step``: the subscription may need a moment."""
    for _ in range(tries):
        put_json(pub, None, msg)
        try:
            p = plans.get(timeout=0.2)
        except queue.Empty:
            continue
        if p.step == step:
            return p
    raise AssertionError(f"no plan for step {step}")


def test_a_plan_answers_each_state(network):
    svc, _, pub, plans = network
    p = _publish_until_answered(pub, encode_state(state(1)), plans, 1)
    assert p.ego == "ego" and len(p.trajectory) == 30 and "h1" in p.humans and not p.solver.fallback
    for k in range(2, 6):
        put_json(pub, None, encode_state(state(k)))
        assert plans.get(timeout=5).step == k
    assert svc.counters["plans"] >= 5


def test_bad_states_are_dropped_and_counted_by_reason(network):
    svc, client, pub, plans = network
    _publish_until_answered(pub, encode_state(state(10)), plans, 10)
    # a slow first plan makes the helper publish step 10 again: those repeats count as out of
    # order already, so the bad messages below are counted against what was there before them
    time.sleep(0.5)
    [before] = query_status(client, keys.planner_status_key("default", "ego"))
    base = before["counters"]["rejected"]
    put_json(pub, None, b"{not json")
    put_json(pub, None, encode_state(state(5)))  # out of order
    put_json(pub, None, encode_state(state(11, world="other")))
    put_json(pub, None, encode_state(state(12, ego_id="car7")))  # our ego is missing
    put_json(pub, None, encode_state(state(13)))  # and the service keeps going
    assert plans.get(timeout=5).step == 13
    [status] = query_status(client, keys.planner_status_key("default", "ego"))
    rejected = {k: v - base.get(k, 0) for k, v in status["counters"]["rejected"].items() if v - base.get(k, 0)}
    assert rejected == {"not_json": 1, "out_of_order": 1, "wrong_world": 1, "unknown_ego": 1}, rejected
    assert status["role"] == "planner" and status["counters"]["plans"] >= 2


def test_a_new_run_at_step_zero_is_accepted(network):
    _, _, pub, plans = network
    _publish_until_answered(pub, encode_state(state(50)), plans, 50)
    put_json(pub, None, encode_state(state(0)))
    assert plans.get(timeout=5).step == 0


@pytest.mark.parametrize("network", [ServiceConfig(verify_every=1)], indirect=True)
def test_the_casadi_cross_check_of_a_plan_is_published(network):
    """The plan's final LQ approximation, solved by Riccati and checked by IPOPT best responses."""
    from riskgame.service.codec import decode_verify

    svc, client, pub, plans = network
    reports: queue.Queue = queue.Queue()
    sub = client.declare_subscriber(keys.verify_key("default", "ego"),
                                    lambda s: reports.put(decode_verify(s.payload.to_bytes())))
    _publish_until_answered(pub, encode_state(state(1)), plans, 1)
    rep = reports.get(timeout=120)
    sub.undeclare()
    assert rep.ego == "ego" and rep.step == 1 and len(rep.nash_gap) == 2
    assert rep.max_abs_gain_diff < 1e-6 and rep.max_abs_traj_diff_m < 1e-6
    assert max(rep.nash_gap) < 1e-6 and rep.ms > 0


def test_a_restarted_bridge_whose_step_zero_lacks_the_ego_starts_a_new_run(network):
    """Regression (found by the bridge-restart fault test in tests/deploy): a new bridge's step 0
    comes before its ego departs; it used to be dropped as unknown_ego before the order check,
    so every later step was out_of_order and the planner never planned for the new run."""
    svc, _, pub, plans = network
    _publish_until_answered(pub, encode_state(state(50)), plans, 50)
    no_ego = WorldState("default", 0, 0.0, 0.1, (VehicleState("h1", "human", 400.0, -1.6, 28.0, 0.0),))
    put_json(pub, None, encode_state(no_ego))
    put_json(pub, None, encode_state(state(1)))
    assert plans.get(timeout=5).step == 1
    assert svc.rejects.snapshot() == {}  # an ego not departed yet is expected, not a rejection
    assert svc.status()["counters"]["ego_absent"] == 1


def test_an_ego_not_in_the_world_yet_is_one_info_line_and_a_counter_not_a_rejection(network, caplog):
    """Issue 15: every start of a planner used to log a WARNING "rejected message ... unknown_ego"
    because the ego had not departed yet. Now: one INFO line per run and the counter ego_absent;
    an ego that vanishes after it was seen is still a rejection (unknown_ego), so the counters
    tell the cases apart."""
    import logging

    svc, _, pub, plans = network
    _publish_until_answered(pub, encode_state(state(1)), plans, 1)  # the subscription is up

    def humans_only(step):
        return WorldState("default", step, step * 0.1, 0.1, (VehicleState("h1", "human", 400.0 + step, -1.6, 28.0, 0.0),))

    with caplog.at_level(logging.INFO, logger="riskgame.service.planner_node"):
        for k in range(0, 6):  # a new run (step 0) whose ego departs at step 6
            put_json(pub, None, encode_state(humans_only(k)))
        put_json(pub, None, encode_state(state(6)))
        while plans.get(timeout=5).step < 6:
            pass
    absent = [r for r in caplog.records if "not in the world yet" in r.getMessage()]
    assert len(absent) == 1 and absent[0].levelno == logging.INFO, [r.getMessage() for r in caplog.records]
    c = svc.status()["counters"]
    assert c["ego_absent"] == 6 and c["rejected"] == {}, c
    put_json(pub, None, encode_state(humans_only(7)))  # the ego has gone: a fault, not a late departure
    put_json(pub, None, encode_state(state(8)))
    while plans.get(timeout=5).step < 8:
        pass
    c = svc.status()["counters"]
    assert c["ego_absent"] == 6 and c["rejected"] == {"unknown_ego": 1}, c


def test_one_state_far_ahead_cannot_make_the_run_out_of_order(network):
    """A single well-formed state a million steps ahead (time consistent with it) used to become
    the last step: every later state of the run was out_of_order. Now it is held back
    (step_jump) and the run goes on; a jump that the next state confirms is taken (the stream
    really moved on, e.g. after a long network outage)."""
    svc, _, pub, plans = network
    _publish_until_answered(pub, encode_state(state(10)), plans, 10)
    far = WorldState("default", 10**6, 10**6 * 0.1, 0.1, state(11).vehicles)
    put_json(pub, None, encode_state(far))
    for k in (11, 12):
        put_json(pub, None, encode_state(state(k)))
        assert plans.get(timeout=5).step == k
    assert svc.rejects.snapshot() == {"step_jump": 1}
    put_json(pub, None, encode_state(state(500)))  # an outage: held back once...
    put_json(pub, None, encode_state(state(501)))  # ...and taken when the next state follows it
    assert plans.get(timeout=5).step == 501
    assert svc.rejects.snapshot() == {"step_jump": 2}


def test_a_failing_estimator_costs_the_humans_their_theta_not_the_ego_its_plan(live_planner):
    """Issue 18, fault isolation in the service: a theta source that raises (a broken reader, a
    numerical error) gives every human the neutral theta with the reason in the plan's humans
    entry and counts estimate_failures; the plan is computed and sent, nothing is rejected."""
    class Broken:
        def __call__(self, history, human_ids):
            raise ValueError("Encountering floating point overflow")

    with live_planner(ROAD, Broken(), first_state=state(1)) as net:
        put_json(net["pub"], None, encode_state(state(2)))
        plan = net["plans"].get(timeout=5)
        while plan.step < 2:
            plan = net["plans"].get(timeout=5)
        c = net["svc"].status()["counters"]
    assert not plan.solver.fallback and plan.trajectory
    assert plan.humans["h1"].theta == 0.0
    assert plan.humans["h1"].cls == "neutral (theta source failed: ValueError: Encountering floating point overflow)"
    assert c["estimate_failures"] >= 2 and c["plan_failed"] == 0 and c["rejected"] == {}


def test_shield_interventions_are_in_the_plan_and_counted_in_the_status(network):
    """A leader braking hard 15 m ahead in the ego's lane: the plan sent is the RSS response."""
    svc, client, pub, plans = network
    _publish_until_answered(pub, encode_state(state(1)), plans, 1)
    before = svc.counters["shield_interventions"]
    danger = WorldState("default", 2, 0.2, 0.1, (
        VehicleState("ego", "ego", 400.0, -1.6, 25.0, 0.0),
        VehicleState("h1", "human", 420.0, -1.6, 25.0, 0.0, accel=-6.0)))
    put_json(pub, None, encode_state(danger))
    p = plans.get(timeout=5)
    assert p.step == 2 and p.shield.intervened and p.shield.against == "h1" and p.shield.decel >= 4.5
    [status] = query_status(client, keys.planner_status_key("default", "ego"))
    assert status["counters"]["shield_interventions"] == before + 1
    assert status["counters"]["shield_unresolved"] == 0
    shield = status["config"]["planner"]["shield"]
    assert shield["enabled"] and shield["rho_ego_s"] == 0.5 and shield["others"]["b_max"] == 4.5


def test_plan_for_keeps_the_outcome_for_the_caller_and_sends_its_plan_bit_for_bit():
    """``plan_for(..., keep=)``: the outcome is handed over (to be freed once the plan is out) and
    the payload is exactly its plan's encoding; without ``keep`` the same plan (but its wall time)."""
    import json

    from riskgame.models.scene import VehicleState, WorldState
    from riskgame.planner.core import PlannerConfig
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.loop import PlannerLoop
    from riskgame.service.codec import encode_plan
    from riskgame.service.planner_node import plan_for
    from riskgame.sumo_scenarios.roads import road_for_scenario

    def loop():
        return PlannerLoop("ego", road_for_scenario("merge"), PlannerConfig(target_lane=0, theta_ego=1.0),
                           FixedTheta(-1.0))

    state = WorldState("w", 3, 0.3, 0.1, (VehicleState("ego", "ego", 450.0, -4.8, 20.0, 0.0),
                                          VehicleState("h0", "human", 458.0, -1.6, 22.0, 0.0)))
    kept: list = []
    res = plan_for(loop(), "w", state, reset=False, check=False, keep=kept)
    [out] = kept
    assert res.payload == encode_plan(out.plan) and not res.fallback
    again = json.loads(plan_for(loop(), "w", state, reset=False, check=False).payload)
    first = json.loads(res.payload)
    for msg in (again, first):
        msg["solver"].pop("solve_ms")  # a wall time
    assert again == first
