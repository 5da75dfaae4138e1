"""``riskgame.verify/1`` with ``status``: a compatible extension (docs/contracts/messages.md)."""

from __future__ import annotations

import json

import pytest

from riskgame.service.codec import MessageError, VerifyReport, decode_verify, encode_verify

ORIGINAL = b"""{"schema": "riskgame.verify/1", "world": "default", "ego": "ego", "step": 120,
 "max_abs_gain_diff": 3e-9, "max_abs_traj_diff_m": 1e-8, "nash_gap": [1e-10, 2e-10],
 "ibr_iterations": 6, "ms": 850.0}"""

#: the fields an original receiver requires
ORIGINAL_FIELDS = {"schema", "world", "ego", "step", "max_abs_gain_diff", "max_abs_traj_diff_m", "nash_gap",
                   "ibr_iterations", "ms"}


def _bare(status, reason):
    return VerifyReport("default", "ego", 40, None, None, (), None, 12.0, status=status, reason=reason,
                        players=3, states=12)


def test_an_original_message_is_an_ok_report():
    rep = decode_verify(ORIGINAL)
    assert rep.status == "ok" and rep.reason is None and rep.nash_gap == (1e-10, 2e-10)
    assert rep.nash_gap_rel == () and rep.players == 0


def test_an_ok_report_round_trips_and_an_original_receiver_reads_its_figures():
    rep = VerifyReport("default", "ego", 40, 1e-9, 2e-11, (1e-11, 0.0), 1, 900.0, nash_gap_rel=(1e-15, 0.0),
                       max_abs_offset_diff=1e-7, risk_diff_rel=1e-16, x0_cov_scale=2.5e-5, players=2, states=8,
                       ipopt_iterations=(3, 0))
    data = encode_verify(rep)
    assert decode_verify(data) == rep
    assert ORIGINAL_FIELDS <= set(json.loads(data))


@pytest.mark.parametrize("status,reason", [("failed", "time budget of 120 s exceeded (check cancelled)"),
                                           ("skipped", "busy: the previous check is still running"),
                                           ("disagree", "breakdown only in the CasADi route: ...")])
def test_reports_without_figures_round_trip_and_leave_the_figures_out(status, reason):
    rep = _bare(status, reason)
    data = encode_verify(rep)
    assert decode_verify(data) == rep
    obj = json.loads(data)
    # an original receiver requires the figures: it drops this report, never reads it as a success
    assert "max_abs_gain_diff" not in obj and "nash_gap" not in obj and obj["status"] == status


@pytest.mark.parametrize("change,reason", [({"status": "fine"}, "bad_value"),
                                           ({"status": "failed"}, "missing_field"),
                                           ({"status": 1}, "bad_type")])
def test_bad_status_fields_are_rejected(change, reason):
    obj = {k: v for k, v in json.loads(ORIGINAL).items()}
    obj.update(change)
    with pytest.raises(MessageError) as err:
        decode_verify(json.dumps(obj).encode())
    assert err.value.reason == reason


def test_an_ok_report_needs_its_figures():
    obj = json.loads(encode_verify(_bare("failed", "x")))
    obj["status"] = "ok"
    with pytest.raises(MessageError) as err:
        decode_verify(json.dumps(obj).encode())
    assert err.value.reason == "missing_field"
    with pytest.raises(MessageError):
        encode_verify(_bare("ok", None))


def _with_routes(status="ok"):
    from riskgame.service.codec import VerifyRoute

    return VerifyReport("default", "ego", 60, 1.3e-10, 2e-11, (7e-12, 3.6e-12), 1, 6166.3, status=status,
                        reason=None if status == "ok" else "ipopt: gain difference 0.001 > 1e-06",
                        nash_gap_rel=(3.7e-16, 1.3e-16), max_abs_offset_diff=6.6e-9, risk_diff_rel=3.7e-16,
                        x0_cov_scale=1.7e-3, players=2, states=8, ipopt_iterations=(13, 14), routes=(
                            VerifyRoute("saddle", "ok", max_abs_gain_diff=1.1e-14, max_abs_offset_diff=2.8e-14,
                                        nash_gap=(7e-12, 3.6e-12), nash_gap_rel=(3.7e-16, 1.3e-16), ms=1193.8),
                            VerifyRoute("ipopt", status, reason=None if status == "ok" else "gain difference 0.001",
                                        max_abs_gain_diff=1.3e-10, max_abs_offset_diff=6.6e-9,
                                        nash_gap=(3.6e-12, 3.6e-12), nash_gap_rel=(1.9e-16, 1.3e-16), ms=4936.0,
                                        ipopt_iterations=(13, 14), x0_cov_scale=1.7e-3)))


@pytest.mark.parametrize("status", ["ok", "disagree"])
def test_a_report_with_routes_round_trips_and_an_original_receiver_still_reads_its_figures(status):
    rep = _with_routes(status)
    data = encode_verify(rep)
    assert decode_verify(data) == rep
    obj = json.loads(data)
    assert ORIGINAL_FIELDS <= set(obj) and set(obj["routes"]) == {"saddle", "ipopt"}
    assert obj["routes"]["ipopt"]["ipopt_iterations"] == [13, 14] and "name" not in obj["routes"]["ipopt"]
    assert rep.route("ipopt").x0_cov_scale == 1.7e-3 and rep.route("nope") is None


def test_a_skipped_route_round_trips_without_figures():
    from riskgame.service.codec import VerifyRoute

    rep = VerifyReport("default", "ego", 60, 1e-14, 0.0, (0.0,) * 4, 1, 160.0, nash_gap_rel=(0.0,) * 4, players=4,
                       states=16, routes=(VerifyRoute("saddle", "ok", max_abs_gain_diff=1e-14, nash_gap=(0.0,) * 4,
                                                      nash_gap_rel=(0.0,) * 4, ms=150.0),
                                          VerifyRoute("ipopt", "skipped", "too large: 16 states > 8", ms=0.0)))
    data = encode_verify(rep)
    assert decode_verify(data) == rep
    assert json.loads(data)["routes"]["ipopt"] == {"status": "skipped", "reason": "too large: 16 states > 8", "ms": 0.0}


def test_messages_without_routes_still_decode():
    """The original message and the status-only extension: no routes, an empty tuple."""
    assert decode_verify(ORIGINAL).routes == ()
    assert decode_verify(encode_verify(_bare("skipped", "busy"))).routes == ()


@pytest.mark.parametrize("route,reason", [({"status": "failed"}, "missing_field"),
                                          ({"status": "meh", "reason": "x"}, "bad_value"),
                                          ({"reason": "x"}, "missing_field"),
                                          ({"status": "ok", "max_abs_gain_diff": -1.0}, "bad_value")])
def test_bad_routes_are_rejected(route, reason):
    obj = json.loads(ORIGINAL)
    obj["routes"] = {"ipopt": route}
    with pytest.raises(MessageError) as err:
        decode_verify(json.dumps(obj).encode())
    assert err.value.reason == reason, err.value
