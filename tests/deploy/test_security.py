"""Security of the deployment in ``deploy/``: who may connect to the router, and what each
identity may put. A real ``riskgame router`` process loads ``deploy/zenoh/router.json5``; the
clients load ``deploy/zenoh/client.json5`` (in-process sessions, or real ``riskgame`` processes).

Every "denied" check has a positive control next to it (the same message from the identity
allowed to send it arrives), so a silent network could not make the test pass.
"""

from __future__ import annotations

import json
import queue
import shutil
import stat
import subprocess
import threading
import time

import pytest
import zenoh

from riskgame.models.scene import Plan, SolverReport, TrajectoryPoint
from riskgame.service import keys
from riskgame.service.errors import UserError
from riskgame.service.cli.router import add_planner_identities, planner_acl
from riskgame.service.codec import decode_state, encode_plan
from riskgame.service.zenoh_session import LivelinessWatch, ZenohConfigError, free_port, make_config
from riskgame.sumo_scenarios.runlog import read_events

from deploy_harness import (
    BASE_IDENTITIES,
    CLIENT_CONFIG,
    MAKE_CERTS,
    ROUTER_CONFIG,
    Deployment,
    cli,
    denials,
    denied_line,
    make_certs,
    openssl_missing,
    planner_ready,
)

TIMEOUT = 10.0


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True).stdout


# ------------------------------------------------------------------------------ the files


def test_make_test_certs_makes_a_ca_a_server_certificate_and_client_certificates_named_by_identity(pki):
    """deploy/make-test-certs.sh: every certificate verifies against its CA, has CN = identity,
    the router's is a server certificate for localhost/127.0.0.1, the others are client
    certificates, and private keys are readable by the owner only."""
    for ident in ("router", "bridge", "viewer", "planner-ego", "planner-ego2"):
        cert = pki / f"{ident}.pem"
        assert openssl("verify", "-CAfile", str(pki / "ca.pem"), str(cert)).strip().endswith("OK")
        text = openssl("x509", "-in", str(cert), "-noout", "-subject", "-ext", "extendedKeyUsage,subjectAltName")
        assert f"CN = {ident}" in text or f"CN={ident}" in text
        if ident == "router":
            assert "TLS Web Server Authentication" in text and "IP Address:127.0.0.1" in text and "DNS:localhost" in text
        else:
            assert "TLS Web Client Authentication" in text and "Server" not in text
        assert stat.S_IMODE((pki / f"{ident}-key.pem").stat().st_mode) == 0o600


def test_make_test_certs_refuses_an_identity_that_is_not_a_plain_name(tmp_path):
    """An identity becomes a file name and a common name: '/' or '*' in it is refused (exit 2)."""
    for bad in ("a/b", "x*", ""):
        res = subprocess.run(["sh", str(MAKE_CERTS), str(tmp_path / "out"), bad], capture_output=True, text=True)
        assert res.returncode == 2 and "bad identity" in res.stderr
    assert not (tmp_path / "out" / "ca.pem").exists()


