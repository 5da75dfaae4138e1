"""One `riskgame serve` process for several egos: real SUMO (`riskgame sim`) and real Zenoh on
loopback, the processes as a user runs them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from riskgame.service import keys
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, query_status


def cli(*args):
    return [sys.executable, "-m", "riskgame.service.cli", *args]


class Serve:
    """A `riskgame serve` child process; its output is kept in a file."""

    def __init__(self, tmp_path, name, *args):
        self.log = tmp_path / f"{name}.log"
        self._out = open(self.log, "w")
        self.proc = subprocess.Popen(cli("-v", "serve", *args), stdout=self._out, stderr=subprocess.STDOUT)

    @property
    def output(self) -> str:
        return self.log.read_text()

    def stop(self, sig=signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        rc = self.proc.wait(timeout=60)
        self._out.close()
        return rc


def highway_params(egos, humans):
    return ["--param", "ego_in_highway=true", "--param", f"ego_ids={json.dumps(egos)}",
            "--param", f"humans={humans}", "--param", "lanes=3"]


def run_sim(endpoint, log_dir, scenario, steps, *extra, timeout=600):
    res = subprocess.run(cli("sim", scenario, "--connect", endpoint, "--steps", str(steps), "--log", str(log_dir),
                             "--plan-timeout", "10", *extra), capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return json.loads((log_dir / "bridge_status.json").read_text())["counters"]


def lockstep_many(tmp_path, egos, humans, steps, lanes=3):
    """One `riskgame serve` for ``egos`` (2 planning processes) on a lock-step highway run: the
    bridge's counters, each ego's status, the service's exit status and output."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(listen=[endpoint])) as session, \
            LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
        serve = Serve(tmp_path, "serve", *(a for e in egos for a in ("--ego", e)), "--connect", endpoint,
                      "--scenario", "highway", "--lanes", str(lanes), "--theta-human", "0.5", "--workers", "2")
        try:
            for e in egos:
                assert alive.wait_alive(180.0, keys.planner_alive_key("default", e)), serve.output[-3000:]
            params = ["--param", "ego_in_highway=true", "--param", f"ego_ids={json.dumps(egos)}",
                      "--param", f"humans={humans}", "--param", f"lanes={lanes}"]
            bridge = run_sim(endpoint, tmp_path / "run", "highway", steps, "--wait-planners", "60", *params,
                             timeout=600 + 5 * steps)
            statuses = {s["id"]: s for s in query_status(session, keys.planner_status_wildcard("default"), 5.0)}
        finally:
            rc = serve.stop()
    return bridge, statuses, rc, serve.output


def check_every_step(bridge, statuses, egos, steps):
    assert bridge["fallback_steps_by_ego"] == {e: 0 for e in egos}, bridge["fallback_steps_by_ego"]
    assert bridge["plans_applied"] == len(egos) * (steps - 1)
    assert bridge["plan_timeouts"] == 0 and bridge["late_plans"] == 0 and bridge["rejected"] == {}
    assert sorted(statuses) == sorted(egos)
    for e, st in statuses.items():
        c = st["counters"]
        assert st["config"]["ego"] == e and st["config"]["service"] == {"mode": "processes", "planners": 2}
        assert c["plans"] == steps - 1 and c["ego_absent"] == 1 and c["rejected"] == {}, (e, c)
        assert c["superseded"] == 0 and c["plan_failed"] == 0, (e, c)
    assert bridge["plans_received"] == sum(s["counters"]["plans"] for s in statuses.values())


@pytest.mark.slow
def test_ten_egos_among_100_humans_in_one_service_each_get_a_plan_every_step(tmp_path):
    """The issue's load in lock-step: 10 egos, 100 humans, 4 lanes, 100 steps, one service."""
    egos, steps = [f"ego{k}" for k in range(10)], 100
    bridge, statuses, rc, out = lockstep_many(tmp_path, egos, 100, steps, lanes=4)
    assert rc == 0, out[-3000:]
    check_every_step(bridge, statuses, egos, steps)
    print(f"\nMULTI 10 egos x {steps} steps, 100 humans, one service: plan latency median "
          f"{bridge['plan_latency_ms_median']:.1f} ms, p99 {bridge['plan_latency_ms_p99']:.1f} ms")


def test_three_egos_in_one_service_each_get_a_plan_every_step_with_their_own_status_and_token(tmp_path):
    """3 egos, one `riskgame serve` (2 planning processes, one state subscription), 6 humans,
    40 lock-step highway steps: every ego is planned every step (from step 1, when it departs),
    nothing is dropped, and each ego answers its own status queryable and holds its own token."""
    egos, steps = ["ego", "ego2", "ego3"], 40
    bridge, statuses, rc, out = lockstep_many(tmp_path, egos, 6, steps)
    assert rc == 0, out[-3000:]
    check_every_step(bridge, statuses, egos, steps)
    assert out.count("planner for ego") == 3


