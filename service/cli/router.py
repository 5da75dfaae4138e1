"""``riskgame router``: a Zenoh router in this process (no zenohd binary needed).

Opens a session in mode ``router`` from a json5 file (deployments: ``deploy/zenoh/router.json5``:
TLS with client certificates, user/password authentication, access control), prints the
endpoints it listens on, logs each client link that comes and goes (with its certificate's common
name), answers ``riskgame/<world>/router/status`` and runs until SIGINT/SIGTERM. Zenoh's own log
goes through :class:`~riskgame.service.cli.router_log.RouterLog`: with ``--log-acl`` it reports the
messages the access control really denied (not the permission tables zenoh logs when a client
declares a key), and a client that matches no access-control identity is one WARNING line.

``--planner-ego EGO`` adds the access-control identity ``planner-EGO`` (certificate common name
and user name), which may publish the plans and cross-checks of EGO only: the same three rules,
subject and policy the deployment file writes out for ``ego`` and ``ego2``
(:func:`planner_acl`).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time

from riskgame.service.errors import UserError

from .router_log import RouterLog, StdoutFilter, link_line

_LOG = logging.getLogger(__name__)

# zenoh's own log: INFO shows the listen address, clients that match no ACL subject, TLS failures
ZENOH_LOG = "info"
# --log-acl: the access control's decisions (zenoh's TRACE level); RouterLog keeps the real denials
ZENOH_ACL_LOG = "info,zenoh::net::routing::interceptor::access_control=trace"


def add_parser(sub) -> None:
    p = sub.add_parser("router", help="run a Zenoh router (TLS, authentication, access control from a file)",
                       description="Run a Zenoh router in this process until SIGINT/SIGTERM. Clients (bridge, "
                                   "planners, viewers) connect to it; deploy/zenoh/router.json5 secures it.")
    p.add_argument("--config", metavar="FILE",
                   help="zenoh json5 router config (deploy/zenoh/router.json5); ${NAME} in its strings is "
                        "taken from the environment. Without it: an open router on tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, replacing the file's (repeatable), e.g. tls/127.0.0.1:7447")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable)")
    p.add_argument("--world", action="append", default=[], metavar="WORLD",
                   help="answer riskgame/WORLD/router/status (repeatable; default: default)")
    p.add_argument("--planner-ego", action="append", default=[], metavar="EGO",
                   help="admit the identity planner-EGO, which may publish EGO's plans (repeatable)")
    p.add_argument("--log-acl", action="store_true",
                   help="log every message the access control denies: one line per client, message and key "
                        "every 10 s, with a count (zenoh trace, filtered; RUST_LOG overrides the levels)")
    p.set_defaults(func=run)


# ------------------------------------------------------------------------------ access control


def planner_acl(ego: str) -> dict[str, list[dict]]:
    """The access-control entries of the identity ``planner-<ego>``.

    Its certificate common name and user name are both ``planner-<ego>``; it may put
    ``riskgame/*/plan/<ego>`` and ``riskgame/*/verify/<ego>``, answer
    ``riskgame/*/planner/<ego>/status`` and hold ``riskgame/*/planner/<ego>/alive``, besides what
    every planner may do (the shared rules ``receive``, ``answer-status-queries`` and
    ``planner-subscribe-states`` of the deployment file).
    """
    from riskgame.service.keys import validate_chunk

    validate_chunk("ego", ego)
    ident = f"planner-{ego}"
    rules = [
        {"id": f"{ident}-put", "permission": "allow", "flows": ["ingress"],
         "messages": ["put"], "key_exprs": [f"riskgame/*/plan/{ego}", f"riskgame/*/verify/{ego}"]},
        {"id": f"{ident}-status", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_queryable", "reply"], "key_exprs": [f"riskgame/*/planner/{ego}/status"]},
        {"id": f"{ident}-alive", "permission": "allow", "flows": ["ingress"],
         "messages": ["liveliness_token"], "key_exprs": [f"riskgame/*/planner/{ego}/alive"]},
    ]
    subjects = [{"id": ident, "cert_common_names": [ident], "usernames": [ident]}]
    policies = [{"id": ident, "subjects": [ident],
                 "rules": ["receive", "answer-status-queries", "planner-subscribe-states", *(r["id"] for r in rules)]}]
    return {"rules": rules, "subjects": subjects, "policies": policies}


def add_planner_identities(conf, egos) -> list[str]:
    """Add :func:`planner_acl` of each ego to ``conf``'s access control; the egos added.

    An ego whose identity the configuration already has is skipped. Raises :class:`UserError`
    if the configuration has no access control enabled, or an ego is not a valid key chunk.
    """
    import zenoh

    from riskgame.service.keys import InvalidKeyChunk

    if not egos:
        return []
    try:
        wanted = {ego: planner_acl(ego) for ego in egos}
    except InvalidKeyChunk as exc:
        raise UserError(f"--planner-ego: {exc}") from None
    acl = json.loads(conf.get_json("access_control"))
    if not acl.get("enabled"):
        raise UserError("--planner-ego needs a config whose access_control is enabled (deploy/zenoh/router.json5)")
    for part in ("rules", "subjects", "policies"):
        acl[part] = list(acl.get(part) or [])
    have = {s.get("id") for s in acl["subjects"]}
    added = []
    for ego, entries in wanted.items():
        if entries["subjects"][0]["id"] in have:
            continue
        for part in ("rules", "subjects", "policies"):
            acl[part].extend(entries[part])
        added.append(ego)
    try:
        for part in ("rules", "subjects", "policies"):
            conf.insert_json5(f"access_control/{part}", json.dumps(acl[part]))
    except zenoh.ZError as exc:
        raise UserError(f"--planner-ego: {' '.join(str(exc).split())[:300]}") from None
    return added


def security_summary(conf) -> dict:
    """What the configuration secures: link protocols, TLS client certificates, usrpwd, ACL."""
    tls = json.loads(conf.get_json("transport/link/tls"))
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    acl = json.loads(conf.get_json("access_control"))
    return {
        "protocols": json.loads(conf.get_json("transport/link/protocols")),
        "tls_client_certificates": bool(tls.get("enable_mtls")),
        "usrpwd": bool(usrpwd.get("dictionary_file")),
        "access_control": bool(acl.get("enabled")),
        "default_permission": acl.get("default_permission"),
        "subjects": sorted(s.get("id", "") for s in (acl.get("subjects") or [])),
    }


# ----------------------------------------------------------------------------------- running


def listening_on(session, configured: list[str]) -> list[str]:
    """The locators the router listens on (its admin space), else the configured endpoints."""
    try:
        for reply in session.get(f"@/{session.zid()}/router", timeout=2.0):
            if reply.ok is not None:
                locators = json.loads(reply.ok.payload.to_bytes()).get("locators")
                if locators:
                    return [str(x) for x in locators]
    except Exception:  # admin space off or not readable: fall back on the configuration
        pass
    return configured


class RouterStatus:
    """The router's ``riskgame.status/1``: its security settings, links, live tokens per world."""

    def __init__(self, session, worlds, config: dict, log_counters: dict | None = None):
        from riskgame.service import keys
        from riskgame.service.zenoh_session import LivelinessWatch, status_queryable

        self._session, self._config = session, config
        self._started = time.monotonic()
        self._lock = threading.Lock()
        self.counters = {"links_opened": 0, "links_closed": 0}
        self._log_counters = log_counters if log_counters is not None else {}
        self._watches = {w: LivelinessWatch(session, f"{keys.PREFIX}/{w}/**") for w in worlds}
        self._queryables = [status_queryable(session, f"{keys.PREFIX}/{w}/router/status",
                                             lambda w=w: self.status(w)) for w in worlds]

    def link_event(self, opened: bool) -> None:
        with self._lock:
            self.counters["links_opened" if opened else "links_closed"] += 1

    def status(self, world: str) -> dict:
        links = []
        for link in self._session.info.links():
            links.append({"zid": str(link.zid), "identity": link.auth_identifier, "remote": str(link.dst),
                          "interfaces": list(link.interfaces)})
        with self._lock:
            counters = dict(self.counters)
        # from RouterLog: denied messages seen (--log-acl), clients of no identity, withdrawn unknown tokens
        counters.update({f"log_{k}": v for k, v in dict(self._log_counters).items()})
        counters["links"] = len(links)
        counters["clients"] = links
        counters["alive"] = sorted(self._watches[world].alive)
        return {"role": "router", "world": world, "id": str(self._session.zid()),
                "uptime_s": time.monotonic() - self._started, "config": self._config, "counters": counters}

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()
        for w in self._watches.values():
            w.close()


