"""RouterLog on zenoh 1.10.2's own log lines (recorded from a `riskgame router --log-acl` run on
loopback; zids shortened): what an operator reads is the real denials, a client of no identity
on one WARNING line, and no ERROR for a denied token's withdrawal. The same lines from a real
router process: tests/deploy/test_security.py."""

from __future__ import annotations

from riskgame.service.cli.router_log import (
    DENIAL_REPEAT_S,
    UNMATCHED_WAIT_S,
    RouterLog,
    link_line,
    message_name,
    unmatched_reason,
)

T = "2026-12-16T04:06:40.685525Z"
ACL = "zenoh::net::routing::interceptor::access_control"
PLANNER = "7f6edb84f0d6356828471a7f890cad48"
VIEWER = "bbbc0a2095a659f97453188376825ef"
MIXED = "4ce0bb14dcafd861caf6204de8ccf563"
SUBJECTS = [{"id": i, "cert_common_names": [i], "usernames": [i]}
            for i in ("bridge", "viewer", "planner-ego", "planner-ego2")]

# zenoh's permission table for one key, in the order it writes it
TABLE_ACTIONS = ["Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
                 "Declare/Undeclare Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber"]


def subject(zid: str, cert: str, user: str) -> str:
    return f"Interface(lo)+CertCommonName({cert})+Username({user})+Transport(Tls)+{zid}"


def acl(msg: str, thread: str = "rx-1 ThreadId(12)") -> str:
    return f"{T} TRACE {thread} {ACL}: {msg}"


def table(zid: str, cert: str, user: str, key: str, allowed: set[str], thread: str = "rx-1 ThreadId(12)") -> list[str]:
    """The lines zenoh writes when a client declares ``key`` (ingress then egress tables)."""
    lines = []
    for flow in ("ingress", "egress"):
        lines.append(acl(f"ACL ({flow}): caching permissions for `{key}` ...", thread))
        for action in TABLE_ACTIONS:
            verdict = "authorized" if (flow, action) in allowed else "unauthorized"
            lines.append(acl(f"{zid} on {subject(zid, cert, user)} is {verdict} to {action} ({flow}) on {key}", thread))
    return lines


def feed(log: RouterLog, lines: list[str]) -> list[str]:
    out = []
    for line in lines:
        out.extend(log.feed(line))
    return out


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_subscribers_declaration_is_no_denial_and_a_real_put_is_one_line_naming_identity_and_key():
    """The permission table zenoh logs when planner-ego subscribes to the states ("unauthorized to
    Put (ingress) on riskgame/default/state" among them) yields nothing; its later put on the
    state key, checked against that table, is one DENIED line; its allowed subscription nothing."""
    log = RouterLog(SUBJECTS)
    state = "riskgame/default/state"
    up = link_line(True, "planner-ego", PLANNER, "tls/127.0.0.1:52968")
    out = feed(log, [up, *table(PLANNER, "planner-ego", "planner-ego", state,
                                {("ingress", "Declare/Undeclare Subscriber"), ("egress", "Put")}),
                     acl(f"Using cached result: {PLANNER} is authorized to Declare Subscriber (ingress) on {state}")])
    assert out == [up]
    out = log.feed(acl(f"Using cached result: {PLANNER} is unauthorized to Put (ingress) on {state}"))
    assert out == [f"riskgame router: DENIED planner-ego (zid {PLANNER}): put on {state} [1 so far]"]
    assert log.counters["denied"] == 1


def test_a_check_outside_a_table_is_a_real_decision_even_right_after_one():
    """zenoh also logs real decisions in the table's form (a put on a key never declared, a
    subscription on prefix + suffix): such a line after a table, on another key or repeating an
    action, is a decision; a denied one is reported with the subject's certificate and user."""
    log = RouterLog(SUBJECTS)
    prefix = "riskgame/default/plan"
    out = feed(log, [*table(VIEWER, "viewer", "viewer", prefix, set()),
                     acl(f"{VIEWER} on {subject(VIEWER, 'viewer', 'viewer')} is authorized to Declare Subscriber "
                         f"(ingress) on {prefix}/*"),
                     acl(f"{VIEWER} on {subject(VIEWER, 'viewer', 'viewer')} is unauthorized to Put (ingress) on "
                         f"{prefix}/ego")])
    assert out == [f"riskgame router: DENIED viewer (zid {VIEWER}): put on {prefix}/ego [1 so far]"]
    # a table line repeated on the same key (a second put on a key not declared) is a decision too
    out = feed(log, [acl(f"ACL (ingress): caching permissions for `{prefix}/ego2` ..."),
                     acl(f"{VIEWER} on {subject(VIEWER, 'viewer', 'viewer')} is unauthorized to Put (ingress) on "
                         f"{prefix}/ego2"),
                     acl(f"{VIEWER} on {subject(VIEWER, 'viewer', 'viewer')} is unauthorized to Put (ingress) on "
                         f"{prefix}/ego2")])
    assert out == [f"riskgame router: DENIED viewer (zid {VIEWER}): put on {prefix}/ego2 [1 so far]"]