def test_deploy_configs_load_with_their_variables_and_an_unset_one_is_a_one_line_error(pki, tmp_path):
    """The shipped json5 files parse with zenoh once ${...} is expanded: the router is a TLS-only
    router with client certificates, a user dictionary and default-deny access control; the client
    takes its identity from RISKGAME_IDENTITY. Missing a variable is a one-line error, also on the
    command line (exit 2)."""
    router = make_config(None, config_file=ROUTER_CONFIG,
                         variables={"RISKGAME_TLS_DIR": str(pki), "RISKGAME_USERS": "/x/users.txt"})
    get = lambda c, k: json.loads(c.get_json(k))  # noqa: E731
    assert get(router, "mode") == "router"
    assert get(router, "transport/link/protocols") == ["tls"]
    tls = get(router, "transport/link/tls")
    assert tls["enable_mtls"] is True and tls["listen_certificate"] == f"{pki}/router.pem"
    assert get(router, "transport/auth/usrpwd/dictionary_file") == "/x/users.txt"
    acl = get(router, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    # defaults apply when the variables are unset
    assert get(make_config(None, config_file=ROUTER_CONFIG, variables={}), "transport/link/tls/root_ca_certificate") \
        == "/etc/riskgame/tls/ca.pem"

    client = make_config(None, config_file=CLIENT_CONFIG, variables={
        "RISKGAME_TLS_DIR": str(pki), "RISKGAME_IDENTITY": "planner-ego", "RISKGAME_ZENOH_PASSWORD": 'p"w\\'})
    assert get(client, "mode") == "client"
    assert get(client, "connect/endpoints") == ["tls/localhost:7447"]
    assert get(client, "transport/auth/usrpwd/user") == "planner-ego"
    assert get(client, "transport/auth/usrpwd/password") == 'p"w\\'  # escaped, not injected
    assert get(client, "transport/link/tls/connect_certificate") == f"{pki}/planner-ego.pem"

    with pytest.raises(ZenohConfigError, match="unset variables RISKGAME_IDENTITY, RISKGAME_ZENOH_PASSWORD"):
        make_config(None, config_file=CLIENT_CONFIG, variables={})
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("RISKGAME_")}
    res = subprocess.run(cli("status", "--zenoh-config", str(CLIENT_CONFIG)), capture_output=True, text=True,
                         env=env, timeout=60)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "unset variables RISKGAME_IDENTITY" in res.stderr


def test_router_file_writes_out_exactly_the_planner_identities_the_router_command_generates(pki):
    """router.json5's entries for planner-ego and planner-ego2 equal planner_acl('ego'/'ego2'),
    so `riskgame router --planner-ego EGO` admits a new ego with the same permissions."""
    acl = json.loads(make_config(None, config_file=ROUTER_CONFIG, variables={}).get_json("access_control"))
    given = lambda entries: [{k: v for k, v in e.items() if v is not None} for e in entries]  # noqa: E731
    for ego in ("ego", "ego2"):
        want = planner_acl(ego)
        ident = f"planner-{ego}"
        assert given(r for r in acl["rules"] if r["id"].startswith(ident + "-")) == want["rules"]
        assert given(s for s in acl["subjects"] if s["id"] == ident) == want["subjects"]
        assert given(p for p in acl["policies"] if p["id"] == ident) == want["policies"]
    shared = {r["id"] for r in acl["rules"]}
    assert {"receive", "answer-status-queries", "planner-subscribe-states"} <= shared


def test_adding_planner_identities_skips_known_ones_and_refuses_bad_egos_or_a_config_without_acl(pki):
    """--planner-ego: a new ego gets its subject, an existing one is not duplicated; an ego that
    is not a key chunk, or a router config without access control, is a user error."""
    conf = make_config(None, config_file=ROUTER_CONFIG, variables={})
    assert add_planner_identities(conf, ["ego", "ego7", "ego7"]) == ["ego7"]
    subjects = [s["id"] for s in json.loads(conf.get_json("access_control/subjects"))]
    assert subjects.count("planner-ego7") == 1 and subjects.count("planner-ego") == 1
    for bad in ("a/b", "x*", "@v", ""):
        with pytest.raises(UserError, match="--planner-ego: invalid ego"):
            add_planner_identities(conf, [bad])
    with pytest.raises(UserError, match="access_control is enabled"):
        add_planner_identities(make_config("router"), ["ego"])


# --------------------------------------------------------------------------- authentication


def _cannot_open(conf: zenoh.Config) -> str:
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError) as err:
        zenoh.open(conf).close()
    assert time.monotonic() - t0 < TIMEOUT
    return str(err.value)