def describe_link(link, opened: bool) -> str:
    """The router's line for a client link (its certificate common name, zid, remote address)."""
    return link_line(opened, link.auth_identifier or "unauthenticated", str(link.zid), str(link.dst))


def run(args) -> int:
    import zenoh

    from riskgame.service.keys import InvalidKeyChunk, validate_chunk
    from riskgame.service.zenoh_session import ZenohConfigError, make_config

    worlds = list(dict.fromkeys(args.world or ["default"]))
    try:
        for w in worlds:
            validate_chunk("world", w)
        conf = make_config("router", connect=args.connect, listen=args.listen, config_file=args.config)
    except (ZenohConfigError, InvalidKeyChunk) as exc:
        raise UserError(str(exc)) from None
    added = add_planner_identities(conf, args.planner_ego)
    security = security_summary(conf)
    configured = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(configured, dict):  # zenoh's per-mode form {router: [...], peer: [...]}
        configured = configured.get("router", [])

    os.environ.setdefault("NO_COLOR", "1")  # zenoh's log lines without colour codes: RouterLog reads them
    router_log = RouterLog(json.loads(conf.get_json("access_control")).get("subjects") or [])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    # zenoh logs to file descriptor 1: through RouterLog from here on
    with StdoutFilter(router_log) as output:
        zenoh.init_log_from_env_or(ZENOH_ACL_LOG if args.log_acl else ZENOH_LOG)
        _serve(conf=conf, args=args, worlds=worlds, added=added, security=security, configured=configured,
               router_log=router_log, output=output, stop=stop)
    return 0


