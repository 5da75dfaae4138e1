"""What ``riskgame router`` tells an operator about its clients, made from zenoh's own log.

Zenoh (1.10.2) writes its log to this process's standard output. Three kinds of its lines mislead
when read as they come, so :class:`RouterLog` rewrites them; every other line passes unchanged:

* **access-control decisions** (``--log-acl``, zenoh's TRACE level). When a client declares a key
  expression (for a subscriber, a publisher, a token), the router computes that key's whole
  permission table once, each entry a line ``<zid> on <subject> is unauthorized to Put (ingress)
  on <key>``, after a header ``ACL (ingress): caching permissions for `<key>` ...``. These tables
  are no message of anyone: a planner subscribing to the states would read as "denied Put on
  riskgame/W/state". The decisions on real messages follow, either as ``Using cached result: <zid>
  is unauthorized to ...`` or as one line of the first form outside a table. Only those are
  reported, and only the denied ones a client sent (ingress), one line
  ``riskgame router: DENIED <identity> (zid Z): <message> on <key> [N so far]`` per (client,
  message, key) at most every :data:`DENIAL_REPEAT_S` seconds. Tables, allowed decisions and egress
  decisions (what the router does not forward to a client) are dropped.
* **a client matching no access-control subject**: zenoh logs ``<zid> did not match any configured
  ACL subject`` at INFO, without naming the client. It becomes one ``WARNING`` line after the
  client's ``link up`` line, with its certificate name and why it matches nothing (e.g. planner-ego's
  password with planner-ego2's certificate).
* **``ERROR ... Unknown token id=N``**: the router got the withdrawal of a liveliness token it
  never registered, which is what happens when the access control denied the token's declaration
  and the client later undeclares it (explicitly, or by dropping the token as it stops). It becomes
  one line saying so, without ERROR: explained rather than dropped, since it is the trace of a
  refused token, the only one without ``--log-acl``.

The riskgame router's own ``link up``/``link down`` lines go through the same stream (they are
printed to the same standard output), so they come after zenoh's lines about the same client.
A router killed with SIGKILL loses what was still in the pipe (its last lines at most).
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from dataclasses import dataclass
from typing import Self

# a client's denials of one message on one key: the first at once, then one line per this many seconds
DENIAL_REPEAT_S = 10.0
# a client zenoh reported as matching no subject, whose link event never came: reported after this
UNMATCHED_WAIT_S = 2.0

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
TOKEN_TARGET = "zenoh::net::routing::hat::broker::token"

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LINE = re.compile(r"^\S+\s+(?P<level>TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:(?P<tname>\S+)\s+)?ThreadId\((?P<tid>\d+)\)\s+"
                   r"(?P<target>[\w:]+): (?P<msg>.*)$")
_TABLE = re.compile(r"^ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>[^`]*)`")
_DIRECT = re.compile(r"^(?P<zid>[0-9a-f]+) on (?P<subject>.+?) is (?P<un>un)?authorized to (?P<action>.+?) "
                     r"\((?P<flow>ingress|egress)\) on (?P<key>\S+)$")
_CACHED = re.compile(r"^Using cached result: (?P<zid>[0-9a-f]+) is (?P<un>un)?authorized to (?P<action>.+?) "
                     r"\((?P<flow>ingress|egress)\) on (?P<key>\S+)$")
_UNMATCHED = re.compile(r"^(?P<zid>[0-9a-f]+) did not match any configured ACL subject")
_UNKNOWN_TOKEN = re.compile(r"^Unknown token id=(?P<id>\d+)")
_CN = re.compile(r"CertCommonName\(([^)]*)\)")
_USER = re.compile(r"Username\(([^)]*)\)")

# riskgame router's own link lines (router.link_line writes them)
LINK_LINE = re.compile(r"^riskgame router: link (?P<dir>up|down): (?P<who>\S+) \(zid (?P<zid>[0-9a-f]+)\) "
                       r"from (?P<remote>\S+)$")

# zenoh's action names -> the message names of the ACL configuration (access_control/rules/messages)
_MESSAGES = {
    "put": "put", "delete": "delete", "query": "query", "get": "query", "reply": "reply",
    "subscriber": "declare_subscriber", "declare subscriber": "declare_subscriber",
    "queryable": "declare_queryable", "declare queryable": "declare_queryable",
    "liveliness token": "liveliness_token", "liveliness query": "liveliness_query",
    "declare liveliness subscriber": "declare_liveliness_subscriber",
}


def message_name(action: str) -> str:
    """zenoh's action text (``Put``, ``Declare/Undeclare Subscriber``, ``Liveliness Token``) as
    the ACL configuration names the message (``put``, ``declare_subscriber``, ``liveliness_token``)."""
    text = action.strip().lower().removeprefix("declare/undeclare ")
    return _MESSAGES.get(text, text.replace(" ", "_").replace("/", "_"))


def link_line(up: bool, who: str, zid: str, remote: str) -> str:
    """The router's line for a client link that came up or went down (parsed back by :class:`RouterLog`)."""
    return f"riskgame router: link {'up' if up else 'down'}: {who} (zid {zid}) from {remote}"


