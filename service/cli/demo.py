"""``riskgame demo``: the main job.

Builds the merge scenario, starts the bridge (``riskgame sim``) and the planner service
(``riskgame serve``) as separate processes talking over Zenoh on loopback, runs about 30 s of
simulated time in lock-step, then prints a summary and writes a PNG of the trajectories and
speed profiles.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from riskgame.service.errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="run the main job: a merge co-simulation with the planner over Zenoh",
                       description="SUMO merge scenario + planner service over Zenoh (loopback), lock-step; "
                                   "prints a summary and writes a figure.")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--steps", type=int, default=300, help="steps of 0.1 s (default 300: 30 s)")
    p.add_argument("--theta-ego", type=float, default=0.0, help="the ego's theta (default 0)")
    p.add_argument("--theta-human", type=float, default=None, help="fixed human theta instead of the estimate")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="merge scenario parameter, e.g. humans=3 (repeatable)")
    p.set_defaults(func=run)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "riskgame.service.cli", *args]


def run(args) -> int:
    from riskgame.experiments import run_report
    from .watch import PlanRecorder
    from riskgame.service.zenoh_session import free_port, make_config
    from riskgame.service.keys import planner_alive_key
    from riskgame.service.zenoh_session import wait_for_liveliness

    import zenoh

    if args.steps < 1:
        raise UserError("--steps must be at least 1")
    out = Path(args.out)
    log_dir = out / "log"
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    serve_cmd = _cli("-v", "serve", "--listen", endpoint, "--scenario", "merge", "--theta-ego", str(args.theta_ego))
    if args.theta_human is not None:
        serve_cmd += ["--theta-human", str(args.theta_human)]
    sim_cmd = _cli("sim", "merge", "--connect", endpoint, "--seed", str(args.seed), "--steps", str(args.steps),
                   "--log", str(log_dir), "--wait-planners", "60", "--ssm", "--progress")
    for item in args.param:
        sim_cmd += ["--param", item]
    print(f"riskgame demo: merge scenario, seed {args.seed}, {args.steps * 0.1:.0f} s simulated, lock-step, "
          f"Zenoh on {endpoint}", flush=True)
    serve_log = open(out / "planner.log", "w")
    planner = subprocess.Popen(serve_cmd, stdout=serve_log, stderr=subprocess.STDOUT)
    try:
        with zenoh.open(make_config(connect=[endpoint])) as session:
            if not wait_for_liveliness(session, planner_alive_key("default", "ego"), 90.0):
                raise UserError(f"the planner did not come up; see {out / 'planner.log'}")
            print("  planner service is up (liveliness token seen); starting the bridge", flush=True)
            recorder = PlanRecorder(session, "default")
            t0 = time.perf_counter()
            rc = subprocess.call(sim_cmd)
            wall = time.perf_counter() - t0
            time.sleep(0.2)  # let the last plan's sample reach the recorder
            plans = recorder.snapshot()
            recorder.close()
    finally:
        planner.send_signal(signal.SIGTERM)
        try:
            planner.wait(timeout=20)
        except subprocess.TimeoutExpired:
            planner.kill()
        serve_log.close()
    if rc != 0:
        print(f"riskgame demo: the bridge exited with status {rc}", file=sys.stderr)
        return 1
    summary = run_report.summarize_run(log_dir, plans)
    summary["wall_s"] = wall
    summary["real_time_factor"] = summary["sim_time_s"] / wall if wall > 0 else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out / "plans.jsonl", "w") as fh:
        for p in plans:
            fh.write(json.dumps(p) + "\n")
    fig = run_report.plot_run(log_dir, out / "merge.png", title=f"merge, seed {args.seed}")
    print(run_report.format_summary(summary))
    print(f"  wall time {wall:.1f} s (real-time factor {summary['real_time_factor']:.2f} in lock-step)")
    print(f"  figure: {fig}\n  summary: {out / 'summary.json'}\n  run log: {log_dir}\n  planner log: {out / 'planner.log'}")
    return 0