def _serve(*, conf, args, worlds, added, security, configured, router_log, output, stop) -> None:
    """Open the router session, report it, serve until ``stop`` is set."""
    import zenoh

    from .common import open_session

    with open_session(conf) as session:
        for endpoint in listening_on(session, configured):
            print(f"riskgame router: listening on {endpoint}", flush=True)
        if security["access_control"]:
            print(f"riskgame router: access control on (default {security['default_permission']}), "
                  f"identities {', '.join(security['subjects'])}"
                  + (f" (added {', '.join('planner-' + e for e in added)})" if added else ""), flush=True)
        else:
            print("riskgame router: WARNING: no access control: any client may put anything", flush=True)
        print(f"riskgame router: tls client certificates {'required' if security['tls_client_certificates'] else 'not required'}, "
              f"user/password {'required' if security['usrpwd'] else 'not required'}", flush=True)
        config = {"config_file": args.config, "listen": configured, "connect": args.connect, **security}
        status = RouterStatus(session, worlds, config, router_log.counters)

        def on_link(event) -> None:
            opened = event.kind == zenoh.SampleKind.PUT
            status.link_event(opened)
            print(describe_link(event.link, opened), flush=True)  # RouterLog adds a WARNING for a client of no identity

        listener = session.info.declare_link_events_listener(on_link, history=True)  # and links already up
        print(f"riskgame router: zid {session.zid()}, status on "
              + ", ".join(f"riskgame/{w}/router/status" for w in worlds) + "; ready", flush=True)
        started = time.monotonic()
        while not stop.wait(1.0):
            output.tick()
        listener.undeclare()
        status.close()
    print(f"riskgame router: stopped after {time.monotonic() - started:.0f} s", flush=True)