def test_two_egos_of_the_merge_in_one_service_are_planned_every_step(tmp_path):
    """The merge scenario with `ego` and `ego2` in one service, 60 lock-step steps."""
    egos, steps = ["ego", "ego2"], 60
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(listen=[endpoint])) as session:
        serve = Serve(tmp_path, "serve", "--ego", "ego", "--ego", "ego2", "--connect", endpoint)
        try:
            bridge = run_sim(endpoint, tmp_path / "run", "merge", steps, "--wait-planners", "180",
                             "--param", 'ego_ids=["ego","ego2"]')
            statuses = {s["id"]: s["counters"] for s in query_status(session, keys.planner_status_wildcard("default"),
                                                                      5.0)}
        finally:
            rc = serve.stop()
    assert rc == 0, serve.output[-3000:]
    assert bridge["fallback_steps_by_ego"] == {"ego": 0, "ego2": 0} and bridge["plan_timeouts"] == 0, bridge
    assert sorted(statuses) == egos
    for e, c in statuses.items():
        assert c["plans"] == c["states"] == steps - c["ego_absent"] and c["superseded"] == 0, (e, c)
    assert bridge["plans_applied"] == sum(c["plans"] for c in statuses.values())


def test_killing_a_multi_ego_service_makes_the_bridge_fall_back_for_all_its_egos(tmp_path):
    """The merge scenario with two egos in one service, real time at 2x: kill -9 the service
    mid-run; both tokens go, and the bridge drives both egos by SUMO for the rest of the run."""
    egos = ["ego", "ego2"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(listen=[endpoint])) as session, \
            LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
        serve = Serve(tmp_path, "serve", "--ego", "ego", "--ego", "ego2", "--connect", endpoint, "--theta-human", "0")
        try:
            for e in egos:
                assert alive.wait_alive(180.0, keys.planner_alive_key("default", e)), serve.output[-3000:]
            log_dir = tmp_path / "run"
            sim = subprocess.Popen(cli("sim", "merge", "--connect", endpoint, "--realtime", "--rate", "2",
                                       "--steps", "200", "--log", str(log_dir), "--param", 'ego_ids=["ego","ego2"]'),
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            received = []
            sub = session.declare_subscriber(keys.plan_wildcard("default"),
                                             lambda s: received.append(keys.ego_of_key(s.key_expr)))
            deadline = time.monotonic() + 60
            while min(received.count(e) for e in egos) < 20 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert min(received.count(e) for e in egos) >= 20, received
            serve.stop(signal.SIGKILL)
            for e in egos:
                assert alive.wait_gone(15.0, keys.planner_alive_key("default", e))
            n_at_kill = len(received)
            out, _ = sim.communicate(timeout=120)
            sub.undeclare()
        finally:
            serve.stop()
    assert sim.returncode == 0, out[-3000:]
    assert len(received) == n_at_kill  # nobody plans after the kill
    bridge = json.loads((log_dir / "bridge_status.json").read_text())["counters"]
    for e in egos:  # each was planned before the kill and driven by SUMO after it
        assert 20 <= bridge["fallback_steps_by_ego"][e] < 200 - 20, bridge["fallback_steps_by_ego"]


def test_all_egos_serves_the_egos_nobody_serves_and_leaves_the_others(tmp_path):
    """`--all-egos` beside a single-ego planner for `ego`: it serves ego2 and ego3, found in the
    states, says in one INFO line that `ego` is served elsewhere, and every ego is planned."""
    egos, steps = ["ego", "ego2", "ego3"], 30
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(listen=[endpoint])) as session, \
            LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
        common = ("--connect", endpoint, "--scenario", "highway", "--lanes", "3", "--theta-human", "0.5")
        single = Serve(tmp_path, "single", "--ego", "ego", *common)
        multi = Serve(tmp_path, "multi", "--all-egos", "--workers", "1", *common)
        try:
            assert alive.wait_alive(180.0, keys.planner_alive_key("default", "ego")), single.output[-3000:]
            deadline = time.monotonic() + 180
            while "planning processes ready" not in multi.output and time.monotonic() < deadline:
                time.sleep(0.2)
            bridge = run_sim(endpoint, tmp_path / "run", "highway", steps, *highway_params(egos, 4))
            statuses = {s["id"]: s for s in query_status(session, keys.planner_status_wildcard("default"), 5.0)}
        finally:
            rc_multi, rc_single = multi.stop(), single.stop()
    assert rc_multi == 0 and rc_single == 0, multi.output[-3000:]
    out = multi.output
    assert out.count("another planner holds riskgame/default/planner/ego/alive; not served here") == 1, out[-3000:]
    assert "ego ego2 appeared at step 1" in out and "ego ego3 appeared at step 1" in out, out[-3000:]
    assert sorted(statuses) == egos
    assert statuses["ego"]["config"].get("service") is None  # the single-ego planner's
    # `ego` is planned every step; ego2 and ego3 from the state that shows them first (step 1, when
    # they depart), but the bridge waits for them only once it sees their tokens, declared then:
    # until that arrives (a step or two in lock-step) states may pass them by
    assert statuses["ego"]["counters"]["plans"] == steps - 1
    assert bridge["fallback_steps_by_ego"]["ego"] == 0
    for e in ("ego2", "ego3"):
        c = statuses[e]["counters"]
        assert steps - 4 <= c["plans"] <= steps - 1 and c["rejected"] == {} and c["plan_failed"] == 0, (e, c)
        assert bridge["fallback_steps_by_ego"][e] <= 3, bridge["fallback_steps_by_ego"]
