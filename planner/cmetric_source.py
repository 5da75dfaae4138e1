"""theta from behaviour, online: CMetric of each human's observed window, through the risk map M.

Chandra et al. (ICRA 2022): zeta = CMetric of the human's last ``window_s`` seconds among all
vehicles the planner sees, theta = M(zeta) (``models.risk_map``), clamped to the range the planner
solves. The estimator is the offline one, ``models.cmetric.score_log`` over the kept history with
the same definition, window and stride (``riskgame cmetric`` on the same frames gives the same
zeta and class); ``estimator`` says which. Unless given, the definition is the one the risk map
was fitted on (``RiskMap.cmetric_definition``): the shipped map predates the driver definition,
so until it is refitted the planner scores with the paper definition. Scores are recomputed every
``every_steps`` steps and reused in between. A human without enough history gets the neutral theta, flagged with class
``"neutral (not enough history)"``; one whose estimate has a confidence below
``params.min_confidence`` (too few frames, neighbours or observed surroundings) gets the neutral
theta and ``"neutral (not enough context)"`` instead of a class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from riskgame.models.cmetric import NOT_ENOUGH_CONTEXT, CMetricParams, score_log
from riskgame.models.risk_map import RiskMap, default_risk_map
from riskgame.models.scene import HumanEstimate
from riskgame.models.trajectory import TrajectoryLog

from .history import History

NOT_ENOUGH = "neutral (not enough history)"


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

    def __post_init__(self):
        if self.params is None:  # a map's zeta scale is its definition's: never feed it another's
            self.params = CMetricParams(definition=self.risk_map.cmetric_definition)

    @classmethod
    def default(cls) -> "CMetricTheta":
        """With the shipped risk map (``models/data``)."""
        return cls(default_risk_map())

    @property
    def estimator(self) -> dict:
        """Which estimate this is: ``{"definition", "window_s", "stride_s", "min_confidence"}``."""
        return {"definition": self.params.definition, "window_s": self.window_s, "stride_s": self.stride_s,
                "min_confidence": self.params.min_confidence}

    def _rescore(self, history: History) -> None:
        cols = history.long_arrays()
        if cols["step"].size == 0:
            self._cache = {}
            return
        log = TrajectoryLog.from_arrays(cols["step"], cols["id"], cols["x"], cols["y"], cols["speed"],
                                        lane=cols["lane"], road=cols["road"], dt=history.dt)
        out = {}
        for vid, score in score_log(log, self.params, window_s=self.window_s, stride_s=self.stride_s).items():
            if score.zeta is None:
                continue
            if score.confidence < self.params.min_confidence:
                out[vid] = HumanEstimate(cmetric=float(score.zeta), theta=0.0, cls=NOT_ENOUGH_CONTEXT,
                                         window_s=self.window_s)
                continue
            theta, _clamped = self.risk_map.theta(score.zeta)
            out[vid] = HumanEstimate(cmetric=float(score.zeta), theta=float(theta),
                                     cls=self.risk_map.classify(score.zeta), window_s=self.window_s)
        self._cache = out

    def __call__(self, history: History, human_ids: list[str]) -> dict[str, HumanEstimate]:
        step = history.last_step
        if step is not None and (self._scored_at is None or step - self._scored_at >= self.every_steps
                                 or step < self._scored_at):
            self._rescore(history)
            self._scored_at = step
        neutral = HumanEstimate(cmetric=None, theta=0.0, cls=NOT_ENOUGH, window_s=history.span_s)
        return {h: self._cache.get(h, neutral) for h in human_ids}
