"""A real ``riskgame serve`` stopped by SIGTERM or SIGINT while its cross-check runs, with a remote
subscriber connected over tcp loopback: the service exits 0 every time, without a crash, and the
subscriber hears about the attempt (its result, or ``failed: cancelled``)."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from riskgame.models.scene import VehicleState, WorldState
from riskgame.service import keys
from riskgame.service.codec import decode_plan, decode_verify, encode_state
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, put_json

CRASH_MARKS = ("Traceback", "pure virtual", "Segmentation", "core dumped", "Fatal Python error", "Aborted")


def merge_state(step: int) -> WorldState:
    """The merge road's ramp and lane 0 (riskgame serve --scenario merge): a game of two players."""
    return WorldState("default", step, step * 0.1, 0.1, (
        VehicleState("ego", "ego", 420.0 + 2.5 * step, -4.8, 22.0, 0.0),
        VehicleState("h1", "human", 430.0 + 2.8 * step, -1.6, 25.0, 0.0)))


def stop_mid_check(sig: int, delay_s: float) -> tuple[int, str, list]:
    """Start ``riskgame serve --verify-every 1``, get one plan (its check starts), go on sending a
    state every 0.1 s for ``delay_s`` (every plan asks for a check: one runs, one waits, the rest
    are skipped busy), send ``sig``; returns (exit code, stderr, every verify report heard)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    serve = [sys.executable, "-m", "riskgame.service.cli", "serve", "--listen", endpoint, "--verify-every", "1",
             "--theta-human", "0.5", "--theta-ego", "0.5"]
    proc = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    reports: queue.Queue = queue.Queue()
    plans: queue.Queue = queue.Queue()
    try:
        with zenoh.open(make_config(connect=[endpoint])) as session:
            with LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
                vsub = session.declare_subscriber(keys.verify_key("default", "ego"),
                                                  lambda s: reports.put(decode_verify(s.payload.to_bytes())))
                psub = session.declare_subscriber(keys.plan_key("default", "ego"),
                                                  lambda s: plans.put(decode_plan(s.payload.to_bytes())))
                assert alive.wait_alive(120.0, keys.planner_alive_key("default", "ego")), "the planner never came up"
                pub = session.declare_publisher(keys.state_key("default"))
                for _ in range(100):  # the subscription may need a moment
                    put_json(pub, None, encode_state(merge_state(1)))
                    try:
                        plan = plans.get(timeout=0.5)
                        break
                    except queue.Empty:
                        continue
                else:
                    raise AssertionError("no plan")
                assert not plan.solver.fallback
                t_end, k = time.monotonic() + delay_s, 2
                while time.monotonic() < t_end:
                    put_json(pub, None, encode_state(merge_state(k)))
                    k += 1
                    time.sleep(0.1)
                proc.send_signal(sig)
                rc = proc.wait(timeout=60)
                time.sleep(1.0)  # the reports published while stopping are on their way
                heard = []
                while not reports.empty():
                    heard.append(reports.get())
                vsub.undeclare()
                psub.undeclare()
                pub.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
        err = proc.stderr.read()
        proc.stderr.close()
        proc.wait()
    return rc, err, heard


def _run(times: int) -> list:
    outcomes = []
    for k in range(times):
        sig = (signal.SIGTERM, signal.SIGINT)[k % 2]
        # the child still starting (imports, kernels), in the saddle route, or in the IPOPT route
        # (building its NLP, about 2-4 s, then one best response per player, 2-5 s each)
        delay = (0.0, 0.5, 1.5, 3.0, 6.0)[k % 5]
        rc, err, heard = stop_mid_check(sig, delay)
        crash = [m for m in CRASH_MARKS if m in err]
        outcomes.append((sig.name, delay, rc, crash, [(r.step, r.status, r.reason) for r in heard]))
        assert rc == 0 and not crash, (outcomes[-1], err[-2000:])
        assert heard, outcomes[-1]  # at least the first plan's check: its result, or cancelled
        for r in heard:  # nothing but results, busy skips and the stop's own reports
            assert r.status in ("ok", "skipped", "failed"), outcomes[-1]
            if r.status == "failed":  # the check in flight, or the IPOPT route in flight (its other routes done)
                assert r.reason.startswith(("cancelled", "ipopt: cancelled")), outcomes[-1]
            if r.status == "skipped":
                assert r.reason.startswith("busy") or r.reason == "the service is stopping", outcomes[-1]
    return outcomes


def _during_ipopt(outcome) -> bool:
    return any(status == "failed" and reason.endswith("(during the ipopt route)") for _, status, reason in outcome[4])


def test_serve_stops_cleanly_mid_check_3_times():
    _run(3)


def test_serve_stops_cleanly_mid_ipopt():
    """A stop 6 s into the run: the IPOPT route of the 2-player merge game runs (the child tells
    the service which route it is in; the cancelled check's report names it)."""
    sig = signal.SIGTERM
    rc, err, heard = stop_mid_check(sig, 6.0)
    outcome = (sig.name, 6.0, rc, [m for m in CRASH_MARKS if m in err], [(r.step, r.status, r.reason) for r in heard])
    assert rc == 0 and not outcome[3], (outcome, err[-2000:])
    assert _during_ipopt(outcome), outcome


@pytest.mark.slow
def test_serve_stops_cleanly_mid_check_20_times():
    """20 stops; in most of them a check is in flight at the signal (its ``failed: cancelled``
    report is heard), in some of them inside IPOPT; the others stop between checks or while the
    child starts."""
    outcomes = _run(20)
    mid = sum(any(status == "failed" for _, status, _ in o[4]) for o in outcomes)
    assert mid >= 5, outcomes
    assert sum(map(_during_ipopt, outcomes)) >= 3, outcomes
