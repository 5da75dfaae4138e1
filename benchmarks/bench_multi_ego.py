"""Many egos in real time: 10 egos among 100 humans on the 4-lane highway (``riskgame sim highway
--realtime``), planned by one multi-ego ``riskgame serve`` (one subscription, a pool of planning
processes: one per core), by the same service planning in threads, and by one ``riskgame serve``
process per ego, one after the other on the same seed.

Per case: whether every ego got a plan for every step (each planner's ``plans`` = steps - 1, the
egos depart at step 1, with nothing ``superseded``, and no SUMO-driven fallback step at the
bridge), and the state -> plan latency the bridge measures (publish of the state -> arrival of a
plan answering it), median and p99 over every plan of every ego. Target: median <= 50 ms. Beside
them the run's contacts (an ego the collider / a human into an ego) and the ego-steps whose plan
point was out of the car's reach (a plan answering an older state; the bridge follows the plan's
path within the car's limits instead: ``sumo_scenarios/tracking.py``) with the farthest such point.

Run: ``python -m benchmarks.bench_multi_ego [--steps N] [--cases multi,threads,single]``;
writes ``benchmarks/results/multi_ego_<pacing>.json``. Startup (loading the kernels) is not timed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from riskgame.service import keys
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, query_status

RESULTS = Path(__file__).resolve().parent / "results"  # multi_ego_<pacing>.json
TARGET_MS = 50.0


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "riskgame.service.cli", *args]


def planners_for(case: str, egos: list[str], endpoint: str) -> list[list[str]]:
    """The ``riskgame serve`` command lines of one case."""
    common = ["--connect", endpoint, "--scenario", "highway", "--lanes", "4"]
    many = [a for e in egos for a in ("--ego", e)]
    if case == "multi":
        return [_cli("serve", *many, *common)]
    if case == "threads":
        return [_cli("serve", *many, "--threads", *common)]
    if case == "single":
        return [_cli("serve", "--ego", e, *common) for e in egos]
    raise ValueError(f"unknown case {case!r}")


def run_case(case: str, n_egos: int, humans: int, steps: int, seed: int = 0, pacing: str = "realtime") -> dict:
    egos = [f"ego{k}" for k in range(n_egos)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(make_config(listen=[endpoint])) as hub, \
            LivelinessWatch(hub, keys.planner_alive_wildcard("default")) as alive:
        procs = [subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for argv in planners_for(case, egos, endpoint)]
        try:
            t0 = time.perf_counter()
            for e in egos:
                if not alive.wait_alive(600.0, keys.planner_alive_key("default", e)):
                    raise RuntimeError(f"{case}: no planner for {e}")
            startup = time.perf_counter() - t0
            params = ["--param", "ego_in_highway=true", "--param", f"ego_ids={json.dumps(egos)}",
                      "--param", f"humans={humans}", "--param", "lanes=4"]
            load0 = os.getloadavg()[0]
            subprocess.run(_cli("sim", "highway", "--connect", endpoint, f"--{pacing}", "--steps", str(steps),
                                "--seed", str(seed), "--log", tmp, "--plan-timeout", "5", *params),
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            bridge = json.loads((Path(tmp) / "bridge_status.json").read_text())["counters"]
            planners = {s["id"]: s["counters"] for s in query_status(hub, keys.planner_status_wildcard("default"),
                                                                      timeout=5.0)}
        finally:
            for p in procs:
                p.send_signal(signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    every_step = (sorted(planners) == egos and all(c["plans"] == steps - 1 and c["superseded"] == 0
                                                    for c in planners.values())
                  and bridge["fallback_steps_by_ego"] == {e: 0 for e in egos})
    return {"case": case, "pacing": pacing, "egos": n_egos, "humans": humans, "steps": steps, "seed": seed,
            "processes": len(procs), "startup_s": startup, "load_1min_before": load0,
            "every_ego_every_step": every_step,
            "latency_ms_median": bridge.get("plan_latency_ms_median"),
            "latency_ms_p99": bridge.get("plan_latency_ms_p99"),
            "fallback_steps": bridge["fallback_steps"], "late_plans": bridge["late_plans"],
            "plans": {e: c["plans"] for e, c in sorted(planners.items())},
            "superseded": sum(c["superseded"] for c in planners.values()),
            "solve_ms_median_per_ego": {e: c["solve_ms_median"] for e, c in sorted(planners.items())},
            "collisions": bridge["collisions"], "collisions_ego_caused": bridge.get("collisions_ego_caused"),
            "collisions_into_ego": bridge.get("collisions_into_ego"),
            "plan_points_out_of_reach": bridge.get("plan_points_out_of_reach"),
            "plan_jump_max_m": bridge.get("plan_jump_max_m")}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="bench_multi_ego")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--egos", type=int, default=10)
    ap.add_argument("--humans", type=int, default=100)
    ap.add_argument("--pacing", choices=("realtime", "lockstep"), default="realtime",
                    help="the bridge's pacing (default realtime, the target's; lockstep: as tests/deploy/test_load.py)")
    ap.add_argument("--cases", default="multi,threads,single", help="comma-separated: multi, threads, single")
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    print(f"{args.egos} egos, {args.humans} humans, highway 4 lanes, {args.pacing}, {args.steps} steps; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'case':>8} {'procs':>5} {'every step':>10} {'median ms':>10} {'p99 ms':>8} {'superseded':>10} "
          f"{'fallback':>8} {'contacts (ego-caused / into ego)':>32} {'out of reach (max m)':>20}   "
          f"(target: every step, median <= {TARGET_MS:.0f} ms)")
    out = {"cases": []}
    for case in cases:
        r = run_case(case, args.egos, args.humans, args.steps, pacing=args.pacing)
        out["cases"].append(r)
        med, p99 = r["latency_ms_median"], r["latency_ms_p99"]
        print(f"{case:>8} {r['processes']:>5} {'yes' if r['every_ego_every_step'] else 'NO':>10} "
              f"{med if med is not None else float('nan'):10.1f} {p99 if p99 is not None else float('nan'):8.1f} "
              f"{r['superseded']:>10} {r['fallback_steps']:>8} "
              f"{str(r['collisions']) + ' (' + str(r['collisions_ego_caused']) + ' / ' + str(r['collisions_into_ego']) + ')':>32} "
              f"{str(r['plan_points_out_of_reach']) + ' (' + format(r['plan_jump_max_m'] or 0.0, '.2f') + ')':>20}   "
              f"(load before {r['load_1min_before']:.1f})", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    out["command"] = "python -m benchmarks.bench_multi_ego " + " ".join(argv if argv is not None else sys.argv[1:])
    path = RESULTS / f"multi_ego_{args.pacing}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