def test_only_a_client_with_a_ca_signed_certificate_and_its_password_can_connect(deployment, rogue_pki, tmp_path):
    """Against the real router: no password, a wrong password, an unknown user, no client
    certificate, a certificate of another CA with the right name, and plain tcp are all refused
    at connection time; a correct identity connects before and after (positive control)."""
    dep = deployment
    router = dep.start_router()
    dep.session("bridge").close()  # positive control

    no_cert = dep.client_config("bridge")
    no_cert.insert_json5("transport/link/tls/connect_certificate", "null")
    no_cert.insert_json5("transport/link/tls/connect_private_key", "null")
    renamed = tmp_path / "renamed"  # the viewer's certificate presented under the name "intruder"
    renamed.mkdir()
    shutil.copy(dep.tls_dir / "ca.pem", renamed / "ca.pem")
    shutil.copy(dep.tls_dir / "viewer.pem", renamed / "intruder.pem")
    shutil.copy(dep.tls_dir / "viewer-key.pem", renamed / "intruder-key.pem")
    cases = {
        "no password": dep.client_config("bridge", password=""),
        "wrong password": dep.client_config("bridge", password="not-" + dep.passwords["bridge"]),
        "another identity's password": dep.client_config("bridge", password=dep.passwords["viewer"]),
        "unknown user": dep.client_config("intruder", password="x", tls_dir=renamed),
        "no client certificate": no_cert,
        "certificate of another CA": dep.client_config("bridge", tls_dir=rogue_pki),
        "plain tcp": make_config("client", connect=[f"tcp/127.0.0.1:{dep.port}"]),
    }
    # the rogue CA's client must still trust the real router, or it fails for the wrong reason
    cases["certificate of another CA"].insert_json5("transport/link/tls/root_ca_certificate",
                                                    json.dumps(str(dep.tls_dir / "ca.pem")))
    for name, conf in cases.items():
        message = _cannot_open(conf)
        assert "Unable to connect" in message, (name, message)
    router.wait_for(r"invalid peer certificate: UnknownIssuer", TIMEOUT)  # the router saw the rogue one
    dep.session("viewer").close()  # the router still serves correct clients
    assert router.count(r"link up: (intruder|unauthenticated)") == 0


def test_a_client_refuses_a_router_whose_certificate_another_ca_signed(deployment, rogue_pki):
    """A router impersonated with a certificate of another CA (same names) is refused by the
    client; the same client connects to the genuine router (control)."""
    dep = deployment
    dep.start_router()
    port = free_port()
    fake = dep.start("fake-router", cli("router", "--config", str(ROUTER_CONFIG), "--listen", f"tls/127.0.0.1:{port}"),
                     dep.env() | {"RISKGAME_TLS_DIR": str(rogue_pki)})
    fake.wait_for("ready", 30)
    message = _cannot_open(dep.client_config("bridge", connect=f"tls/127.0.0.1:{port}"))
    assert "Unable to connect" in message
    dep.session("bridge").close()
    assert fake.count("link up") == 0


# ---------------------------------------------------------------------------- access control


