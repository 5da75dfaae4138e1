"""Where each human's theta comes from: a pluggable source over the planner's history.

* ``FixedTheta``: every human gets one configured theta.
* ``ConfiguredTheta``: a theta per human id, a default for the rest.
* ``CMetricTheta`` (``planner.cmetric_source``): theta = M(zeta) from the human's observed window.

A source is a callable ``(history, human_ids) -> dict[id, HumanEstimate]``.

Fault isolation: :func:`estimate_each` calls a source so that whatever goes wrong while
estimating (the source raising, an entry that is not a finite estimate) gives the humans concerned
the neutral theta 0, its reason in the class (``"neutral (<reason>)"``, :func:`neutral`), and
never reaches the plan. A source that can tell its humans apart (``CMetricTheta``) isolates its
own failures per human.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Protocol

from riskgame.models.scene import HumanEstimate

from .history import History

MAX_REASON = 200  # [characters] of the reason in a neutral estimate's class


class ThetaSource(Protocol):
    def __call__(self, history: History, human_ids: list[str]) -> dict[str, HumanEstimate]: ...


def label(theta: float) -> str:
    """A class name for a theta given without a CMetric score (sign convention of the paper:
    theta > 0 risk-averse / conservative, theta < 0 risk-seeking / aggressive)."""
    if theta == 0:
        return "neutral"
    return "conservative" if theta > 0 else "aggressive"


@dataclass(frozen=True)
class FixedTheta:
    theta: float = 0.0

    def __call__(self, history: History, human_ids: list[str]) -> dict[str, HumanEstimate]:
        return {h: HumanEstimate(cmetric=None, theta=self.theta, cls=label(self.theta)) for h in human_ids}


@dataclass(frozen=True)
class ConfiguredTheta:
    by_id: dict = field(default_factory=dict)
    default: float = 0.0

    def __call__(self, history: History, human_ids: list[str]) -> dict[str, HumanEstimate]:
        out = {}
        for h in human_ids:
            t = float(self.by_id.get(h, self.default))
            out[h] = HumanEstimate(cmetric=None, theta=t, cls=label(t))
        return out


def neutral(reason: str, window_s: float = 0.0) -> HumanEstimate:
    """The neutral estimate (theta 0) of a human not estimated, with why: class ``"neutral (<reason>)"``
    (one line, the reason cut to ``MAX_REASON`` characters)."""
    text = " ".join(str(reason).split())
    if len(text) > MAX_REASON:
        text = text[:MAX_REASON - 3] + "..."
    return HumanEstimate(cmetric=None, theta=0.0, cls=f"neutral ({text})", window_s=window_s)


def is_neutral_fallback(estimate: HumanEstimate) -> bool:
    """Whether ``estimate`` is a stand-in from :func:`neutral` (not enough history, a failure),
    rather than an estimate (or a configured theta, class ``"neutral"`` included)."""
    return estimate.cls.startswith("neutral (")


def _problem(e: object) -> str | None:
    if not isinstance(e, HumanEstimate):
        return f"estimate is a {type(e).__name__}, not a HumanEstimate"
    if not isinstance(e.theta, int | float) or not math.isfinite(e.theta):
        return f"theta {e.theta!r} is not a finite number"
    if e.cmetric is not None and (not isinstance(e.cmetric, int | float) or not math.isfinite(e.cmetric)):
        return f"CMetric {e.cmetric!r} is not a finite number"
    if not isinstance(e.window_s, int | float) or not (math.isfinite(e.window_s) and e.window_s >= 0):
        return f"window {e.window_s!r} s is not a non-negative number"
    if not isinstance(e.cls, str) or not e.cls:
        return "no class"
    return None


def estimate_each(source: ThetaSource, history: History, human_ids: list[str]) -> tuple[dict[str, HumanEstimate], int]:
    """``source(history, human_ids)``, isolated: ``(estimates, failed)``.

    If the source raises, every human gets :func:`neutral` with the exception as the reason; an
    entry that is not a finite ``HumanEstimate`` is replaced by the neutral one for that human
    only; entries for ids not asked for are dropped. ``failed`` counts the humans replaced.
    Humans the source leaves out stay out (``plan_step`` plays them with theta 0)."""
    try:
        got = source(history, list(human_ids))
        if not isinstance(got, dict):
            raise TypeError(f"the theta source returned a {type(got).__name__}, not a dict")
    except Exception as exc:  # noqa: BLE001 - any failure of an estimator stays with the estimate
        reason = f"theta source failed: {type(exc).__name__}: {exc}"
        return {h: neutral(reason) for h in human_ids}, len(human_ids)
    out, failed = {}, 0
    for h in human_ids:
        if h not in got:
            continue
        problem = _problem(got[h])
        if problem is None:
            out[h] = got[h]
        else:
            out[h] = neutral(f"bad estimate: {problem}")
            failed += 1
    return out, failed
