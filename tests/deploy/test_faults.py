"""Faults in a running lock-step merge: real processes (`riskgame sim merge`, `riskgame serve`,
`riskgame router`) on loopback with the deployment's TLS, authentication and access control.

Each test kills, restarts, delays, stalls or cuts something mid-run, then checks what the
deployment promises: while plans are missing the ego is driven by SUMO (a ``fallback`` event),
plans resume afterwards (a ``resume`` event), the run completes with no collision, and the
trajectory log holds every step. The bridge runs lock-step with ``--max-rate 4`` (at most 4x
real time: 300 steps take >= 7.5 s), so a fault injected after ~60 plans lands mid-run.

Each test prints one ``FAULT`` line (run with ``-s``): the figures of the table in deploy/README.md.
Those runs take 20-30 s each and are marked ``slow``; CI runs the two ``test_ci_...`` versions (a
frozen planner on a 150-step run, a restarted router on 220 steps).
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from riskgame.service import keys
from riskgame.service.cli.watch import PlanRecorder
from riskgame.service.zenoh_session import LivelinessWatch
from riskgame.sumo_scenarios.runlog import read_events, read_run_json, read_trajectory_log

from deploy_harness import planner_ready
from lossy_relay import LossyRelay

STEPS = 300
RATE = 4.0
RUN_TIMEOUT = 90.0  # [s] upper bound for one run (>= 10 s by the pacing)
WAIT = 30.0


class Watcher:
    """A viewer of the world through the router: plans seen, planners alive."""

    def __init__(self, dep):
        self.session = dep.session("viewer")
        self.plans = PlanRecorder(self.session, "default")
        self.alive = LivelinessWatch(self.session, keys.planner_alive_wildcard("default"))

    def count(self) -> int:
        return len(self.plans.snapshot())

    def last_step(self) -> int:
        snap = self.plans.snapshot()
        return max((p["step"] for p in snap), default=-1)

    def wait_plans(self, n: int, timeout: float = WAIT) -> None:
        deadline = time.monotonic() + timeout
        while self.count() < n:
            assert time.monotonic() < deadline, f"only {self.count()} plans within {timeout} s"
            time.sleep(0.02)

    def close(self) -> None:
        self.alive.close()
        self.plans.close()


def start_merge(dep, log_dir, *, steps=STEPS, name="sim", plan_timeout=1.0):
    return dep.sim("merge", "--steps", str(steps), "--max-rate", str(RATE), "--plan-timeout", str(plan_timeout),
                   "--wait-planners", "60", "--log", str(log_dir), name=name)


def check_complete_run(sim, log_dir, steps=STEPS) -> dict:
    """The run ended normally with every step in its log and no collision; its counters."""
    assert sim.wait(timeout=RUN_TIMEOUT) == 0, sim.output[-3000:]
    run = read_run_json(log_dir)
    assert run["status"] == "closed"
    counts = run["counts"]
    assert counts["steps"] == steps and counts["collisions"] == 0, counts
    table = read_trajectory_log(log_dir)
    assert sorted(set(table.step.tolist())) == list(range(1, steps + 1))  # every step logged
    ego_steps = table.vehicle("ego").step.tolist()
    assert ego_steps == list(range(1, steps + 1))  # the ego's trajectory has no hole
    return counts


def ego_events(log_dir) -> list[tuple[int, str]]:
    return [(e.step, e.kind) for e in read_events(log_dir) if e.vehicle == "ego" and e.kind in ("fallback", "resume")]


def check_fell_back_and_resumed(log_dir, after_step: int) -> tuple[int, int]:
    """A fallback at or after ``after_step`` followed by a resume; (fallback step, resume step)."""
    events = ego_events(log_dir)
    fb = [s for s, k in events if k == "fallback" and s >= after_step]
    assert fb, events
    rs = [s for s, k in events if k == "resume" and s > fb[0]]
    assert rs, events
    return fb[0], rs[0]


def bridge_counters(log_dir) -> dict:
    return json.loads((log_dir / "bridge_status.json").read_text())["counters"]


def report(fault: str, **figures) -> None:
    print(f"\nFAULT {fault}: " + ", ".join(f"{k}={v}" for k, v in figures.items()), flush=True)


# ------------------------------------------------------------------------------------ planner


@pytest.mark.slow
def test_planner_killed_mid_run_ego_falls_back_to_sumo_and_a_restarted_planner_resumes_it(deployment, tmp_path):
    """kill -9 the planner after ~60 plans and start a new one at once (what systemd's
    Restart=always does): the bridge stops waiting for the dead planner (its liveliness token
    goes), SUMO drives the ego, the new planner's plans resume it, the run completes."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir, steps=400)  # room for the new planner's 2-4 s start-up
    watch.wait_plans(60)
    kill_step = watch.last_step()
    t_kill = time.monotonic()
    planner.signal(signal.SIGKILL)
    planner.wait(10)
    assert watch.alive.wait_gone(15.0, keys.planner_alive_key("default", "ego"))
    t_gone = time.monotonic() - t_kill
    n_at_kill = watch.count()
    again = dep.serve("ego", name="serve-ego-2")
    planner_ready(again)
    counts = check_complete_run(sim, log_dir, steps=400)
    fb, rs = check_fell_back_and_resumed(log_dir, kill_step)
    assert watch.count() > n_at_kill + 20  # the new planner planned
    assert counts["fallback_steps"] >= rs - fb
    report("planner SIGKILL + restart", killed_at_step=kill_step, token_gone_s=round(t_gone, 2),
           fallback_step=fb, resume_step=rs, fallback_ego_steps=counts["fallback_steps"], collisions=0)
    watch.close()