class Inbox:
    """Samples one session receives, by payload."""

    def __init__(self, session: zenoh.Session, key: str):
        self._q: queue.Queue = queue.Queue()
        self.sub = session.declare_subscriber(key, lambda s: self._q.put((str(s.key_expr), s.payload.to_bytes())))
        self.got: dict[bytes, str] = {}

    def wait_for(self, payloads, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not set(payloads) <= set(self.got) and time.monotonic() < deadline:
            try:
                key, payload = self._q.get(timeout=0.05)
                self.got[payload] = key
            except queue.Empty:
                pass

    def drain(self, seconds: float) -> None:
        self.wait_for([object()], seconds)


def test_only_a_planner_puts_its_own_egos_plans_and_only_the_bridge_puts_states(deployment, tmp_path):
    """The router forwards a plan on riskgame/<world>/plan/<ego> only from planner-<ego>, and a
    state only from the bridge. A viewer's plan, a planner's plan for another ego or a state, the
    bridge's plan, and a client whose password and certificate belong to two different planners
    are dropped by the router (its ACL log names each), and never reach the bridge's subscriber."""
    dep = deployment
    router = dep.start_router()
    # a client with planner-ego's user and password but planner-ego2's certificate
    mixed_dir = tmp_path / "mixed"
    mixed_dir.mkdir()
    shutil.copy(dep.tls_dir / "ca.pem", mixed_dir / "ca.pem")
    shutil.copy(dep.tls_dir / "planner-ego2.pem", mixed_dir / "planner-ego.pem")
    shutil.copy(dep.tls_dir / "planner-ego2-key.pem", mixed_dir / "planner-ego-key.pem")

    bridge = dep.session("bridge")
    monitor = dep.session("viewer")  # receives everything the router forwards; never puts
    # senders are other sessions than the subscribers: a session delivers its own puts to its own
    # subscribers without the router
    senders = {"planner-ego": dep.session("planner-ego"), "planner-ego2": dep.session("planner-ego2"),
               "viewer": dep.session("viewer"), "bridge": dep.session("bridge"),
               "mixed": dep.session("planner-ego", tls_dir=mixed_dir)}
    at_bridge = Inbox(bridge, keys.plan_wildcard("default"))
    at_planner = Inbox(dep.session("planner-ego"), keys.state_key("default"))
    seen = Inbox(monitor, "riskgame/**")
    time.sleep(0.5)  # declarations propagate through the router

    allowed = [("planner-ego", "riskgame/default/plan/ego"), ("planner-ego", "riskgame/default/verify/ego"),
               ("planner-ego", "riskgame/w2/plan/ego"), ("planner-ego2", "riskgame/default/plan/ego2"),
               ("bridge", "riskgame/default/state")]
    denied = [("planner-ego", "riskgame/default/plan/ego2"), ("planner-ego", "riskgame/default/state"),
              ("planner-ego2", "riskgame/default/plan/ego"), ("viewer", "riskgame/default/plan/ego"),
              ("viewer", "riskgame/default/state"), ("viewer", "riskgame/default/plan/ego2"),
              ("bridge", "riskgame/default/plan/ego"), ("mixed", "riskgame/default/plan/ego"),
              ("mixed", "riskgame/default/state"), ("planner-ego", "riskgame/default/planner/ego/status")]
    marker = lambda who, key: f"{who} -> {key}".encode()  # noqa: E731
    for who, key in denied + allowed:
        senders[who].put(key, marker(who, key))
    seen.wait_for([marker(*a) for a in allowed], TIMEOUT)
    seen.drain(1.0)
    for who, key in allowed:
        assert seen.got.get(marker(who, key)) == key, f"{who} may put on {key}"
    for who, key in denied:
        assert marker(who, key) not in seen.got, f"{who} must not put on {key}"
    # the bridge's subscriber had only the real planners' plans; the planner only the bridge's state
    at_bridge.drain(0.2)
    assert set(at_bridge.got) == {marker("planner-ego", "riskgame/default/plan/ego"),
                                  marker("planner-ego2", "riskgame/default/plan/ego2")}
    at_planner.drain(0.2)
    assert set(at_planner.got) == {marker("bridge", "riskgame/default/state")}
    # the router reports each denied put once, naming the sender and the key, and nothing else: the
    # subscriptions (the table zenoh logs for them reads "unauthorized to Put") are no denial. The
    # mixed client's puts are not among them: zenoh logs no decision for a client of no identity
    # (its WARNING line says all is denied)
    expected = {(who, str(senders[who].zid()), "put", key) for who, key in denied if who != "mixed"}
    for who, zid, message, key in expected:
        router.wait_for(denied_line(who, zid, message, key), TIMEOUT)
    time.sleep(0.5)
    assert denials(router) == expected
    router.wait_for(rf"^riskgame router: WARNING: planner-ego2 \(zid {senders['mixed'].zid()}\) from \S+ matches no "
                    r"access-control identity: its certificate is planner-ego2 but its user name is not planner-ego2 ",
                    TIMEOUT)
    assert router.count("WARNING: .* matches no access-control identity") == 1
    assert router.count("is unauthorized to") == 0 and router.count("did not match any configured ACL subject") == 0


def test_a_client_whose_certificate_names_no_identity_is_one_warning_line_and_reaches_nobody(tmp_path):
    """A certificate of the deployment's CA for "intruder", with a user "intruder" and its password
    in the dictionary: it connects (TLS, certificate and password all pass) but is no identity of
    the access control. The router says so on one WARNING line naming the certificate, and its
    put reaches nobody, while the bridge's state does (positive control)."""
    why = openssl_missing()
    if why:
        pytest.skip(why)
    identities = (*BASE_IDENTITIES, "intruder")
    dep = Deployment(tmp_path, make_certs(tmp_path / "pki", identities), identities)
    try:
        router = dep.start_router()
        intruder, bridge = dep.session("intruder"), dep.session("bridge")
        seen = Inbox(dep.session("viewer"), "riskgame/**")
        router.wait_for(rf"^riskgame router: WARNING: intruder \(zid {intruder.zid()}\) from tls/127\.0\.0\.1:\d+ "
                        r"matches no access-control identity: no identity has the certificate common name intruder; "
                        r"everything it sends is denied$", TIMEOUT)
        time.sleep(0.5)  # the viewer's subscription propagates through the router
        intruder.put(keys.state_key("default"), b"intruder")
        bridge.put(keys.state_key("default"), b"bridge")
        seen.wait_for([b"bridge"], TIMEOUT)
        seen.drain(0.5)
        assert set(seen.got) == {b"bridge"}
        assert router.count("matches no access-control identity") == 1
    finally:
        dep.close()


def test_a_viewer_cannot_fake_a_planners_liveliness_or_answer_a_status_query(deployment):
    """Liveliness tokens and status queryables are access-controlled too: a viewer's token on
    riskgame/default/planner/ego/alive (which would make the bridge wait for it) and its queryable
    on the bridge's status key never reach other clients; the real planner's and bridge's do
    (positive control). A viewer's status query reaches the router, bridge and planner.
    The router reports exactly the denied attempts (each token, the queryable, the planner's query,
    with identity and key), and the withdrawal of a denied token is one explained line, no ERROR."""
    dep = deployment
    router = dep.start_router()
    bridge, planner, viewer = dep.session("bridge"), dep.session("planner-ego"), dep.session("viewer")
    alive_key = keys.planner_alive_key("default", "ego")
    with LivelinessWatch(bridge, keys.planner_alive_wildcard("default")) as watch:
        fake_token = viewer.liveliness().declare_token(alive_key)
        other_token = planner.liveliness().declare_token(keys.planner_alive_key("default", "ego2"))
        time.sleep(1.0)
        assert watch.alive == frozenset()
        token = planner.liveliness().declare_token(alive_key)
        assert watch.wait_alive(TIMEOUT, alive_key)
        time.sleep(0.5)
        assert watch.alive == {alive_key}
        token.undeclare()
        assert watch.wait_gone(TIMEOUT, alive_key)
        time.sleep(0.5)
        assert watch.alive == frozenset()  # the viewer's token was never there
        fake_token.undeclare(), other_token.undeclare()
    router.wait_for(r"^riskgame router: a client withdrew a liveliness token the router never registered "
                    r"\(zenoh: Unknown token id=\d+\)", TIMEOUT)

    status_key = keys.bridge_status_key("default")
    bridge.declare_queryable(status_key, lambda q: q.reply(status_key, b"bridge"))
    planner.declare_queryable(keys.planner_status_key("default", "ego"),
                              lambda q: q.reply(keys.planner_status_key("default", "ego"), b"planner"))
    viewer.declare_queryable(status_key, lambda q: q.reply(status_key, b"fake"))
    time.sleep(0.5)
    asker = dep.session("viewer")
    answers = sorted(r.ok.payload.to_bytes() for r in asker.get("riskgame/default/**/status", timeout=3.0)
                     if r.ok is not None)
    assert b"fake" not in answers and b"bridge" in answers and b"planner" in answers
    assert len(answers) == 3  # the router answers too
    # a planner may not query status (only viewers do)
    answers = [r.ok.payload.to_bytes() for r in planner.get(status_key, timeout=2.0) if r.ok is not None]
    assert answers == []
    expected = {("viewer", str(viewer.zid()), "liveliness_token", alive_key),
                ("planner-ego", str(planner.zid()), "liveliness_token", keys.planner_alive_key("default", "ego2")),
                ("viewer", str(viewer.zid()), "declare_queryable", status_key),
                ("planner-ego", str(planner.zid()), "query", status_key)}
    for entry in expected:
        router.wait_for(denied_line(*entry), TIMEOUT)
    time.sleep(0.5)
    assert denials(router) == expected
    assert router.count(r"^riskgame router: a client withdrew a liveliness token") == 2
    assert router.count("ERROR") == 0 and router.count("is unauthorized to") == 0
    # the router's status counts them (riskgame status --json)
    [reply] = [r for r in asker.get("riskgame/default/router/status", timeout=3.0) if r.ok is not None]
    counters = json.loads(reply.ok.payload.to_bytes())["counters"]
    assert counters["log_denied"] >= len(expected) and counters["log_unknown_tokens"] == 2
    assert counters["log_unmatched_clients"] == 0


def _forged_plan(step: int, time_s: float) -> bytes:
    """A well-formed plan for ego that would stop it dead (were it ever applied)."""
    traj = tuple(TrajectoryPoint(time_s + 0.1 * k, 0.0, 0.0, 0.0, 0.0, -9.0) for k in range(1, 31))
    return encode_plan(Plan(world="default", ego="ego", step=step, time=time_s, dt=0.1, trajectory=traj,
                            predictions={}, humans={}, theta_ego=0.0,
                            solver=SolverReport("forged", 1, True, 0.1, (), False, None)))


def test_forged_plans_from_other_identities_never_reach_a_running_lockstep_bridge(deployment, tmp_path):
    """A real merge (riskgame sim + riskgame serve through riskgame router) while a viewer and
    planner-ego2 answer every state with a valid-looking plan for ego, and a client with mixed
    credentials floods guesses: the bridge receives exactly the plans the real planner sent,
    rejects nothing, never falls back, and the ego merges without collision. `riskgame watch`
    and `riskgame status` as the viewer see the real plans and report the run."""
    dep = deployment
    router = dep.start_router()
    planner = dep.serve("ego")
    planner_ready(planner)
    attackers = {"viewer": dep.session("viewer"), "planner-ego2": dep.session("planner-ego2")}
    forged = {"n": 0}
    lock = threading.Lock()

    def answer(session):
        def on_state(sample):
            try:
                st = decode_state(sample.payload.to_bytes())
                session.put(keys.plan_key("default", "ego"), _forged_plan(st.step, st.time))
                with lock:
                    forged["n"] += 1
            except Exception:
                pass
        return on_state

    subs = [s.declare_subscriber(keys.state_key("default"), answer(s)) for s in attackers.values()]
    log_dir = tmp_path / "run"
    steps = 120
    watch = dep.start("watch", cli("watch", "--count", "5", *dep.client_args()), dep.env("viewer"))
    watch.wait_for("waiting for plans", 60)
    sim = dep.sim("merge", "--steps", str(steps), "--wait-planners", "30", "--log", str(log_dir))
    assert sim.wait(timeout=120) == 0, sim.output
    assert watch.wait(timeout=30) == 0, watch.output  # `riskgame watch` as the viewer saw the plans
    assert watch.count(r"^ego step +\d+ ") == 5 and watch.count("forged") == 0
    status = subprocess.run(cli("status", *dep.client_args()), env=dep.env("viewer"), capture_output=True,
                            text=True, timeout=60)
    assert status.returncode == 0, status.stderr
    assert "router" in status.stdout and f"{steps - 1} plans" in status.stdout, status.stdout
    planner.stop()
    for s in subs:
        s.undeclare()
    n_plans = int(planner.wait_for(r"stopped after (\d+) plans", 5).group(1))
    bridge_status = json.loads((log_dir / "bridge_status.json").read_text())["counters"]
    assert forged["n"] >= 2 * (steps - 1)  # the attackers did answer every state
    assert bridge_status["plans_received"] == n_plans == steps - 1
    assert bridge_status["rejected"] == {} and bridge_status["late_plans"] == 0
    assert bridge_status["plans_applied"] == steps - 1 and bridge_status["fallback_steps"] == 0
    assert bridge_status["collisions"] == 0
    assert [e.kind for e in read_events(log_dir) if e.vehicle == "ego"] == ["departure", "resume"]
    for who, session in attackers.items():
        router.wait_for(denied_line(who, session.zid(), "put", "riskgame/default/plan/ego"), TIMEOUT)


# ------------------------------------------------------------------------------ identifiers


@pytest.mark.parametrize("argv, what", [
    (("serve", "--ego", "a/b"), "invalid ego 'a/b': contains '/'"),
    (("serve", "--world", "w*"), "invalid world 'w*': contains '*'"),
    (("sim", "merge", "--world", "a b", "--steps", "1"), "invalid world 'a b': contains whitespace"),
    (("status", "--world", "**"), "invalid world '**': contains '*'"),
    (("watch", "--world", "@admin"), "invalid world '@admin': starts with '@'"),
    (("router", "--planner-ego", "e$1"), "invalid ego 'e$1': contains '$'"),
    (("router", "--world", "w?x"), "invalid world 'w?x': contains '?'"),
])
def test_commands_refuse_identifiers_that_are_not_key_chunks_with_one_line(argv, what):
    """An id that would change a key's meaning (/, *, $, ?, #, whitespace, leading @) is refused
    before any session opens: exit 2, one line on stderr naming it (keys.validate_chunk)."""
    res = subprocess.run(cli(*argv), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.count("\n") == 1 and what in res.stderr, res.stderr


@pytest.mark.parametrize("extra, matches", [
    ({"interfaces": ["lo"]}, True), ({"interfaces": ["nonexistent0"]}, False),
    ({"link_protocols": ["tls"]}, True), ({"link_protocols": ["quic"]}, False),
])
def test_an_acl_subject_can_also_require_a_network_interface_or_link_protocol(deployment, extra, matches):
    """zenoh's other subject attributes work with this file: the viewer subject narrowed to an
    interface or link protocol still matches a viewer on loopback TLS when it names lo/tls, and
    matches nothing (default deny: it receives nothing) otherwise. Checked with an in-process
    router made from router.json5 with only the viewer subject changed."""
    dep = deployment
    conf = make_config("router", listen=[dep.endpoint], config_file=ROUTER_CONFIG, variables=dep.variables())
    subjects = json.loads(conf.get_json("access_control/subjects"))
    for s in subjects:
        if s["id"] == "viewer":
            s.update(extra)
    conf.insert_json5("access_control/subjects", json.dumps(subjects))
    with zenoh.open(conf):
        viewer, bridge = dep.session("viewer"), dep.session("bridge")
        inbox = Inbox(viewer, keys.state_key("default"))
        time.sleep(0.5)
        for k in range(5):
            bridge.put(keys.state_key("default"), b"state %d" % k)
        inbox.wait_for([b"state 4"], 3.0 if matches else 1.5)
        assert bool(inbox.got) is matches, inbox.got
