"""Counting dropped messages: malformed input is counted and reported, never fatal."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

_LOG = logging.getLogger(__name__)


class RejectCounter:
    """Thread-safe counts of rejected messages by reason, with a rate-limited log.

    Each reason logs its first rejection at once; later ones at most once per ``interval_s``
    per reason, the line saying how many were not logged since. A flood of one malformed
    message costs one log line per interval, and the counts stay exact.

    Parameters
    ----------
    interval_s : minimum time [s] between two log lines of the same reason.
    logger : where the lines go (WARNING); default ``riskgame.service.rejects``.
    clock : monotonic time source [s]; injectable for tests.
    """

    def __init__(
        self,
        interval_s: float = 10.0,
        logger: logging.Logger | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not interval_s >= 0.0:
            raise ValueError(f"interval_s must be >= 0, got {interval_s!r}")
        self._interval_s = interval_s
        self._log = logger or _LOG
        self._clock = clock
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._last_logged: dict[str, float] = {}
        self._unlogged: dict[str, int] = {}

    def reject(self, reason: str, detail: str = "", *, key: str = "") -> None:
        """Count one rejection; log it unless this reason logged within ``interval_s``.

        ``key`` names where the message came from (a Zenoh key), ``detail`` what was wrong.
        """
        now = self._clock()
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1
            last = self._last_logged.get(reason)
            if last is not None and now - last < self._interval_s:
                self._unlogged[reason] = self._unlogged.get(reason, 0) + 1
                return
            self._last_logged[reason] = now
            skipped = self._unlogged.pop(reason, 0)
            total = self._counts[reason]
        detail = " ".join(str(detail).splitlines())
        where = f" on {key}" if key else ""
        more = f" (+{skipped} not logged)" if skipped else ""
        self._log.warning("rejected message%s: %s: %s [%d so far%s]", where, reason, detail, total, more)

    def reject_error(self, err: Exception, *, key: str = "") -> None:
        """Count a :class:`~riskgame.service.codec.MessageError` (or anything with ``reason``)."""
        reason = getattr(err, "reason", type(err).__name__)
        self.reject(reason, getattr(err, "detail", str(err)), key=key)

    def snapshot(self) -> dict[str, int]:
        """A copy of the counts: reason -> number rejected."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        """Number of rejections over all reasons."""
        with self._lock:
            return sum(self._counts.values())

    def flush(self) -> None:
        """Log one line per reason with rejections not yet logged (call at shutdown)."""
        with self._lock:
            pending = self._unlogged
            self._unlogged = {}
            counts = dict(self._counts)
        for reason, skipped in sorted(pending.items()):
            self._log.warning(
                "rejected messages: %s: %d more not logged [%d in all]", reason, skipped, counts[reason]
            )
