"""Load: several egos, each with its own `riskgame serve` process, among many humans on one
`riskgame router` (TLS, authentication, access control with `--planner-ego` per ego), lock-step.

Proves that every ego gets a plan every step and that no message is dropped in lock-step
(states published = states each planner received; plans sent = plans the bridge received;
nothing superseded, late or rejected), and reports the plan latency distribution the bridge
measures (publish of the state -> arrival of the plan). Run with ``-s`` for the LOAD line.
"""

from __future__ import annotations

import json
import time

import pytest

from riskgame.experiments.run_report import collision_split
from riskgame.service import keys
from riskgame.service.zenoh_session import query_status

from deploy_harness import Deployment, make_certs, openssl_missing, planner_ready

pytestmark = pytest.mark.skipif(openssl_missing() is not None, reason=str(openssl_missing()))


def run_load(tmp_path, n_egos: int, humans: int, steps: int) -> dict:
    egos = [f"ego{k}" for k in range(n_egos)]
    identities = ["router", "bridge", "viewer", *(f"planner-{e}" for e in egos)]
    tls = make_certs(tmp_path / "pki", identities)
    dep = Deployment(tmp_path, tls, identities)
    try:
        planner_args = [a for e in egos for a in ("--planner-ego", e)]
        dep.start_router(*planner_args, log_acl=False)
        planners = [dep.serve(e, "--scenario", "highway", "--lanes", "4") for e in egos]
        t0 = time.monotonic()
        for p in planners:
            planner_ready(p, timeout=180)
        startup_s = time.monotonic() - t0
        log_dir = tmp_path / "run"
        params = ["--param", "ego_in_highway=true", "--param", f"ego_ids={json.dumps(egos)}",
                  "--param", f"humans={humans}", "--param", "lanes=4"]
        t0 = time.monotonic()
        sim = dep.sim("highway", "--steps", str(steps), "--wait-planners", "120", "--plan-timeout", "5",
                      "--log", str(log_dir), *params)
        assert sim.wait(timeout=60 + 2.0 * steps) == 0, sim.output[-3000:]
        wall_s = time.monotonic() - t0
        viewer = dep.session("viewer")
        statuses = {s["id"]: s["counters"] for s in query_status(viewer, keys.planner_status_wildcard("default"),
                                                                  timeout=5.0)}
        bridge = json.loads((log_dir / "bridge_status.json").read_text())["counters"]
        return {"egos": egos, "bridge": bridge, "planners": statuses, "wall_s": wall_s, "startup_s": startup_s,
                "router_output": dep.router.output, "contacts": ego_contacts(log_dir, egos)}
    finally:
        dep.close()


def ego_contacts(log_dir, egos: list[str]) -> dict:
    """The run's collisions seen from the egos: ``caused`` (an ego is the collider, SUMO's
    attribution), ``into`` (an ego was hit by a human), ``others`` (no ego involved)."""
    split = collision_split(log_dir, egos[0])  # every contact, with its collider and victim
    rows = split["collision_details"]
    caused = [r for r in rows if r["collider"] in egos]
    into = [r for r in rows if r["victim"] in egos and r["collider"] not in egos]
    return {"caused": caused, "into": into, "others": len(rows) - len(caused) - len(into)}


def check_load(result: dict, steps: int, humans: int) -> None:
    egos, bridge, planners = result["egos"], result["bridge"], result["planners"]
    assert sorted(planners) == sorted(egos), "every planner answered its status"
    # every ego planned every step (it departs at step 1, so step 0 has no ego to plan for)
    assert bridge["fallback_steps_by_ego"] == {e: 0 for e in egos}, bridge["fallback_steps_by_ego"]
    assert bridge["plans_applied"] == len(egos) * (steps - 1)
    assert bridge["plan_timeouts"] == 0 and bridge["late_plans"] == 0 and bridge["rejected"] == {}
    # nothing dropped: every state reached every planner, every plan reached the bridge
    assert bridge["states_published"] == steps
    for ego, c in planners.items():
        received = c["states"] + c["ego_absent"] + sum(c["rejected"].values())
        assert received == steps, (ego, c)
        assert c["rejected"] == {} and c["ego_absent"] == 1, (ego, c)  # step 0: not departed yet, not a fault
        assert c["superseded"] == 0 and c["plan_failed"] == 0 and c["plans"] == steps - 1, (ego, c)
    assert bridge["plans_received"] == sum(c["plans"] for c in planners.values())
    contacts = result["contacts"]
    assert contacts["caused"] == [], contacts["caused"]  # no planned ego is the collider (SUMO's attribution)
    solve = sorted(c["solve_ms_median"] for c in planners.values())
    print(f"\nLOAD {len(egos)} egos x {steps} steps, {humans} humans, lock-step through the TLS+ACL router: "
          f"plan latency median {bridge['plan_latency_ms_median']:.1f} ms, p99 {bridge['plan_latency_ms_p99']:.1f} ms; "
          f"planner solve median {solve[0]:.1f}..{solve[-1]:.1f} ms; dropped states 0, dropped plans 0; "
          f"collisions {bridge['collisions']} (ego-caused {len(contacts['caused'])}, into an ego "
          f"{len(contacts['into'])}, others {contacts['others']}); run {result['wall_s']:.1f} s "
          f"({1e3 * result['wall_s'] / steps:.0f} ms/step); planners ready in {result['startup_s']:.1f} s",
          flush=True)


def test_ci_two_egos_with_their_own_planners_among_10_humans_each_get_a_plan_every_step_none_dropped(tmp_path):
    """CI-sized load: 2 egos (2 planner processes), 10 humans, 30 lock-step steps."""
    result = run_load(tmp_path, n_egos=2, humans=10, steps=30)
    check_load(result, steps=30, humans=10)


@pytest.mark.slow
def test_three_egos_with_their_own_planners_among_30_humans_each_get_a_plan_every_step_none_dropped(tmp_path):
    """3 egos (3 planner processes), 30 humans, 100 lock-step steps (deploy/README.md's Load table)."""
    result = run_load(tmp_path, n_egos=3, humans=30, steps=100)
    check_load(result, steps=100, humans=30)


@pytest.mark.slow
def test_ten_egos_with_their_own_planners_among_100_humans_each_get_a_plan_every_step_none_dropped(tmp_path):
    """The full load: 10 egos (10 planner processes), 100 humans, 200 lock-step steps."""
    result = run_load(tmp_path, n_egos=10, humans=100, steps=200)
    check_load(result, steps=200, humans=100)


@pytest.mark.slow
def test_ten_egos_with_their_own_planners_among_100_humans_cause_no_collision(tmp_path):
    """The 10-ego load test: 10 planner processes on the 2 cores, 100 humans on the 4-lane highway,
    100 lock-step steps; every ego planned every step and none is the collider of any contact."""
    result = run_load(tmp_path, n_egos=10, humans=100, steps=100)
    check_load(result, steps=100, humans=100)
