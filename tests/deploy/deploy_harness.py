"""Run the files of ``deploy/`` on loopback: a test PKI, a user dictionary, real processes.

The deployment files are loaded as they ship; what differs per test run comes in through the
two documented mechanisms: environment variables named in the files' strings
(``RISKGAME_TLS_DIR``, ``RISKGAME_USERS``, ``RISKGAME_IDENTITY``, ``RISKGAME_ZENOH_PASSWORD``)
and endpoints on the command line (``--listen``/``--connect`` with a free loopback port).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from riskgame.service.zenoh_session import free_port, make_config

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
ROUTER_CONFIG = DEPLOY / "zenoh" / "router.json5"
CLIENT_CONFIG = DEPLOY / "zenoh" / "client.json5"
MAKE_CERTS = DEPLOY / "make-test-certs.sh"
BASE_IDENTITIES = ("router", "bridge", "viewer", "planner-ego", "planner-ego2")


def openssl_missing() -> str | None:
    """Why the PKI cannot be made here, or None."""
    if shutil.which("openssl") is None:
        return "openssl not installed: deploy/make-test-certs.sh needs it (apt-get install -y openssl)"
    return None


def make_certs(out: Path, identities=BASE_IDENTITIES) -> Path:
    res = subprocess.run(["sh", str(MAKE_CERTS), str(out), *identities], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    return out


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "riskgame.service.cli", *args]


class Proc:
    """A child process whose output lines are collected by a thread."""

    def __init__(self, name: str, argv: list[str], env: dict, log_path: Path | None = None):
        self.name, self.argv = name, argv
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._log = open(log_path, "a", encoding="utf-8") if log_path else None
        self.popen = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      errors="replace", bufsize=1)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            line = line.rstrip("\n")
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()
            if self._log:
                self._log.write(line + "\n")
                self._log.flush()
        with self._cond:
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        """The first output line matching ``pattern`` (regex); AssertionError after ``timeout``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or (self.popen.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"{self.name}: no line matching {pattern!r} within {timeout} s "
                                         f"(exit {self.popen.poll()}):\n{chr(10).join(self.lines[-40:])}")
                self._cond.wait(min(left, 0.2))

    def count(self, pattern: str) -> int:
        rx = re.compile(pattern)
        with self._cond:
            return sum(1 for line in self.lines if rx.search(line))

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def wait(self, timeout: float) -> int:
        rc = self.popen.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return rc

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit status."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=10)
        self._reader.join(timeout=5)
        if self._log:
            self._log.close()
            self._log = None
        return self.popen.returncode


class Deployment:
    """One router and its clients on loopback, all from the files in ``deploy/``."""

    def __init__(self, root: Path, tls_dir: Path, identities=BASE_IDENTITIES):
        self.root = root
        self.tls_dir = tls_dir
        self.passwords = {i: secrets.token_urlsafe(16) for i in identities if i != "router"}
        self.users = root / "zenoh-users.txt"
        self.users.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        self.users.chmod(0o600)
        self.port = free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.procs: list[Proc] = []
        self.sessions: list[zenoh.Session] = []
        self.router: Proc | None = None

    # ------------------------------------------------------------------------ environment
    def variables(self, identity: str | None = None, password: str | None = None, tls_dir: Path | None = None) -> dict:
        """The variables the deployment files name, for ``identity`` (None: the router's)."""
        out = {"RISKGAME_TLS_DIR": str(tls_dir or self.tls_dir), "RISKGAME_USERS": str(self.users)}
        if identity is not None:
            out["RISKGAME_IDENTITY"] = identity
            out["RISKGAME_ZENOH_PASSWORD"] = self.passwords.get(identity, "") if password is None else password
        return out

    def env(self, identity: str | None = None, **kw) -> dict:
        env = {k: v for k, v in os.environ.items() if not k.startswith("RISKGAME_")}
        env.update(self.variables(identity, **kw))
        env.setdefault("PYTHONUNBUFFERED", "1")
        return env

    # ------------------------------------------------------------------------- processes
    def start(self, name: str, argv: list[str], env: dict) -> Proc:
        proc = Proc(name, argv, env, self.root / f"{name}.log")
        self.procs.append(proc)
        return proc

    def start_router(self, *extra: str, listen: str | None = None, log_acl: bool = True) -> Proc:
        args = ["router", "--config", str(ROUTER_CONFIG), "--listen", listen or self.endpoint, *extra]
        if log_acl:
            args.append("--log-acl")
        self.router = self.start("router", cli(*args), self.env())
        self.router.wait_for(r"riskgame router: .*; ready", 30)
        return self.router

    def restart_router(self, *extra: str, down_s: float = 0.0) -> Proc:
        old = self.router
        assert old is not None
        old.stop()
        time.sleep(down_s)
        n = sum(1 for p in self.procs if p.name.startswith("router"))
        args = old.argv[3:]  # after python -m riskgame.service.cli
        self.router = self.start(f"router{n}", cli(*args), self.env())
        self.router.wait_for(r"riskgame router: .*; ready", 30)
        return self.router

    def client_args(self, connect: str | None = None) -> list[str]:
        return ["--zenoh-config", str(CLIENT_CONFIG), "--connect", connect or self.endpoint]

    def serve(self, ego: str = "ego", *extra: str, connect: str | None = None, identity: str | None = None,
              name: str | None = None) -> Proc:
        identity = identity or f"planner-{ego}"
        return self.start(name or f"serve-{ego}", cli("-v", "serve", "--ego", ego, *self.client_args(connect), *extra),
                          self.env(identity))

    def sim(self, scenario: str, *extra: str, connect: str | None = None, name: str = "sim") -> Proc:
        return self.start(name, cli("-v", "sim", scenario, *self.client_args(connect), *extra), self.env("bridge"))

    # ------------------------------------------------------------------ in-process clients
    def client_config(self, identity: str, password: str | None = None, tls_dir: Path | None = None,
                      connect: str | None = None) -> zenoh.Config:
        return make_config(None, connect=[connect or self.endpoint], config_file=CLIENT_CONFIG,
                           variables=self.variables(identity, password, tls_dir))

    def session(self, identity: str, **kw) -> zenoh.Session:
        s = zenoh.open(self.client_config(identity, **kw))
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in self.sessions:
            try:
                s.close()
            except Exception:
                pass
        for p in reversed(self.procs):
            p.stop(timeout=10)


def planner_ready(proc: Proc, timeout: float = 120.0) -> None:
    proc.wait_for(r"riskgame serve: planning for ego", timeout)


# `riskgame router --log-acl`: one real denial (service/cli/router_log.py), the whole line
DENIED = re.compile(r"^riskgame router: DENIED (?P<who>.+?) \(zid (?P<zid>[0-9a-f]+)\): (?P<message>\w+) "
                    r"on (?P<key>\S+) \[(?P<n>\d+) so far\]$")


def denied_line(who: str, zid, message: str, key: str) -> str:
    """A regex for the router's DENIED line of exactly this identity, session, message and key
    (anchored: riskgame/default/plan/ego does not match plan/ego2)."""
    return (rf"^riskgame router: DENIED {re.escape(who)} \(zid {zid}\): {re.escape(message)} on {re.escape(key)} "
            r"\[\d+ so far\]$")


def denials(proc: Proc) -> set[tuple[str, str, str, str]]:
    """Every (identity, zid, message, key) the router reported denied."""
    return {(m["who"], m["zid"], m["message"], m["key"]) for m in map(DENIED.match, proc.lines) if m}
