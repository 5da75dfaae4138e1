"""The behaviour model end to end: a trajectory file -> per vehicle CMetric, theta and class.

``score_file`` is what ``riskgame cmetric`` prints: ``models.cmetric.score_log`` over sliding
windows (the estimator the planner runs online, ``planner/cmetric_source.py``), mapped by the risk
map (``models/risk_map.py``, the shipped default unless another is given). An estimate whose
confidence is below ``CMetricParams.min_confidence`` gets the neutral theta and the class
``"neutral (not enough context)"``, as in the planner.
"""

from __future__ import annotations

import re
from os import PathLike

from .cmetric import NOT_ENOUGH_CONTEXT, CMetricParams, WindowedScore, score_log
from .risk_map import RiskMap, default_risk_map
from .trajectory_io import read_trajectories

__all__ = ["NO_HISTORY_CLASS", "NOT_ENOUGH_CONTEXT", "score_json", "score_file", "id_sort_key"]

NO_HISTORY_CLASS = "neutral"  # class (theta 0) of a vehicle never seen long enough, as in riskgame.plan/1


def id_sort_key(vid: str):
    """Natural order of vehicle ids: digit runs compare as numbers (``"2" < "10"``, ``"h2" < "h10"``)."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.findall(r"\d+|\D+", str(vid))]


def score_json(score: WindowedScore, risk_map: RiskMap, min_confidence: float = 0.0) -> dict:
    """``{"cmetric", "theta", "class", "confidence", "windows", "parts", "indicators"}`` of one vehicle.

    A vehicle without a scored window gets ``cmetric: null``, the neutral ``theta: 0.0`` and class
    ``"neutral"``; one below ``min_confidence`` its zeta, theta 0 and ``"neutral (not enough
    context)"``, as the planner assumes for them.
    """
    if score.zeta is None:
        return {"cmetric": None, "theta": 0.0, "class": NO_HISTORY_CLASS, "confidence": 0.0, "windows": 0,
                "parts": {}, "indicators": {}}
    if score.confidence < min_confidence:
        theta, cls = 0.0, NOT_ENOUGH_CONTEXT
    else:
        theta, _ = risk_map.theta(score.zeta)
        cls = risk_map.classify(score.zeta)
    return {"cmetric": score.zeta, "theta": theta, "class": cls, "confidence": score.confidence,
            "windows": score.windows, "parts": {s: p.to_json() for s, p in score.parts.items()},
            "indicators": dict(score.indicators)}


def score_file(path: str | PathLike, kind: str = "log", window_s: float = 5.0, *, stride_s: float = 1.0,
               params: CMetricParams = CMetricParams(), risk_map: RiskMap | None = None,
               **read_options) -> dict[str, dict]:
    """Score every vehicle of a trajectory file.

    Parameters
    ----------
    path : path-like
    kind : {"log", "fcd", "ngsim"}
        File format (``models/trajectory_io.py``).
    window_s, stride_s : float
        CMetric window and its stride [s] (``score_log``).
    params : CMetricParams
        The definition (``params.definition``) and its parameters.
    risk_map : RiskMap, optional
        Default: the shipped map (``default_risk_map()``).
    **read_options
        Passed to the reader (e.g. ``location=`` for NGSIM, ``dt=``).

    Returns
    -------
    dict
        ``{"<id>": {"cmetric": z, "theta": t, "class": "...", "confidence": c, "windows": n,
        "parts": {...}, "indicators": {...}}}``, JSON-serialisable, ids in natural order
        (``id_sort_key``: numeric ids as numbers).
    """
    log = read_trajectories(path, kind, **read_options)
    risk_map = risk_map or default_risk_map()
    scores = score_log(log, params, window_s=window_s, stride_s=stride_s)
    return {vid: score_json(scores[vid], risk_map, params.min_confidence) for vid in sorted(scores, key=id_sort_key)}
