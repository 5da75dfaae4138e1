"""`riskgame router` and `riskgame status` as commands (no deployment file needed)."""

from __future__ import annotations

import json
import subprocess

from riskgame.service.zenoh_session import free_port

from deploy_harness import Proc, cli


def test_router_without_a_config_warns_it_is_open_and_status_reports_it(tmp_path):
    """Without --config the router is an open loopback router and says so; `riskgame status`
    finds its status queryable (security summary, links) and exits 0."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Proc("router", cli("router", "--listen", endpoint, "--world", "w1"), None, tmp_path / "router.log")
    try:
        router.wait_for(rf"listening on {endpoint}", 30)
        router.wait_for("WARNING: no access control", 5)
        router.wait_for(r"status on riskgame/w1/router/status; ready", 5)
        res = subprocess.run(cli("status", "--world", "w1", "--connect", endpoint, "--json"), capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        [status] = json.loads(res.stdout)
        assert status["role"] == "router" and status["world"] == "w1"
        assert status["config"]["access_control"] is False and status["config"]["usrpwd"] is False
        assert status["counters"]["links"] == 1  # the status command itself
        router.wait_for("link up: unauthenticated", 5)
    finally:
        assert router.stop() == 0
    router.wait_for(r"riskgame router: stopped after", 5)


def test_status_exits_1_with_one_line_when_nothing_answers():
    """A health check: no queryable in the world -> exit 1, one line on stderr."""
    res = subprocess.run(cli("status", "--world", "nobody-here", "--timeout", "0.5"), capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.strip().splitlines() == ["riskgame status: nothing answered on riskgame/nobody-here/**/status "
                                               "within 0.5 s"]


def test_router_keeps_serving_when_whoever_reads_its_output_goes_away(tmp_path):
    """`riskgame router | head`-like: the reader of its standard output closes it. The router
    (zenoh's log runs through a pipe in the process) keeps answering clients, writes no
    traceback, and stops cleanly on SIGTERM."""
    import signal

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open(tmp_path / "stderr.txt", "w") as err:
        router = subprocess.Popen(cli("router", "--listen", endpoint), stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            for line in router.stdout:
                if "; ready" in line:
                    break
            router.stdout.close()
            for _ in range(3):  # each one a link up and down to write to the closed output
                res = subprocess.run(cli("status", "--connect", endpoint, "--json"), capture_output=True, text=True,
                                     check=False, timeout=60)
                assert res.returncode == 0, res.stderr
                assert json.loads(res.stdout)[0]["counters"]["links_opened"] >= 1
        finally:
            router.send_signal(signal.SIGTERM)
            rc = router.wait(timeout=30)
    assert rc == 0
    assert "Traceback" not in (tmp_path / "stderr.txt").read_text()
