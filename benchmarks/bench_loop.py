"""The closed loop: state-to-plan latency over Zenoh for 1 ego with 1, 3 and 6 humans in the game
(horizon 3 s at 0.1 s), and the real-time factor of the lock-step demo.

Each case runs the real processes: ``riskgame serve`` (planner; its road model the sim's 3-lane
highway, ``--lanes 3``) and ``riskgame sim highway`` (bridge, ego in the traffic), lock-step over
loopback; the bridge measures, per step, the wall time from publishing the state to receiving the
plan that answers it.

Run: ``python -m benchmarks.bench_loop [--steps N]``; writes ``benchmarks/results/loop.json``.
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

from riskgame.service.zenoh_session import free_port

RESULTS = Path(__file__).resolve().parent / "results" / "loop.json"


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "riskgame.service.cli", *args]


def latency_case(humans: int, steps: int, env: dict | None = None, cwd: str | None = None) -> dict:
    """One lock-step run: ``riskgame serve`` (its road: the sim's 3-lane highway) and ``riskgame
    sim highway``; ``env``: the processes' environment (None: this one's), e.g. a PYTHONPATH of
    another source tree for a before/after comparison (``benchmarks.before_after``), with ``cwd``
    outside any source tree."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        planner = subprocess.Popen(_cli("serve", "--listen", endpoint, "--scenario", "highway", "--lanes", "3",
                                        "--max-humans", str(humans), "--radius", "150", "--theta-human", "0.5"),
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
        try:
            t0 = time.perf_counter()
            subprocess.run(_cli("sim", "highway", "--connect", endpoint, "--steps", str(steps), "--log", tmp,
                                "--wait-planners", "120", "--param", "ego_in_highway=true", "--param", "lanes=3"),
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
            wall = time.perf_counter() - t0
            c = json.loads((Path(tmp) / "bridge_status.json").read_text())["counters"]
        finally:
            planner.send_signal(signal.SIGTERM)
            planner.wait(timeout=30)
    return {"humans_in_game": humans, "steps": steps, "latency_ms_median": c.get("plan_latency_ms_median"),
            "latency_ms_p99": c.get("plan_latency_ms_p99"), "fallback_steps": c["fallback_steps"],
            "plan_timeouts": c["plan_timeouts"], "wall_s": wall, "load_1min_before": load}


def demo_rtf(steps: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(_cli("demo", "--out", tmp, "--steps", str(steps)), check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        s = json.loads((Path(tmp) / "summary.json").read_text())
    return {"steps": steps, "real_time_factor": s["real_time_factor"], "solve_ms_median": s["solve_ms_median"],
            "solve_ms_p99": s["solve_ms_p99"]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="bench_loop")
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args(argv)
    out = {"load_before": os.getloadavg(), "cases": []}
    print("state -> plan latency over Zenoh (lock-step, highway, 1 ego), horizon 30 x 0.1 s")
    print(f"{'humans':>6} {'median ms':>10} {'p99 ms':>8} {'fallback':>9}   (target: median < 10 ms, p99 < 30 ms)")
    for k in (1, 3, 6):
        r = latency_case(k, args.steps)
        out["cases"].append(r)
        print(f"{k:>6} {r['latency_ms_median']:10.2f} {r['latency_ms_p99']:8.2f} {r['fallback_steps']:9d}")
    out["demo"] = demo_rtf(args.steps)
    print(f"lock-step demo: real-time factor {out['demo']['real_time_factor']:.2f} "
          f"(simulated seconds per wall second, process start-up included)")
    out["load_after"] = os.getloadavg()
    print(f"machine load (1 min) {out['load_before'][0]:.2f} before, {out['load_after'][0]:.2f} after, "
          f"{os.cpu_count()} cores")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
