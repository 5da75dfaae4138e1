"""`riskgame watch`'s line for a cross-check result: the verdict, then each route's own."""

from riskgame.service.cli.watch import format_verify
from riskgame.service.codec import VerifyReport, VerifyRoute, decode_verify, encode_verify


def _report(ipopt: VerifyRoute, status="ok", reason=None) -> VerifyReport:
    saddle = VerifyRoute("saddle", "ok", max_abs_gain_diff=1.1e-14, nash_gap=(0.0, 1e-12), nash_gap_rel=(0.0, 3e-16),
                         ms=38.0)
    rep = VerifyReport("default", "ego", 200, 1.3e-10, 2e-11, (0.0, 1e-12), 1, 6166.0, status=status, reason=reason,
                       nash_gap_rel=(0.0, -2e-16), players=2, states=8, routes=(saddle, ipopt))
    return decode_verify(encode_verify(rep))  # what watch receives


def test_watch_shows_both_routes():
    line = format_verify(_report(VerifyRoute("ipopt", "ok", max_abs_gain_diff=1.3e-10, nash_gap=(0.0, 1e-12),
                                             nash_gap_rel=(0.0, -2e-16), ms=4936.0, ipopt_iterations=(13, 14))))
    assert line.startswith("ego step   200 verify OK       N=2 n=8  gain diff 1.3e-10, Nash gap -2.0e-16 rel, 6.2 s")
    assert "| saddle OK gain 1.1e-14 gap 3.0e-16 38 ms" in line
    assert "| ipopt OK gain 1.3e-10 gap -2.0e-16 it=13,14 4.9 s" in line


def test_watch_says_why_a_route_did_not_check():
    line = format_verify(_report(VerifyRoute("ipopt", "skipped", "busy: the IPOPT route checks step 180", ms=0.0)))
    assert line.endswith("| ipopt SKIPPED (busy: the IPOPT route checks step 180)")
    line = format_verify(_report(VerifyRoute("ipopt", "disagree", "gain difference 0.01 > 1e-06",
                                             max_abs_gain_diff=0.01, nash_gap=(0.0, 1e-3), nash_gap_rel=(0.0, 1e-6),
                                             ms=5000.0), "disagree", "ipopt: gain difference 0.01 > 1e-06"))
    assert "verify DISAGREE" in line and line.endswith("| ipopt DISAGREE gain 1.0e-02 gap 1.0e-06 5.0 s "
                                                        "(gain difference 0.01 > 1e-06)")
    assert line.count("gain difference 0.01") == 1  # the route says why, once
