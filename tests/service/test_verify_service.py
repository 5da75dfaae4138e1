"""The planner service's verify hook over a real Zenoh session: every attempt is published on
``riskgame/<world>/verify/<ego>`` and counted by its status in the status queryable."""

from __future__ import annotations

import queue

import pytest

from riskgame.service import keys
from riskgame.service.codec import decode_verify, encode_state
from riskgame.service.planner_node import ServiceConfig
from riskgame.service.verify_worker import VerifySettings
from riskgame.service.zenoh_session import put_json, query_status

from test_planner_node import _publish_until_answered, network, state  # noqa: F401 -- the fixture


@pytest.mark.parametrize("network", [ServiceConfig(verify_every=1, verify=VerifySettings(max_states=4))],
                         indirect=True)
def test_every_attempt_is_published_and_counted(network):  # noqa: F811 -- the imported fixture
    """A two-player game above the size limit: skipped (too large), published and counted."""
    svc, client, pub, plans = network
    reports: queue.Queue = queue.Queue()
    sub = client.declare_subscriber(keys.verify_key("default", "ego"),
                                    lambda s: reports.put(decode_verify(s.payload.to_bytes())))
    _publish_until_answered(pub, encode_state(state(1)), plans, 1)
    rep = reports.get(timeout=10)
    while rep.step != 1:
        rep = reports.get(timeout=10)
    assert rep.status == "skipped" and rep.reason.startswith("too large: 8 states > 4")
    put_json(pub, None, encode_state(state(2)))
    assert reports.get(timeout=10).step == 2
    [status] = query_status(client, keys.planner_status_key("default", "ego"))
    c = status["counters"]
    sub.undeclare()
    assert c["verify_skipped"] >= 2 and c["verify_ok"] == c["verify_disagree"] == c["verify_failed"] == 0
    assert c["verify_latest"]["status"] == "skipped" and c["verify_latest"]["states"] == 8
