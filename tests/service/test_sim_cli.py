"""`riskgame sim`'s SUMO options as a user types them: --gui (sumo-gui through traci; a
one-line error without a display), --ego-driver sumo, --ssm, --fcd-output."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from riskgame.service.zenoh_session import free_port


def listen():
    return ("--listen", f"tcp/127.0.0.1:{free_port()}")


def sim(*args, env=None, prefix=()):
    cmd = [*prefix, sys.executable, "-m", "riskgame.service.cli", "sim", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)


def test_gui_without_a_display_is_one_line_and_status_2(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = sim("merge", "--gui", "--steps", "5", "--log", str(tmp_path), env=env)
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "--gui" in err[0] and "needs a display" in err[0] and "Traceback" not in r.stderr


def test_reference_ego_with_ssm_and_fcd(tmp_path):
    fcd = tmp_path / "fcd.xml"
    r = sim("merge", "--ego-driver", "sumo", "--ssm", "--steps", "40", "--log", str(tmp_path / "log"),
            "--fcd-output", str(fcd), *listen())
    assert r.returncode == 0, r.stderr
    assert "egos driven by SUMO (reference), SSM on, libsumo" in r.stdout and "0 caused by an ego" in r.stdout
    assert "drivability: |a_x| max" in r.stdout and "SSM conflicts 0" in r.stdout
    meta = json.loads((tmp_path / "log" / "run.json").read_text())
    assert meta["bridge"]["ego_driver"] == "sumo" and meta["bridge"]["ssm"] is True
    assert (tmp_path / "log" / "ssm.xml").is_file() and (tmp_path / "log" / "collisions.csv").is_file()
    assert fcd.read_text().count("<timestep") >= 39


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run (a virtual display) for sumo-gui")
def test_gui_runs_the_same_cosimulation_in_sumo_gui(tmp_path):
    a = sim("merge", "--gui", "--ego-driver", "sumo", "--steps", "40", "--log", str(tmp_path / "gui"),
            *listen(), prefix=("xvfb-run", "-a"))
    assert a.returncode == 0, a.stderr
    b = sim("merge", "--ego-driver", "sumo", "--steps", "40", "--log", str(tmp_path / "lib"), *listen())
    assert b.returncode == 0, b.stderr
    meta = json.loads((tmp_path / "gui" / "run.json").read_text())
    assert meta["bridge"]["backend"] == "traci" and meta["sumo_args"][0].endswith("sumo-gui")
    assert (tmp_path / "gui" / "trajectories.csv").read_bytes() == (tmp_path / "lib" / "trajectories.csv").read_bytes()