def unmatched_reason(cert_name: str | None, subjects: list[dict]) -> str:
    """Why a client with certificate common name ``cert_name`` matches none of ``subjects``
    (the ``access_control/subjects`` of the router's configuration); it authenticated, so its
    user name is one of the dictionary's, with the right password."""
    if not cert_name:
        return "it presented no certificate name"
    by_cert = [s for s in subjects if cert_name in (s.get("cert_common_names") or [])]
    if not by_cert:
        return f"no identity has the certificate common name {cert_name}"
    users = sorted({u for s in by_cert for u in (s.get("usernames") or [])})
    if users:
        return (f"its certificate is {cert_name} but its user name is not {' or '.join(users)} "
                "(a client's user name must be its certificate's common name)")
    return f"its certificate {cert_name} names an identity, but not from this interface or protocol"


@dataclass
class _Client:
    cert_name: str | None = None  # from the link (zenoh's link auth identifier: the certificate's CN)
    acl_cert: str | None = None  # from the access control's subject text (TRACE only)
    acl_user: str | None = None
    remote: str | None = None
    unmatched_at: float | None = None  # zenoh said it matches no subject (monotonic time), not yet reported
    unmatched: bool = False


class RouterLog:
    """Rewrites the router's output stream line by line (see the module docstring); thread-safe.

    ``subjects``: the access-control subjects of the configuration (to say why a client matches
    none). ``clock``: monotonic seconds (a parameter for tests).
    """

    def __init__(self, subjects: list[dict] | None = None, clock=time.monotonic):
        self._subjects = list(subjects or [])
        self._clock = clock
        self._lock = threading.Lock()
        self._clients: dict[str, _Client] = {}
        self._tables: dict[str, tuple[str, str, set[str]]] = {}  # thread id -> (flow, key, actions seen)
        self._denials: dict[tuple[str, str, str], list] = {}  # (zid, message, key) -> [count, last line time]
        self.counters = {"denied": 0, "unmatched_clients": 0, "unknown_tokens": 0}

    # -------------------------------------------------------------------------- public
    def feed(self, line: str) -> list[str]:
        """The lines to write for one input line (none, itself, or rewritten ones)."""
        with self._lock:
            out = self._feed(_ANSI.sub("", line.rstrip("\r\n")))
            out.extend(self._overdue())
            return out

    def tick(self) -> list[str]:
        """Lines due without new input (a client that matches no subject and never linked up)."""
        with self._lock:
            return self._overdue()

    # ------------------------------------------------------------------------- parsing
    def _client(self, zid: str) -> _Client:
        return self._clients.setdefault(zid, _Client())

    def _feed(self, line: str) -> list[str]:
        m = LINK_LINE.match(line)
        if m:
            return self._link(line, m)
        m = _LINE.match(line)
        if not m:
            return [line]
        target, msg, tid = m.group("target"), m.group("msg"), m.group("tid")
        if target == ACL_TARGET:
            return self._acl(line, msg, tid)
        self._tables.pop(tid, None)
        if target == TOKEN_TARGET and m.group("level") == "ERROR":
            t = _UNKNOWN_TOKEN.match(msg)
            if t:
                self.counters["unknown_tokens"] += 1
                return [(f"riskgame router: a client withdrew a liveliness token the router never registered "
                         f"(zenoh: Unknown token id={t.group('id')}): expected after the access control denied "
                         "that token (with --log-acl: a DENIED ... liveliness_token line); not a fault")]
        return [line]

    def _link(self, line: str, m: re.Match) -> list[str]:
        zid = m.group("zid")
        client = self._client(zid)
        client.cert_name = None if m.group("who") == "unauthenticated" else m.group("who")
        client.remote = m.group("remote")
        out = [line]
        if m.group("dir") == "up":
            if client.unmatched_at is not None:
                out.append(self._unmatched_line(zid, client))
        else:
            self._clients.pop(zid, None)
            for k in [k for k in self._denials if k[0] == zid]:
                del self._denials[k]
        return out

    def _acl(self, line: str, msg: str, tid: str) -> list[str]:
        m = _TABLE.match(msg)
        if m:
            self._tables[tid] = (m.group("flow"), m.group("key"), set())
            return []
        m = _DIRECT.match(msg)
        if m:
            client = self._client(m.group("zid"))
            cert, user = _CN.search(m.group("subject")), _USER.search(m.group("subject"))
            client.acl_cert = cert.group(1) if cert else client.acl_cert
            client.acl_user = user.group(1) if user else client.acl_user
            table = self._tables.get(tid)
            action = message_name(m.group("action"))
            if table and table[0] == m.group("flow") and table[1] == m.group("key") and action not in table[2]:
                table[2].add(action)  # an entry of the permission table: no message
                return []
            self._tables.pop(tid, None)
            return self._decision(m, action)
        self._tables.pop(tid, None)
        m = _CACHED.match(msg)
        if m:
            return self._decision(m, message_name(m.group("action")))
        m = _UNMATCHED.match(msg)
        if m:
            zid = m.group("zid")
            client = self._client(zid)
            client.unmatched, client.unmatched_at = True, self._clock()
            if client.remote is not None:  # its link is already up
                return [self._unmatched_line(zid, client)]
            return []
        return [line]

    def _decision(self, m: re.Match, message: str) -> list[str]:
        if not m.group("un") or m.group("flow") != "ingress":
            return []  # allowed, or the router not forwarding something to a client: no attempt of its
        zid, key = m.group("zid"), m.group("key")
        self.counters["denied"] += 1
        now = self._clock()
        entry = self._denials.setdefault((zid, message, key), [0, None])
        entry[0] += 1
        if entry[1] is not None and now - entry[1] < DENIAL_REPEAT_S:
            return []
        entry[1] = now
        return [f"riskgame router: DENIED {self._identity(zid)} (zid {zid}): {message} on {key} [{entry[0]} so far]"]

    def _identity(self, zid: str) -> str:
        c = self._clients.get(zid) or _Client()
        cert = c.acl_cert or c.cert_name
        if c.acl_user is not None and c.acl_user != cert:
            who = f"certificate {cert or '?'} with user {c.acl_user}"
        else:
            who = cert or "unknown client"
        return who + (" (no identity)" if c.unmatched else "")

    def _unmatched_line(self, zid: str, client: _Client) -> str:
        client.unmatched_at = None
        self.counters["unmatched_clients"] += 1
        if client.remote is None:
            return (f"riskgame router: WARNING: a client (zid {zid}) matches no access-control identity; "
                    "everything it sends is denied")
        return (f"riskgame router: WARNING: {client.cert_name or 'unauthenticated'} (zid {zid}) from {client.remote} "
                f"matches no access-control identity: {unmatched_reason(client.cert_name, self._subjects)}; "
                "everything it sends is denied")

    def _overdue(self) -> list[str]:
        now = self._clock()
        return [self._unmatched_line(zid, c) for zid, c in list(self._clients.items())
                if c.unmatched_at is not None and now - c.unmatched_at >= UNMATCHED_WAIT_S]


