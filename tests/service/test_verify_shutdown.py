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
    """Start ``riskgame serve --verify-every 1``, get one plan (its check starts), wait ``delay_s``,
    send ``sig``; returns (exit code, stderr, verify reports heard)."""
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
                time.sleep(delay_s)
                proc.send_signal(sig)
                rc = proc.wait(timeout=60)
                deadline = time.monotonic() + 2.0
                heard = []
                while time.monotonic() < deadline and not heard:
                    try:
                        heard.append(reports.get(timeout=0.1))
                    except queue.Empty:
                        pass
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


def _run(times: int) -> None:
    outcomes = []
    for k in range(times):
        sig = (signal.SIGTERM, signal.SIGINT)[k % 2]
        delay = (0.0, 0.5, 1.5, 3.0)[k % 4]  # the child still starting, building the NLP, in IPOPT
        rc, err, heard = stop_mid_check(sig, delay)
        crash = [m for m in CRASH_MARKS if m in err]
        outcomes.append((sig.name, delay, rc, crash, [(r.status, r.reason) for r in heard]))
        assert rc == 0 and not crash, (outcomes[-1], err[-2000:])
        assert heard and heard[0].status in ("failed", "ok"), outcomes[-1]
        if heard[0].status == "failed":
            assert heard[0].reason.startswith("cancelled"), outcomes[-1]


def test_serve_stops_cleanly_mid_check_3_times():
    _run(3)


@pytest.mark.slow
def test_serve_stops_cleanly_mid_check_20_times():
    _run(20)