@pytest.mark.slow
@pytest.mark.parametrize("plan_timeout", [1.0, 0.25])
def test_planner_frozen_for_3_s_the_bridge_times_out_and_drives_on_the_last_plan_or_falls_back(
        deployment, tmp_path, plan_timeout):
    """SIGSTOP the planner for 3 s (a hung process: its token stays, within the 10 s lease). The
    bridge waits --plan-timeout per step, then steps on. With a 1 s timeout that is ~3 steps,
    within the last plan's 10-step staleness limit: the ego follows the last plan, no fallback.
    With 0.25 s it is ~12 steps: the plan goes stale, SUMO drives, and after SIGCONT the
    planner catches up on the latest state and plans resume."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir, plan_timeout=plan_timeout)
    watch.wait_plans(60)
    stop_step = watch.last_step()
    planner.signal(signal.SIGSTOP)
    time.sleep(3.0)
    planner.signal(signal.SIGCONT)
    counts = check_complete_run(sim, log_dir)
    c = bridge_counters(log_dir)
    assert c["plan_timeouts"] >= 2
    figures = dict(stopped_at_step=stop_step, plan_timeouts=c["plan_timeouts"], late_plans=c["late_plans"])
    if plan_timeout >= 1.0:
        assert counts["fallback_steps"] == 0 and ego_events(log_dir) == [(1, "resume")]
    else:
        fb, rs = check_fell_back_and_resumed(log_dir, stop_step)
        figures.update(fallback_step=fb, resume_step=rs)
    report(f"planner SIGSTOP 3 s, plan timeout {plan_timeout} s", **figures,
           fallback_ego_steps=counts["fallback_steps"], collisions=0)
    watch.close()


# ------------------------------------------------------------------------------------- bridge


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_bridge_stopped_mid_run_keeps_its_log_and_a_restarted_bridge_runs_a_full_planned_run(deployment, tmp_path, sig):
    """Stop the bridge after ~100 plans. SIGTERM: it closes the run cleanly (log complete up to
    its last step, run.json closed). SIGKILL: its log keeps every step up to its last flush
    (every 10 steps). Either way the planner stays up, takes the new bridge's step 0 as a new
    run, and plans every step of it (no fallback)."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    first = tmp_path / "first"
    sim = start_merge(dep, first)
    watch.wait_plans(100)
    sim.signal(sig)
    rc = sim.wait(timeout=30)
    stopped_step = watch.last_step()
    run = read_run_json(first)
    steps_logged = sorted(set(read_trajectory_log(first).step.tolist()))
    assert steps_logged == list(range(1, steps_logged[-1] + 1))  # no hole
    if sig == signal.SIGTERM:
        assert rc == 0 and run["status"] == "closed"
        assert steps_logged[-1] >= stopped_step  # nothing lost
    else:
        assert rc == -signal.SIGKILL and run["status"] == "running"
        assert steps_logged[-1] >= stopped_step - 10  # at most one flush interval lost
    second = tmp_path / "second"
    sim2 = start_merge(dep, second, name="sim-2")
    counts = check_complete_run(sim2, second)
    assert counts["fallback_steps"] == 0 and counts["plans_applied"] == STEPS - 1
    assert planner.popen.poll() is None
    report(f"bridge {sig.name} + restart", stopped_at_step=stopped_step, last_logged_step=steps_logged[-1],
           lost_steps=max(0, stopped_step - steps_logged[-1]), second_run_fallback_ego_steps=counts["fallback_steps"],
           collisions=0)
    watch.close()


