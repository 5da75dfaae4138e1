"""The multi-ego planner service in this process (real Zenoh sessions over loopback, real pool
processes): per-ego answers from one subscription, per-ego refusals, a dying pool process."""

from __future__ import annotations

import os
import queue
import signal
import threading

import pytest
import zenoh

from riskgame.models.scene import VehicleState, WorldState
from riskgame.service import keys
from riskgame.service.codec import decode_plan, encode_state
from riskgame.service.planner_node import MultiPlannerService, MultiServiceConfig
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, put_json, query_status
from riskgame.sumo_scenarios.roads import road_for_scenario

ROAD = road_for_scenario("merge")


def state(step, egos=("ego", "ego2"), world="default"):
    cars = [VehicleState(e, "ego", 400.0 + 30 * k + 2.5 * step, -4.8, 25.0, 0.0) for k, e in enumerate(egos)]
    return WorldState(world, step, step * 0.1, 0.1,
                      (*cars, VehicleState("h1", "human", 410.0 + 2.8 * step, -1.6, 28.0, 0.0)))


@pytest.fixture
def pool(request):
    """A two-ego service with one pool process per ego, and a client session."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = getattr(request, "param", MultiServiceConfig(egos=("ego", "ego2"), workers=2))
    with zenoh.open(make_config(listen=[endpoint])) as s_planner, \
            zenoh.open(make_config(connect=[endpoint])) as s_client:
        with LivelinessWatch(s_client, keys.planner_alive_wildcard("default")) as alive:
            svc = MultiPlannerService(s_planner, config, ROAD)
            stop = threading.Event()
            runner = threading.Thread(target=svc.run, args=(stop,), daemon=True)
            runner.start()
            for e in config.egos:
                assert alive.wait_alive(10.0, keys.planner_alive_key("default", e))
            plans: queue.Queue = queue.Queue()
            sub = s_client.declare_subscriber(keys.plan_wildcard("default"),
                                              lambda s: plans.put(decode_plan(s.payload.to_bytes())))
            pub = s_client.declare_publisher(keys.state_key("default"))
            yield svc, s_client, pub, plans, alive
            stop.set()
            runner.join(5)
            sub.undeclare()
            svc.close()


def answers(pub, plans, st, egos, tries=50) -> dict:
    """Publish ``st`` (again, while the subscription settles) until every ego answered it."""
    got = {}
    for _ in range(tries):
        put_json(pub, None, encode_state(st))
        try:
            while set(got) != set(egos):
                p = plans.get(timeout=0.5)
                if p.step == st.step:
                    got[p.ego] = p
        except queue.Empty:
            continue
        return got
    raise AssertionError(f"step {st.step}: answers from {sorted(got)} only")


def test_each_ego_gets_its_own_plan_and_status_from_one_subscription(pool):
    svc, client, pub, plans, _ = pool
    first = answers(pub, plans, state(1), ("ego", "ego2"))
    assert {p.ego for p in first.values()} == {"ego", "ego2"}
    # each plan is its own ego's: its trajectory starts at that ego's position
    assert first["ego2"].trajectory[0].x - first["ego"].trajectory[0].x == pytest.approx(30.0, abs=3.0)
    for k in range(2, 6):
        put_json(pub, None, encode_state(state(k)))
        got = sorted((plans.get(timeout=10).ego, k) for _ in range(2))
        assert got == [("ego", k), ("ego2", k)]
    put_json(pub, None, b"{not json")
    put_json(pub, None, encode_state(state(6, egos=("ego",))))  # ego2 gone after it was seen
    assert plans.get(timeout=10).ego == "ego"
    statuses = {s["id"]: s for s in query_status(client, keys.planner_status_wildcard("default"), 5.0)}
    assert sorted(statuses) == ["ego", "ego2"]
    c, c2 = statuses["ego"]["counters"], statuses["ego2"]["counters"]
    assert c["plans"] == 6 and c2["plans"] == 5
    assert c["rejected"] == {"not_json": 1} and c2["rejected"] == {"not_json": 1, "unknown_ego": 1}
    assert statuses["ego2"]["config"]["service"] == {"mode": "processes", "planners": 2}


def test_a_dying_pool_process_withdraws_its_egos_tokens_and_the_others_go_on(pool):
    svc, client, pub, plans, alive = pool
    answers(pub, plans, state(1), ("ego", "ego2"))
    victim = next(p for k, p in enumerate(svc._planners) if "ego2" in svc._assigned[k])
    os.kill(victim._proc.pid, signal.SIGKILL)
    put_json(pub, None, encode_state(state(2)))  # the dispatcher finds the pipe closed
    assert alive.wait_gone(10.0, keys.planner_alive_key("default", "ego2"))
    assert keys.planner_alive_key("default", "ego") in alive.alive
    for k in range(3, 6):
        put_json(pub, None, encode_state(state(k)))
        p = plans.get(timeout=10)
        while p.step < k:
            p = plans.get(timeout=10)
        assert (p.ego, p.step) == ("ego", k)
    assert svc.egos == ["ego"]


def test_settings_are_checked():
    with pytest.raises(ValueError, match="egos or all_egos"):
        MultiServiceConfig()
    with pytest.raises(ValueError, match="egos given twice: a"):
        MultiServiceConfig(egos=("a", "b", "a"))


@pytest.mark.slow  # about 30 s: IPOPT
@pytest.mark.parametrize("pool", [MultiServiceConfig(egos=("ego", "ego2"), workers=1, verify_every=1)], indirect=True)
def test_cross_checks_of_every_ego_are_published_on_its_own_key(pool):
    """One CasADi check at a time for the process: each ego's reports come on its own key, named
    for it, ``ok`` or ``skipped`` (busy with the other ego's)."""
    from riskgame.service.codec import decode_verify

    svc, client, pub, plans, _ = pool
    reports: queue.Queue = queue.Queue()
    def on_report(sample):
        reports.put((keys.ego_of_key(sample.key_expr), decode_verify(sample.payload.to_bytes())))

    sub = client.declare_subscriber("riskgame/default/verify/*", on_report)
    answers(pub, plans, state(1), ("ego", "ego2"))
    seen: dict[str, set] = {"ego": set(), "ego2": set()}
    k = 2
    while not all("ok" in v for v in seen.values()) and k < 200:
        put_json(pub, None, encode_state(state(k)))
        try:
            while True:
                ego, rep = reports.get(timeout=0.3)
                assert rep.ego == ego
                seen[ego].add(rep.status)
        except queue.Empty:
            pass
        k += 1
    sub.undeclare()
    assert all("ok" in v and v <= {"ok", "skipped"} for v in seen.values()), seen


@pytest.mark.parametrize("args, message", [
    (["--ego", "a", "--ego", "b", "--ego", "a"], "egos given twice: a"),
    (["--ego", "a/b", "--ego", "c"], "invalid ego 'a/b': contains '/'"),
    (["--ego", "a", "--ego", "b", "--workers", "-1"], "--workers must be >= 0"),
])
def test_serve_refuses_bad_ego_lists_in_one_line(args, message):
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "riskgame.service.cli", "serve", *args, "--listen",
                          "tcp/127.0.0.1:0"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("riskgame serve: error: ") and message in last, res.stderr
