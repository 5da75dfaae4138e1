"""The runbook's trial (deploy/README.md, the block between the `trial` markers), run as written:
from an empty folder, with the shipped scripts and files, real processes over loopback."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess

import pytest
from deploy_harness import DEPLOY, REPO, openssl_missing
from riskgame.service.zenoh_session import free_port

README = DEPLOY / "README.md"


def trial_script() -> str:
    """The shell block of the runbook's trial, exactly as the runbook shows it."""
    text = README.read_text()
    m = re.search(r"<!-- trial -->\n```sh\n(?P<script>.*?)```\n<!-- /trial -->", text, re.DOTALL)
    assert m, f"{README}: no ```sh block between <!-- trial --> and <!-- /trial -->"
    return m.group("script")


def run_trial(folder, timeout: float) -> subprocess.CompletedProcess:
    """``sh -eu`` on the trial in ``folder``, with this checkout as RISKGAME and a free PORT (its
    own process group: whatever it leaves running is stopped afterwards)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RISKGAME") and k not in ("PORT", "STEPS")}
    env.update(RISKGAME=str(REPO), PORT=str(free_port()), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(["sh", "-eu", "-c", trial_script()], cwd=folder, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise AssertionError(f"the trial took over {timeout} s:\n{out[-4000:]}") from None
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)  # anything of the trial still running
        except ProcessLookupError:
            pass
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


def check_trial(folder, steps: int, timeout: float) -> None:
    """Run the trial and check what the runbook says one sees (``steps``: the run's length)."""
    res = run_trial(folder, timeout)
    trial = folder / "riskgame-trial"
    logs = {p.name: p.read_text() for p in trial.glob("*.log")}
    assert res.returncode == 0, res.stdout[-4000:] + "\n".join(f"--- {k}\n{v[-2000:]}" for k, v in logs.items())
    out = res.stdout

    # the test material: user = certificate name = identity; secrets readable by their owner only
    users = dict(line.split(":", 1) for line in (trial / "zenoh-users.txt").read_text().splitlines())
    assert set(users) == {"bridge", "viewer", "planner-ego", "planner-ego2"}
    for ident, password in users.items():
        env_file = (trial / f"{ident}.env").read_text()
        assert env_file == f"RISKGAME_IDENTITY={ident}\nRISKGAME_ZENOH_PASSWORD={password}\n"
        assert re.fullmatch(r"[0-9a-f]{32}", password)
        for secret in (trial / f"{ident}.env", trial / "tls" / f"{ident}-key.pem"):
            assert stat.S_IMODE(secret.stat().st_mode) == 0o600, secret
    assert stat.S_IMODE((trial / "zenoh-users.txt").stat().st_mode) == 0o600
    # the installed viewer.env (deploy/systemd/env/viewer.env.example) names the same two variables
    example = dict(line.split("=", 1) for line in (DEPLOY / "systemd" / "env" / "viewer.env.example").read_text()
                   .splitlines() if line and not line.startswith("#"))
    assert set(example) == {"RISKGAME_IDENTITY", "RISKGAME_ZENOH_PASSWORD"} and example["RISKGAME_IDENTITY"] == "viewer"

    # the co-simulation ran to its end, planned by the planner, watched by the viewer
    assert re.search(rf"^riskgame sim: done: {steps} steps, ", out, re.MULTILINE), out[-3000:]
    assert len(re.findall(r"^ego step +\d+ ", logs["watch.log"], re.MULTILINE)) == 5, logs["watch.log"]
    bridge = json.loads((trial / "run" / "bridge_status.json").read_text())["counters"]
    assert bridge["plans_received"] == steps - 1 and bridge["fallback_steps"] == 0, bridge
    # `riskgame status` as the viewer: the router and the planner answered
    assert re.search(r"^router +\S+ +up .* links \(", out, re.MULTILINE), out[-3000:]
    assert re.search(rf"^planner +ego +up .* states, (1 before the ego appeared, )?{steps - 1} plans \(0 fallback\)", out,
                     re.MULTILINE), out[-3000:]

    # the router saw each process by its identity, and nothing denied, nothing of no identity
    router = logs["router.log"]
    for ident in ("planner-ego", "viewer", "bridge"):
        assert re.search(rf"^riskgame router: link up: {ident} \(zid [0-9a-f]+\) from tls/127\.0\.0\.1:\d+$",
                         router, re.MULTILINE), router
    assert "DENIED" not in router and "WARNING" not in router and "ERROR" not in router, router


def test_the_runbooks_trial_runs_as_written(tmp_path):
    """The trial as the runbook shows it, its run length (200 steps) included: certificates,
    passwords, router, planner, watch, co-simulation, status (10-20 s)."""
    why = openssl_missing()
    if why:
        pytest.skip(why)
    check_trial(tmp_path, steps=200, timeout=300)
