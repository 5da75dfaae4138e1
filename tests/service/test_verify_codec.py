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