def test_tables_on_two_threads_interleaved_stay_tables():
    """Two clients declaring at once: their tables interleave line by line on two threads."""
    log = RouterLog(SUBJECTS)
    a = table(PLANNER, "planner-ego", "planner-ego", "riskgame/default/state", set(), "rx-1 ThreadId(12)")
    b = table(VIEWER, "viewer", "viewer", "riskgame/default/plan/ego", set(), "rx-0 ThreadId(11)")
    mixed = [line for pair in zip(a, b, strict=True) for line in pair]
    assert feed(log, mixed) == []


def test_denials_of_one_key_are_counted_and_repeated_at_most_every_10_s_and_egress_is_not_reported():
    clock = Clock()
    log = RouterLog(SUBJECTS, clock=clock)
    feed(log, [link_line(True, "viewer", VIEWER, "tls/127.0.0.1:1")])
    put = acl(f"Using cached result: {VIEWER} is unauthorized to Put (ingress) on riskgame/default/plan/ego")
    other = acl(f"Using cached result: {VIEWER} is unauthorized to Put (ingress) on riskgame/default/plan/ego2")
    assert len(log.feed(put)) == 1
    clock.t += 1.0
    assert log.feed(put) == [] and log.feed(put) == []
    assert len(log.feed(other)) == 1  # another key: its own line at once
    clock.t += DENIAL_REPEAT_S
    assert log.feed(put) == [f"riskgame router: DENIED viewer (zid {VIEWER}): put on riskgame/default/plan/ego [4 so far]"]
    assert log.feed(acl(f"Using cached result: {VIEWER} is unauthorized to Query (egress) on riskgame/x")) == []
    assert log.feed(acl(f"Using cached result: {VIEWER} is authorized to Put (egress) on riskgame/x")) == []
    assert log.counters["denied"] == 5


def test_a_client_of_no_identity_is_one_warning_line_after_its_link_line_saying_why():
    """zenoh's INFO line (zid only, before the link event) becomes one WARNING after the link
    line, with the certificate name and the reason; its denials say it has no identity."""
    log = RouterLog(SUBJECTS)
    up = link_line(True, "planner-ego2", MIXED, "tls/127.0.0.1:54090")
    info = (f"{T}  INFO acc-0 ThreadId(05) {ACL}: {MIXED} did not match any configured ACL subject. "
            "Default permission `Deny` will be applied on all messages")
    warning = (f"riskgame router: WARNING: planner-ego2 (zid {MIXED}) from tls/127.0.0.1:54090 matches no "
               "access-control identity: its certificate is planner-ego2 but its user name is not planner-ego2 "
               "(a client's user name must be its certificate's common name); everything it sends is denied")
    assert feed(log, [info, up]) == [up, warning]
    out = log.feed(acl(f"Using cached result: {MIXED} is unauthorized to Liveliness Token (ingress) on "
                       "riskgame/default/planner/ego/alive"))
    denied = (f"riskgame router: DENIED planner-ego2 (no identity) (zid {MIXED}): liveliness_token on "
              "riskgame/default/planner/ego/alive [1 so far]")
    assert out == [denied]
    assert log.counters["unmatched_clients"] == 1


def test_a_client_of_no_identity_whose_link_never_comes_is_still_reported():
    clock = Clock()
    log = RouterLog(SUBJECTS, clock=clock)
    assert log.feed(f"{T}  INFO acc-0 ThreadId(05) {ACL}: {MIXED} did not match any configured ACL subject. x") == []
    assert log.tick() == []
    clock.t += UNMATCHED_WAIT_S
    warning = f"riskgame router: WARNING: a client (zid {MIXED}) matches no access-control identity; everything it"
    assert log.tick() == [warning + " sends is denied"]
    assert log.tick() == []