# ------------------------------------------------------------------------------------- router


@pytest.mark.slow
def test_router_restarted_mid_run_every_client_reconnects_and_plans_resume(deployment, tmp_path):
    """SIGTERM the router after ~60 plans and start it again 1 s later on the same port: the
    bridge sees the planner's token go and lets SUMO drive, every client (bridge, planner,
    viewer) reconnects by itself and re-declares, plans resume, the run completes."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir)
    watch.wait_plans(60)
    down_step = watch.last_step()
    t0 = time.monotonic()
    router = dep.restart_router(down_s=1.0)
    n_at_restart = watch.count()
    router.wait_for(r"link up: planner-ego \(zid ", WAIT)
    router.wait_for(r"link up: bridge \(zid ", WAIT)
    t_back = time.monotonic() - t0
    counts = check_complete_run(sim, log_dir)
    fb, rs = check_fell_back_and_resumed(log_dir, down_step)
    assert watch.count() > n_at_restart + 20  # the viewer reconnected too
    assert planner.popen.poll() is None
    report("router SIGTERM, back after 1 s", down_at_step=down_step, clients_back_s=round(t_back, 2),
           fallback_step=fb, resume_step=rs, fallback_ego_steps=counts["fallback_steps"], collisions=0)
    watch.close()


# ------------------------------------------------------------------------------ lossy network


@pytest.fixture
def relayed(deployment):
    """The deployment with a lossy relay between the planner and the router."""
    dep = deployment
    dep.start_router(log_acl=False)
    relay = LossyRelay(dep.port)
    yield dep, relay
    relay.close()


def _start_relayed_run(dep, relay, tmp_path, plan_timeout=1.0):
    planner = dep.serve("ego", connect=relay.endpoint)
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir, plan_timeout=plan_timeout)
    watch.wait_plans(60)
    return planner, watch, log_dir, sim


@pytest.mark.slow
def test_a_50_ms_delay_on_the_planners_link_slows_lockstep_but_loses_no_plan(relayed, tmp_path):
    """50 ms added each way between planner and router for ~50 steps: every state is still
    answered within the 1 s plan timeout, so the ego never falls back; the bridge's measured
    plan latency shows the added ~100 ms round trip."""
    dep, relay = relayed
    planner, watch, log_dir, sim = _start_relayed_run(dep, relay, tmp_path)
    relay.delay_s = 0.05
    n = watch.count()
    watch.wait_plans(n + 50)
    relay.delay_s = 0.0
    counts = check_complete_run(sim, log_dir)
    c = bridge_counters(log_dir)
    assert counts["fallback_steps"] == 0 and c["plan_timeouts"] == 0 and c["rejected"] == {}
    assert c["plan_latency_ms_p99"] >= 100.0
    report("50 ms delay each way for 50 steps, planner link", plan_timeouts=0, fallback_ego_steps=0,
           latency_median_ms=round(c["plan_latency_ms_median"], 1), latency_p99_ms=round(c["plan_latency_ms_p99"], 1),
           collisions=0)
    watch.close()


@pytest.mark.slow
def test_a_3_s_stall_on_the_planners_link_times_out_steps_then_plans_resume(relayed, tmp_path):
    """The relay forwards nothing for 3 s (within zenoh's 10 s lease, so the link survives):
    the bridge times out (0.25 s) on each stalled step, the last plan goes stale and SUMO drives;
    the queued bytes then flow, and fresh plans resume the ego."""
    dep, relay = relayed
    planner, watch, log_dir, sim = _start_relayed_run(dep, relay, tmp_path, plan_timeout=0.25)
    stall_step = watch.last_step()
    relay.pause()
    time.sleep(3.0)
    relay.resume()
    counts = check_complete_run(sim, log_dir)
    fb, rs = check_fell_back_and_resumed(log_dir, stall_step)
    c = bridge_counters(log_dir)
    assert c["plan_timeouts"] >= 2 and relay.dropped == 0 and relay.accepted == 1
    report("3 s stall, planner link", stalled_at_step=stall_step, plan_timeouts=c["plan_timeouts"],
           late_plans=c["late_plans"], fallback_step=fb, resume_step=rs, fallback_ego_steps=counts["fallback_steps"],
           collisions=0)
    watch.close()


@pytest.mark.slow
def test_the_planners_connection_cut_and_refused_for_2_s_ego_falls_back_and_resumes_on_reconnect(relayed, tmp_path):
    """The relay closes the planner's connection and refuses new ones for 2 s (router
    unreachable): the planner's token goes, SUMO drives the ego; zenoh's client reconnects by
    itself once the relay accepts again, and plans resume."""
    dep, relay = relayed
    planner, watch, log_dir, sim = _start_relayed_run(dep, relay, tmp_path)
    cut_step = watch.last_step()
    relay.refuse = True
    t0 = time.monotonic()
    assert relay.drop_connections() == 1
    assert watch.alive.wait_gone(10.0, keys.planner_alive_key("default", "ego"))
    time.sleep(max(0.0, 2.0 - (time.monotonic() - t0)))
    relay.refuse = False
    assert watch.alive.wait_alive(WAIT, keys.planner_alive_key("default", "ego"))
    t_back = time.monotonic() - t0
    counts = check_complete_run(sim, log_dir)
    fb, rs = check_fell_back_and_resumed(log_dir, cut_step)
    assert relay.accepted >= 2 and planner.popen.poll() is None
    report("connection cut + refused 2 s, planner link", cut_at_step=cut_step, reconnected_after_s=round(t_back, 2),
           refused_attempts=relay.refused, fallback_step=fb, resume_step=rs,
           fallback_ego_steps=counts["fallback_steps"], collisions=0)
    watch.close()


# ------------------------------------------------------------------------------ CI versions

CI_STEPS = 150  # [steps] >= 3.75 s at --max-rate 4: the fault after ~40 plans lands mid-run
# the router's restart costs 53-127 ego-steps (the README's table): room for it and plans after it
CI_ROUTER_STEPS = 220


def test_ci_planner_frozen_the_ego_falls_back_and_resumes(deployment, tmp_path):
    """Short version of the frozen-planner run: SIGSTOP 3 s with a 0.25 s plan timeout, so
    the last plan goes stale (fallback), then plans resume; the run completes, no collision."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir, steps=CI_STEPS, plan_timeout=0.25)
    watch.wait_plans(40)
    stop_step = watch.last_step()
    planner.signal(signal.SIGSTOP)
    time.sleep(3.0)
    planner.signal(signal.SIGCONT)
    counts = check_complete_run(sim, log_dir, steps=CI_STEPS)
    fb, rs = check_fell_back_and_resumed(log_dir, stop_step)
    assert bridge_counters(log_dir)["plan_timeouts"] >= 2 and counts["fallback_steps"] >= rs - fb
    watch.close()


def test_ci_router_restarted_every_client_reconnects_and_plans_resume(deployment, tmp_path):
    """Short version of the router restart: SIGTERM after ~40 plans, back 1 s later; the planner,
    the bridge and the viewer reconnect by themselves, plans resume, the run completes."""
    dep = deployment
    dep.start_router(log_acl=False)
    planner = dep.serve("ego")
    planner_ready(planner)
    watch = Watcher(dep)
    log_dir = tmp_path / "run"
    sim = start_merge(dep, log_dir, steps=CI_ROUTER_STEPS)
    watch.wait_plans(40)
    down_step = watch.last_step()
    router = dep.restart_router(down_s=1.0)
    n_at_restart = watch.count()
    router.wait_for(r"link up: planner-ego \(zid ", WAIT)
    router.wait_for(r"link up: bridge \(zid ", WAIT)
    check_complete_run(sim, log_dir, steps=CI_ROUTER_STEPS)
    check_fell_back_and_resumed(log_dir, down_step)
    assert watch.count() > n_at_restart  # plans after the new router was up: the viewer reconnected too
    assert planner.popen.poll() is None
    watch.close()