class StdoutFilter:
    """Runs this process's standard output (file descriptor 1, where zenoh logs) through a
    :class:`RouterLog`: a pipe takes fd 1's place, a thread reads it and writes the filtered lines
    to the original standard output. :meth:`close` puts fd 1 back and writes what is left.

    A line the filter fails on is written unchanged: the filter never loses the router's output.
    If the original standard output goes away (a closed pipe), the thread keeps reading and drops
    the lines, so that no zenoh thread ever blocks on a full pipe.
    """

    def __init__(self, log: RouterLog):
        self._log = log
        sys.stdout.flush()
        self._out = os.fdopen(os.dup(1), "w", encoding="utf-8", errors="replace", buffering=1)
        self._saved = os.dup(1)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        self._write_lock = threading.Lock()
        self._thread = threading.Thread(target=self._pump, args=(read_fd,), name="riskgame-router-log", daemon=True)
        self._thread.start()

    def _write(self, lines: list[str]) -> None:
        if lines:
            with self._write_lock:
                if self._out is None:
                    return
                try:
                    self._out.write("".join(line + "\n" for line in lines))
                except (OSError, ValueError):  # the reader of our output went away: keep draining the pipe,
                    self._out = None  # or zenoh's threads would block on a full one

    def _pump(self, read_fd: int) -> None:
        with os.fdopen(read_fd, "r", encoding="utf-8", errors="replace", newline="\n") as stream:
            for line in stream:
                try:
                    out = self._log.feed(line)
                except Exception:  # noqa: BLE001 - never lose a line to a bug of the filter
                    out = [line.rstrip("\n")]
                self._write(out)

    def tick(self) -> None:
        self._write(self._log.tick())

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        sys.stdout.flush()
        os.dup2(self._saved, 1)  # the pipe's last write end closes: the thread reads to its end
        os.close(self._saved)
        self._thread.join(timeout=5)
        with self._write_lock:
            if self._out is not None:
                try:
                    self._out.close()
                except OSError:
                    pass
                self._out = None
