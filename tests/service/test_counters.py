"""Reject counting with a rate-limited log."""

from __future__ import annotations

import logging
import threading

from riskgame.service.codec import MessageError
from riskgame.service.counters import RejectCounter


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_counts_by_reason_and_snapshot_is_a_copy():
    counter = RejectCounter()
    counter.reject("not_json", "payload: x")
    counter.reject("not_json", "payload: y")
    counter.reject_error(MessageError("bad_id", "invalid ego 'a/b'"), key="riskgame/default/plan/x")
    snap = counter.snapshot()
    assert snap == {"not_json": 2, "bad_id": 1}
    snap["not_json"] = 99
    assert counter.snapshot()["not_json"] == 2
    assert counter.total == 3


def test_a_flood_logs_one_line_per_interval_per_reason(caplog):
    clock = FakeClock()
    counter = RejectCounter(interval_s=10.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="riskgame.service.counters"):
        for _ in range(1000):
            counter.reject("not_json", "payload: garbage", key="riskgame/default/state")
        counter.reject("bad_type", "step: expected an integer")  # another reason logs at once
        clock.now += 10.0
        counter.reject("not_json", "payload: garbage\nsecond line")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert lines[0] == "rejected message on riskgame/default/state: not_json: payload: garbage [1 so far]"
    assert lines[1].startswith("rejected message: bad_type: step")
    assert lines[2] == "rejected message: not_json: payload: garbage second line [1001 so far (+999 not logged)]"
    assert all("\n" not in line for line in lines)
    assert counter.snapshot() == {"not_json": 1001, "bad_type": 1}


def test_flush_reports_what_was_not_logged(caplog):
    counter = RejectCounter(interval_s=60.0, clock=FakeClock())
    for _ in range(5):
        counter.reject("too_large", "payload: 20000000 bytes")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="riskgame.service.counters"):
        counter.flush()
        counter.flush()  # nothing pending the second time
    assert [r.getMessage() for r in caplog.records] == [
        "rejected messages: too_large: 4 more not logged [5 in all]"
    ]


def test_counting_is_thread_safe():
    counter = RejectCounter(interval_s=1e9, logger=logging.getLogger("test.silent"))
    logging.getLogger("test.silent").disabled = True
    barrier = threading.Barrier(8)

    def work() -> None:
        barrier.wait()
        for i in range(2000):
            counter.reject("bad_type" if i % 2 else "not_json")

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counter.snapshot() == {"bad_type": 8000, "not_json": 8000}
