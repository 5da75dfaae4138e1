"""End to end: real SUMO (libsumo) and real Zenoh on loopback, bridge and planner as separate
processes, as a user runs them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from riskgame.service import keys
from riskgame.service.cli.watch import PlanRecorder
from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config
from riskgame.sumo_scenarios.runlog import read_events, read_run_json


def cli(*args):
    return [sys.executable, "-m", "riskgame.service.cli", *args]


def run_demo(tmp_path, seed, steps):
    out = tmp_path / f"demo{seed}"
    res = subprocess.run(cli("demo", "--out", str(out), "--seed", str(seed), "--steps", str(steps)),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((out / "summary.json").read_text()), res.stdout


def check_merge(summary, steps):
    assert summary["merged"] and summary["merge_before_ramp_end"], summary
    assert summary["collisions"] == 0, summary["collision_events"]
    # a plan drove every step but the first (the ego departs at step 1)
    assert summary["plans_applied"] == steps - 1 and summary["fallback_steps"] == 0, summary
    assert summary["fallback_plans"] == 0


def test_demo_merges_without_collision_and_plans_every_step(tmp_path):
    """`riskgame demo` (the README's first command), shortened: the ego merges, no collision."""
    summary, stdout = run_demo(tmp_path, seed=0, steps=200)
    check_merge(summary, 200)
    assert "merged: yes" in stdout and (tmp_path / "demo0" / "merge.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_merge_over_several_seeds(tmp_path, seed):
    summary, _ = run_demo(tmp_path, seed=seed, steps=300)
    check_merge(summary, 300)


def test_killing_the_planner_makes_the_bridge_fall_back_and_a_restart_resumes(tmp_path):
    """Real time at 4x: kill -9 the planner mid-run, the ego is driven by SUMO; a new planner
    process takes over and the run completes with its whole log."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_dir = tmp_path / "log"
    serve = cli("serve", "--connect", endpoint)
    with zenoh.open(make_config(listen=[endpoint])) as session, \
            LivelinessWatch(session, keys.planner_alive_wildcard("default")) as alive:
        rec = PlanRecorder(session, "default")
        planner = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert alive.wait_alive(60.0)
        sim = subprocess.Popen(cli("sim", "merge", "--connect", endpoint, "--realtime", "--rate", "4",
                                   "--steps", "400", "--log", str(log_dir)),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 60
        while len(rec.snapshot()) < 60 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(rec.snapshot()) >= 60
        planner.send_signal(signal.SIGKILL)
        planner.wait()
        assert alive.wait_gone(15.0)
        n_at_kill = len(rec.snapshot())
        time.sleep(1.0)  # ~40 steps driven by SUMO
        planner = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out, _ = sim.communicate(timeout=120)
        planner.send_signal(signal.SIGTERM)
        planner.wait(timeout=20)
        rec.close()
        assert sim.returncode == 0, out
        assert len(rec.snapshot()) > n_at_kill + 20  # the restarted planner planned
    kinds = [(e.kind, e.vehicle) for e in read_events(log_dir)]
    assert ("fallback", "ego") in kinds
    first_fallback = kinds.index(("fallback", "ego"))
    assert ("resume", "ego") in kinds[first_fallback:]
    counts = read_run_json(log_dir)["counts"]
    assert counts["steps"] == 400 and counts["fallback_steps"] > 10 and counts["collisions"] == 0