def test_unmatched_reasons():
    assert unmatched_reason("planner-ego2", SUBJECTS).startswith("its certificate is planner-ego2 but its user name")
    assert unmatched_reason("intruder", SUBJECTS) == "no identity has the certificate common name intruder"
    assert unmatched_reason(None, SUBJECTS) == "it presented no certificate name"


def test_unknown_token_error_becomes_an_explained_line_and_other_lines_pass_unchanged():
    log = RouterLog(SUBJECTS)
    out = log.feed("2026-12-16T04:07:45.247615Z ERROR rx-0 ThreadId(12) zenoh::net::routing::hat::broker::token: "
                   "Unknown token id=2")
    assert len(out) == 1 and "ERROR" not in out[0] and "Unknown token id=2" in out[0]
    assert log.counters["unknown_tokens"] == 1
    reached = f"{T}  INFO ThreadId(01) zenoh::net::runtime::orchestrator: Zenoh can be reached at: tls/127.0.0.1:1"
    tls = f"{T}  WARN ThreadId(03) zenoh_link_tls::unicast: invalid peer certificate: UnknownIssuer"
    other_error = f"{T} ERROR rx-0 ThreadId(12) zenoh::net::routing::hat::broker::token: other"
    for line in [reached, tls, other_error, "riskgame router: listening on tls/127.0.0.1:7447", "not a log line"]:
        assert log.feed(line) == [line]
    # colour codes (a terminal without NO_COLOR) are no obstacle
    coloured = ("\x1b[2m2026-12-16T04:06:40Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-1 ThreadId(12) \x1b[2m" + ACL
                + "\x1b[0m\x1b[2m:\x1b[0m Using cached result: " + VIEWER + " is unauthorized to Put (ingress) on k")
    assert log.feed(coloured) == [f"riskgame router: DENIED unknown client (zid {VIEWER}): put on k [1 so far]"]


def test_message_names_are_the_acl_configurations():
    assert [message_name(a) for a in TABLE_ACTIONS] == [
        "query", "reply", "put", "delete", "declare_subscriber", "declare_queryable", "liveliness_token",
        "liveliness_query", "declare_liveliness_subscriber"]
    assert message_name("Declare Subscriber") == "declare_subscriber"
    assert message_name("Liveliness Token") == "liveliness_token"


def test_a_certificate_name_with_a_space_and_differing_user_name_are_shown_as_zenoh_saw_them():
    """Production certificates may carry any common name; the subject text is read up to ' is '."""
    log = RouterLog(SUBJECTS)
    out = log.feed(acl(f"{VIEWER} on {subject(VIEWER, 'viewer one', 'viewer')} is unauthorized to Put (ingress) on k"))
    assert out == [f"riskgame router: DENIED certificate viewer one with user viewer (zid {VIEWER}): put on k [1 so far]"]


def test_the_deploy_tests_denial_pattern_is_anchored_plan_ego_does_not_match_plan_ego2():
    """tests/deploy's `denied_line` matches one whole DENIED line: the key riskgame/default/plan/ego
    does not match a denial on plan/ego2 (nor another identity's, nor a prefix of the zid)."""
    import re

    from deploy_harness import denied_line

    log = RouterLog(SUBJECTS)
    log.feed(link_line(True, "viewer", VIEWER, "tls/127.0.0.1:1"))
    [ego2] = log.feed(acl(f"Using cached result: {VIEWER} is unauthorized to Put (ingress) on riskgame/default/plan/ego2"))
    [ego] = log.feed(acl(f"Using cached result: {VIEWER} is unauthorized to Put (ingress) on riskgame/default/plan/ego"))
    pattern = denied_line("viewer", VIEWER, "put", "riskgame/default/plan/ego")
    assert re.search(pattern, ego) and not re.search(pattern, ego2)
    assert not re.search(denied_line("viewer", VIEWER[:-1], "put", "riskgame/default/plan/ego"), ego)
    assert not re.search(denied_line("view", VIEWER, "put", "riskgame/default/plan/ego"), ego)
