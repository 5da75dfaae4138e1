"""The live cross-check in real runs: ``riskgame serve --verify-every K`` and ``riskgame sim SCENARIO
--lockstep`` over Zenoh on loopback, an outside subscriber on ``riskgame/<world>/verify/*``.

Per scenario: the attempts heard by the subscriber by status (ok, disagree, failed, skipped, with
the reasons of the ones not ok), the share of ``ok`` among attempts on games of 2 or more players
with gain difference <= 1e-6 and relative Nash gap <= 1e-8, the game sizes checked, the time of a
check (median, max) per size, the status queryable's counts (they must equal what was heard) and
the planner's exit code after SIGTERM (must be 0, no crash marks on stderr). Per route (``saddle``,
``ipopt``): the attempts by the route's own status, its share of ``ok`` within the targets on
games of 2 or more players (among all attempts, and among the attempts the route ran on), its
largest gain difference and relative gap, its time per size, and the status queryable's route
counts. Target (issue 16): >= 90 % ok on games of >= 2 players, 0 crashes at shutdown.

Run: ``python -m benchmarks.verify_live [--scenarios merge,highway] [--steps 400] [--every 20]
[--max-rate R] [--serve-args '--max-humans 5'] [--out FILE]`` (``--max-rate 1``: real time, one
attempt every 2 s with ``--every 20``) (the highway with ``--param
ego_in_highway=true``); writes ``benchmarks/results/verify_live.json`` (or ``FILE`` there).
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from riskgame.service import keys
from riskgame.service.codec import decode_verify
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, query_status

RESULTS = Path(__file__).resolve().parent / "results"
STATUSES = ("ok", "disagree", "failed", "skipped")
ROUTES = ("saddle", "ipopt")
CRASH_MARKS = ("Traceback", "pure virtual", "Segmentation", "core dumped", "Fatal Python error", "Aborted")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "riskgame.service.cli", *args]


#: per scenario, the sim parameters that put an ego in it (the highway has none by default)
SIM_PARAMS = {"highway": ["--param", "ego_in_highway=true"]}


def run_scenario(scenario: str, steps: int, every: int, max_rate: float | None, serve_args: tuple = ()) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    serve = _cli("serve", "--scenario", scenario, "--listen", endpoint, "--verify-every", str(every), *serve_args)
    sim = _cli("sim", scenario, "--connect", endpoint, "--lockstep", "--steps", str(steps), "--wait-planners", "60",
                *SIM_PARAMS.get(scenario, []))
    if max_rate:
        sim += ["--max-rate", str(max_rate)]
    reports: queue.Queue = queue.Queue()
    with tempfile.TemporaryFile("w+") as err:
        planner = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=err, text=True)
        try:
            with zenoh.open(make_config(connect=[endpoint])) as session, \
                    LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
                sub = session.declare_subscriber(f"{keys.PREFIX}/default/verify/*",
                                                 lambda s: reports.put(decode_verify(s.payload.to_bytes())))
                assert alive.wait_alive(120.0), "the planner never came up"
                t0 = time.monotonic()
                out = subprocess.run(sim + ["--log", tempfile.mkdtemp(prefix="verify-live-")],
                                     capture_output=True, text=True, timeout=3600)
                wall = time.monotonic() - t0
                assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
                time.sleep(1.0)  # the last check may still be running: its report follows
                # every attempt (every k-th plan) ends in a report; one whose IPOPT route still runs
                # is published when that ends: wait for all of them (bounded)
                deadline = time.monotonic() + 300
                counts = {}
                while time.monotonic() < deadline:
                    [status] = query_status(session, keys.planner_status_key("default", "ego"))
                    counts = {k[len("verify_"):]: v for k, v in status["counters"].items()
                              if k.startswith("verify_") and k != "verify_latest"}
                    expected = status["counters"].get("plans", 0) // every
                    if sum(counts.get(k, 0) for k in STATUSES) == reports.qsize() >= expected:
                        break
                    time.sleep(0.5)
                sub.undeclare()
        finally:
            planner.send_signal(signal.SIGTERM)
            rc = planner.wait(timeout=60)
            err.seek(0)
            stderr = err.read()
    heard = []
    while not reports.empty():
        heard.append(reports.get())
    by = {s: sum(r.status == s for r in heard) for s in STATUSES}
    multi = [r for r in heard if r.players >= 2]
    good = [r for r in multi if r.status == "ok" and r.max_abs_gain_diff <= 1e-6
            and max(map(abs, r.nash_gap_rel)) <= 1e-8]
    sizes = {}
    for r in heard:
        if r.status in ("ok", "disagree") and r.max_abs_gain_diff is not None:
            sizes.setdefault(f"N={r.players} n={r.states}", []).append(r.ms)
    return {
        "scenario": scenario, "steps": steps, "every": every, "max_rate": max_rate, "wall_s": round(wall, 1),
        "commands": [" ".join(serve[2:]), " ".join(sim[2:])],
        "attempts": len(heard), "by_status": by, "status_queryable": {k: counts.get(k) for k in STATUSES},
        "reasons_not_ok": sorted({f"{r.status}: {r.reason}" for r in heard if r.status != "ok"}),
        "attempts_2plus_players": len(multi), "ok_within_targets_2plus": len(good),
        "ok_share_2plus": round(len(good) / len(multi), 3) if multi else None,
        "max_gain_diff": max((r.max_abs_gain_diff for r in good), default=None),
        "max_nash_gap_rel": max((max(map(abs, r.nash_gap_rel)) for r in good), default=None),
        "check_ms_by_size": {k: {"count": len(v), "median": round(float(np.median(v)), 1), "max": round(max(v), 1)}
                             for k, v in sorted(sizes.items())},
        "routes": {name: route_figures(name, heard, counts) for name in ROUTES},
        "planner_exit_code": rc, "crash_marks": [m for m in CRASH_MARKS if m in stderr],
    }


def route_figures(name: str, heard: list, counts: dict) -> dict:
    """One route's figures over the attempts heard (an attempt without routes, e.g. skipped busy,
    counts with its own status for every route, as the status queryable counts it)."""
    status = [(r, r.route(name)) for r in heard]
    by = {s: sum((ro.status if ro else r.status) == s for r, ro in status) for s in STATUSES}
    multi = [(r, ro) for r, ro in status if r.players >= 2]
    ran = [(r, ro) for r, ro in multi if ro is not None and ro.status != "skipped"]
    good = [ro for _, ro in ran if ro.status == "ok" and ro.max_abs_gain_diff <= 1e-6
            and max(map(abs, ro.nash_gap_rel)) <= 1e-8]
    sizes = {}
    for r, ro in status:
        if ro is not None and ro.max_abs_gain_diff is not None:
            sizes.setdefault(f"N={r.players} n={r.states}", []).append(ro.ms)
    return {
        "by_status": by, "status_queryable": {s: counts.get(f"{name}_{s}") for s in STATUSES},
        "reasons_not_ok": sorted({f"{ro.status}: {ro.reason}" for _, ro in status if ro and ro.status != "ok"}),
        "attempts_2plus_players": len(multi), "ran_2plus": len(ran), "ok_within_targets_2plus": len(good),
        "ok_share_2plus": round(len(good) / len(multi), 3) if multi else None,
        "ok_share_of_ran_2plus": round(len(good) / len(ran), 3) if ran else None,
        "max_gain_diff": max((ro.max_abs_gain_diff for ro in good), default=None),
        "max_offset_diff": max((ro.max_abs_offset_diff for ro in good), default=None),
        "max_nash_gap_rel": max((max(map(abs, ro.nash_gap_rel)) for ro in good), default=None),
        "route_ms_by_size": {k: {"count": len(v), "median": round(float(np.median(v)), 1), "max": round(max(v), 1)}
                             for k, v in sorted(sizes.items())},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="merge,highway")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--max-rate", type=float, default=None)
    ap.add_argument("--serve-args", default="", help="extra arguments of riskgame serve, e.g. '--max-humans 5'")
    ap.add_argument("--out", default="verify_live.json", help="file name under benchmarks/results/")
    args = ap.parse_args(argv)
    extra = tuple(args.serve_args.split())
    res = [run_scenario(s, args.steps, args.every, args.max_rate, extra) for s in args.scenarios.split(",")]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
