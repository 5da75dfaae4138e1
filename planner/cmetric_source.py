"""theta from behaviour, online: CMetric of each human's observed window, through the risk map M.

Chandra et al. (ICRA 2022): zeta = CMetric of the human's last ``window_s`` seconds among all
vehicles the planner sees, theta = M(zeta) (``models.risk_map``), clamped to the range the planner
solves. The estimator is the offline one, ``models.cmetric.score_log`` over the kept history with
the same definition, window and stride (``riskgame cmetric`` on the same frames gives the same
zeta and class); ``estimator`` says which, and the source logs it (INFO) when it is made, so the
service's log names the definition and window it scores with. Unless given, the definition is the
one the risk map was fitted on (``RiskMap.cmetric_definition``; the shipped map names it in its
provenance). Scores are recomputed every
``every_steps`` steps and reused in between. A human without enough history gets the neutral theta, flagged with class
``"neutral (not enough history)"``; one whose estimate has a confidence below
``params.min_confidence`` (too few frames, neighbours or observed surroundings) gets the neutral
theta and ``"neutral (not enough context)"`` instead of a class.

Fault isolation: a failure is kept with the humans it concerns, never raised into the plan.

* A human whose score or theta cannot be had (``risk_map`` raising, a non-finite zeta or theta)
  gets ``planner.estimates.neutral`` with the reason; the others keep theirs.
* A vehicle with a non-finite or implausible position or speed anywhere in the window is left
  out of the window before scoring and gets the neutral theta with the reason; the others are
  scored without it. (The planning loop keeps implausible states out of the history,
  ``planner.loop``, so this is the last line, not the first.)
* CMetric scores all vehicles of the window in one call (a human's score depends on the others
  around it), so a failure of that call cannot be pinned on one human: every human gets the
  neutral theta with the reason, until the next rescoring; the plan is computed all the same.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from riskgame.models.cmetric import NOT_ENOUGH_CONTEXT, CMetricParams, score_log
from riskgame.models.risk_map import RiskMap, default_risk_map
from riskgame.models.scene import HumanEstimate
from riskgame.models.trajectory import TrajectoryLog

from .estimates import neutral
from .history import History
from .plausibility import POSITION_BOUND_M, StateLimits

NOT_ENOUGH = "neutral (not enough history)"
_LOG = logging.getLogger(__name__)


@dataclass
class CMetricTheta:
    """A theta source (``planner.estimates.ThetaSource``) backed by CMetric and a risk map."""

    risk_map: RiskMap
    params: CMetricParams | None = None  # None: the definition the risk map was fitted on (its provenance)
    every_steps: int = 10
    window_s: float = 5.0  # [s] CMetric window (score_log's), as riskgame cmetric --window
    stride_s: float = 1.0  # [s] window stride (matters only for a history longer than the window)
    _cache: dict = field(default_factory=dict, repr=False)
    _scored_at: int | None = field(default=None, repr=False)
    _failed: dict = field(default_factory=dict, repr=False)  # id -> why its estimate failed
    _all_failed: str | None = field(default=None, repr=False)  # why the last rescoring failed for all

    def __post_init__(self):
        if self.params is None:  # a map's zeta scale is its definition's: never feed it another's
            self.params = CMetricParams(definition=self.risk_map.cmetric_definition)
        e = self.estimator
        _LOG.info("CMetric estimator: definition %s, window %g s, stride %g s, min confidence %g; risk map fitted "
                  "on the %s definition", e["definition"], e["window_s"], e["stride_s"], e["min_confidence"],
                  self.risk_map.cmetric_definition)

    @classmethod
    def default(cls) -> "CMetricTheta":
        """With the shipped risk map (``models/data``)."""
        return cls(default_risk_map())

    def reset(self) -> None:
        """Forget the scores (a new run: the same ids may be other vehicles)."""
        self._cache, self._failed, self._scored_at, self._all_failed = {}, {}, None, None

    @property
    def estimator(self) -> dict:
        """Which estimate this is: ``{"definition", "window_s", "stride_s", "min_confidence"}``."""
        return {"definition": self.params.definition, "window_s": self.window_s, "stride_s": self.stride_s,
                "min_confidence": self.params.min_confidence}

    def _rescore(self, history: History) -> None:
        cols = history.long_arrays()
        bad = _broken_ids(cols)
        self._failed = {vid: "non-finite or implausible values in its window" for vid in bad}
        if bad:
            keep = ~np.isin(cols["id"], sorted(bad))
            cols = {k: v[keep] for k, v in cols.items()}
        if cols["step"].size == 0:
            self._cache = {}
            return
        try:
            log = TrajectoryLog.from_arrays(cols["step"], cols["id"], cols["x"], cols["y"], cols["speed"],
                                            lane=cols["lane"], road=cols["road"], dt=history.dt)
            scores = score_log(log, self.params, window_s=self.window_s, stride_s=self.stride_s)
        except Exception as exc:  # noqa: BLE001 - a failure of CMetric stays with the estimates
            self._fail_all(f"CMetric failed: {type(exc).__name__}: {exc}")
            return
        out = {}
        for vid, score in scores.items():
            if score.zeta is None:
                continue
            try:
                zeta = float(score.zeta)
                if not math.isfinite(zeta):
                    raise ArithmeticError(f"CMetric {zeta!r} is not finite")
                if score.confidence < self.params.min_confidence:
                    out[vid] = HumanEstimate(cmetric=zeta, theta=0.0, cls=NOT_ENOUGH_CONTEXT, window_s=self.window_s)
                    continue
                theta, _clamped = self.risk_map.theta(zeta)
                if not math.isfinite(theta):
                    raise ArithmeticError(f"theta {theta!r} of CMetric {zeta!r} is not finite")
                out[vid] = HumanEstimate(cmetric=zeta, theta=float(theta), cls=self.risk_map.classify(zeta),
                                         window_s=self.window_s)
            except Exception as exc:  # noqa: BLE001 - this human only
                self._failed[vid] = f"estimate failed: {type(exc).__name__}: {exc}"
        self._cache = out

    def _fail_all(self, reason: str) -> None:
        _LOG.warning("%s; every human gets the neutral theta until the next rescoring", reason)
        self._cache = {}
        self._all_failed = reason

    def __call__(self, history: History, human_ids: list[str]) -> dict[str, HumanEstimate]:
        step = history.last_step
        if step is not None and (self._scored_at is None or step - self._scored_at >= self.every_steps
                                 or step < self._scored_at):
            self._all_failed = None
            self._rescore(history)
            self._scored_at = step
        span = history.span_s
        out = {}
        for h in human_ids:
            if h in self._cache:
                out[h] = self._cache[h]
            elif self._all_failed is not None or h in self._failed:
                out[h] = neutral(self._all_failed or self._failed[h], span)
            else:
                out[h] = HumanEstimate(cmetric=None, theta=0.0, cls=NOT_ENOUGH, window_s=span)
        return out


def _broken_ids(cols: dict) -> set[str]:
    """Ids of the vehicles with a non-finite or implausible x, y or speed anywhere in the long
    columns (beyond ``POSITION_BOUND_M`` or the default speed bound of ``StateLimits``)."""
    speed_max = StateLimits().speed_max
    ok = (np.abs(cols["x"]) <= POSITION_BOUND_M) & (np.abs(cols["y"]) <= POSITION_BOUND_M)
    ok &= np.abs(cols["speed"]) <= speed_max  # NaN fails every comparison
    return {str(v) for v in np.unique(cols["id"][~ok])}
