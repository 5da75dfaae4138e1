"""The true theta of a SUMO human: what a population aggressiveness ``a`` means as a risk attitude.

SUMO humans have no theta; they have one aggressiveness ``a`` in [0, 1] that sets their vType
(``sumo_scenarios.population``). The experiments need a theta for them (the "true theta" the
baseline compares against, the theta_2 of the merge grid), so this module fixes one, through the
paper's relation M (``models/data/risk_map_paper_prior.json``: theta = 3.65 - 0.76 zeta, Chandra
et al. 2022 Fig. 3a). It is a fixed modelling choice of the experiments, deliberately not the map
the planner loads: that map is fitted to estimate this truth from measured CMetric
(``riskgame calibrate --source population``, ``docs/calibration.md``)::

    zeta_nominal(a) = ZETA_MIN + (ZETA_MAX - ZETA_MIN) * a        (CMetric's range [3, 8], spread
                                                                   linearly over the population)
    theta_true(a)   = M(zeta_nominal(a))                          (the map's line, clamped)

and its inverse ``a(theta) = (M^-1(theta) - ZETA_MIN) / (ZETA_MAX - ZETA_MIN)``, clipped to [0, 1].
With the shipped map (theta = 3.65 - 0.76 zeta) the population spans theta in [-2.43, +1.37]:
a grid theta outside that range gets the nearest driver SUMO has (a = 1 or a = 0), and the
experiments say so (``clamped``). Whether CMetric measures ``zeta_nominal(a)`` for SUMO's humans
is what the ``theta-vs-cmetric`` experiment checks.
"""

from __future__ import annotations

from functools import lru_cache
from importlib.resources import files

from riskgame.models.risk_map import RiskMap, load_risk_map

SPEC_KEYS = ("beta1", "beta0", "theta_min", "theta_max", "thresholds", "classes")

ZETA_MIN, ZETA_MAX = 3.0, 8.0  # CMetric's range (models.cmetric)


@lru_cache(maxsize=1)
def truth_map() -> RiskMap:
    """The paper's prior relation, the experiments' definition of a SUMO human's true theta."""
    return load_risk_map(files("riskgame.models").joinpath("data/risk_map_paper_prior.json"))


def zeta_nominal(a: float) -> float:
    """The CMetric a driver of aggressiveness ``a`` is taken to have."""
    return ZETA_MIN + (ZETA_MAX - ZETA_MIN) * float(a)


def theta_of_aggressiveness(a: float, risk_map: RiskMap | None = None) -> float:
    """theta_true(a) = M(zeta_nominal(a)), clamped to the map's range."""
    return (risk_map or truth_map()).theta(zeta_nominal(a))[0]


def aggressiveness_of_theta(theta: float, risk_map: RiskMap | None = None) -> tuple[float, bool]:
    """(a, clamped): the population's driver with theta_true(a) = theta, or the nearest end."""
    m = risk_map or truth_map()
    a = ((float(theta) - m.beta0) / m.beta1 - ZETA_MIN) / (ZETA_MAX - ZETA_MIN)
    c = min(max(a, 0.0), 1.0)
    return c, c != a


def risk_map_spec(risk_map: RiskMap) -> dict:
    """What of a map decides theta and class (no provenance): JSON-able, part of a cell's key."""
    d = risk_map.to_json()
    return {k: d[k] for k in SPEC_KEYS}


def risk_map_from_spec(spec: dict) -> RiskMap:
    """The map of ``risk_map_spec`` (for the online estimate of a cell)."""
    return RiskMap(beta1=float(spec["beta1"]), beta0=float(spec["beta0"]), r2=None,
                   theta_min=float(spec["theta_min"]), theta_max=float(spec["theta_max"]),
                   thresholds=tuple(spec["thresholds"]), classes=tuple(spec["classes"]),
                   provenance={"source": "experiment cell"})


def true_class(a: float, risk_map: RiskMap | None = None) -> str:
    """The map's class of ``zeta_nominal(a)`` (the label a perfect CMetric would give)."""
    return (risk_map or truth_map()).classify(zeta_nominal(a))
