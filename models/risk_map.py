"""The map M from driving behaviour to risk attitude: CMetric ``zeta`` -> entropic risk ``theta``.

Chandra, Wang, Schwager and Manocha (ICRA 2022, Fig. 3a) fit a line through
(zeta, theta) pairs of simulated drivers with known theta and name four clusters of drivers::

    theta = beta1 * zeta + beta0          (the paper's figure reads beta1 ~ -0.76, beta0 ~ 3.65)

Here the line is a scikit-learn ``LinearRegression`` and the clusters a ``KMeans`` (k = 4, fixed
``random_state``), ordered by zeta and named "very conservative", "conservative", "aggressive",
"very aggressive" (higher zeta = more aggressive). A new driver is classified by zeta alone, against
zeta thresholds: the midpoints between adjacent cluster centres' zeta (exactly KMeans' boundaries
when it clusters zeta alone, the default).

``RiskMap.theta`` clamps to the range the planner can solve, ``[theta_min, theta_max]`` (large
positive theta brings on the neurotic breakdown of the risk-sensitive recursion), and says whether
it clamped. A map is a small JSON file (schema ``riskgame.risk_map/1``) carrying its provenance. The
shipped default (``models/data/risk_map_default.json``) is the output of ``riskgame calibrate
--source population`` (``docs/calibration.md``: fitted on SUMO humans of known aggressiveness, driver
definition, R^2 0.58); the planner-driven calibration (flat on our closed loop, R^2 ~ 0.01) ships as
``models/data/risk_map_planner_calibration.json``, the paper's prior as
``models/data/risk_map_paper_prior.json``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata, resources
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

__all__ = ["CLASS_NAMES", "SCHEMA", "RiskMap", "fit_risk_map", "load_risk_map", "default_risk_map",
           "DEFAULT_MAP_RESOURCE"]

SCHEMA = "riskgame.risk_map/1"
CLASS_NAMES = ("very conservative", "conservative", "aggressive", "very aggressive")  # ascending zeta
DEFAULT_MAP_RESOURCE = "data/risk_map_default.json"
THETA_RANGE = (-5.0, 5.0)  # [-] theta the calibration drives with (the paper's range), the default solvable range


def _package_version() -> str:
    try:
        return metadata.version("riskgame")
    except metadata.PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class RiskMap:
    """``theta = beta1 * zeta + beta0`` clamped to ``[theta_min, theta_max]``, and the zeta classes.

    Attributes
    ----------
    beta1, beta0 : float
        Slope [-/zeta] and intercept [-] of the line.
    r2 : float or None
        Coefficient of determination of the fit (None for a prior that was not fitted).
    theta_min, theta_max : float
        Range of theta the planner can solve; ``theta()`` clamps to it.
    thresholds : tuple of float
        Ascending zeta boundaries between consecutive ``classes`` (one fewer than classes).
    classes : tuple of str
        Class names in ascending zeta.
    centers : tuple of (zeta, theta) or None
        Cluster centres (None for a prior).
    provenance : mapping
        command, seeds, date, package_version, n_points, source and notes: how the map was made.
    """

    beta1: float
    beta0: float
    r2: float | None
    theta_min: float
    theta_max: float
    thresholds: tuple[float, ...]
    classes: tuple[str, ...] = CLASS_NAMES
    centers: tuple[tuple[float, float], ...] | None = None
    provenance: Mapping = field(default_factory=dict)

    def __post_init__(self):
        for name in ("beta1", "beta0", "theta_min", "theta_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"RiskMap.{name} must be finite")
        if not self.theta_min < self.theta_max:
            raise ValueError("RiskMap.theta_min must be below theta_max")
        thresholds = tuple(float(t) for t in self.thresholds)
        classes = tuple(str(c) for c in self.classes)
        if len(thresholds) != len(classes) - 1:
            raise ValueError(f"{len(classes)} classes need {len(classes) - 1} thresholds, got {len(thresholds)}")
        if any(not math.isfinite(t) for t in thresholds) or any(b <= a for a, b in zip(thresholds, thresholds[1:])):
            raise ValueError("RiskMap.thresholds must be finite and strictly ascending")
        centers = None if self.centers is None else tuple((float(z), float(t)) for z, t in self.centers)
        object.__setattr__(self, "thresholds", thresholds)
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "centers", centers)
        object.__setattr__(self, "provenance", MappingProxyType(dict(self.provenance)))

    @property
    def cmetric_definition(self) -> str:
        """The CMetric definition the map was fitted on (``provenance["cmetric"]["definition"]``).

        Maps written before the field existed were fitted on the paper definition: "paper".
        """
        return str(dict(self.provenance.get("cmetric") or {}).get("definition", "paper"))

    def theta(self, zeta: float) -> tuple[float, bool]:
        """Risk attitude of a driver with CMetric ``zeta``: ``(theta, clamped)``.

        ``clamped`` is True when the line left ``[theta_min, theta_max]`` and theta is its end.
        """
        zeta = float(zeta)
        if not math.isfinite(zeta):
            raise ValueError(f"zeta must be finite, got {zeta}")
        raw = self.beta1 * zeta + self.beta0
        theta = min(max(raw, self.theta_min), self.theta_max)
        return theta, theta != raw

    def classify(self, zeta: float) -> str:
        """Class name of ``zeta``: ``classes[k]`` with ``thresholds[k-1] <= zeta < thresholds[k]``."""
        zeta = float(zeta)
        if not math.isfinite(zeta):
            raise ValueError(f"zeta must be finite, got {zeta}")
        return self.classes[int(np.searchsorted(self.thresholds, zeta, side="right"))]

    def to_json(self) -> dict:
        return {"schema": SCHEMA, "beta1": self.beta1, "beta0": self.beta0, "r2": self.r2,
                "theta_min": self.theta_min, "theta_max": self.theta_max, "thresholds": list(self.thresholds),
                "classes": list(self.classes),
                "centers": None if self.centers is None else [list(c) for c in self.centers],
                "provenance": dict(self.provenance)}

    def save(self, path: str | PathLike) -> Path:
        """Write the map as JSON (see :func:`load_risk_map`)."""
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")
        return path

    @classmethod
    def from_json(cls, data: Mapping, source: str = "risk map") -> "RiskMap":
        """Map from its JSON object; unknown or missing keys and a wrong schema are errors."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a JSON object")
        if data.get("schema") != SCHEMA:
            raise ValueError(f"{source}: schema is {data.get('schema')!r}, expected {SCHEMA!r}")
        keys = {"schema", "beta1", "beta0", "r2", "theta_min", "theta_max", "thresholds", "classes", "centers",
                "provenance"}
        unknown, missing = sorted(set(data) - keys), sorted(keys - set(data))
        if unknown or missing:
            raise ValueError(f"{source}: " + "; ".join(
                s for s in (f"unknown key(s) {', '.join(unknown)}" if unknown else "",
                            f"missing key(s) {', '.join(missing)}" if missing else "") if s))
        try:
            return cls(beta1=float(data["beta1"]), beta0=float(data["beta0"]),
                       r2=None if data["r2"] is None else float(data["r2"]),
                       theta_min=float(data["theta_min"]), theta_max=float(data["theta_max"]),
                       thresholds=tuple(data["thresholds"]), classes=tuple(data["classes"]),
                       centers=None if data["centers"] is None else tuple(tuple(c) for c in data["centers"]),
                       provenance=dict(data["provenance"]))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {exc}") from None


def load_risk_map(path: str | PathLike) -> RiskMap:
    """Read a map written by :meth:`RiskMap.save`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}:{exc.lineno}:{exc.colno}: not JSON: {exc.msg}") from None
    return RiskMap.from_json(data, source=str(path))


@lru_cache(maxsize=1)
def default_risk_map() -> RiskMap:
    """The map shipped with the package (``models/data/risk_map_default.json``)."""
    text = resources.files(__package__).joinpath(DEFAULT_MAP_RESOURCE).read_text()
    return RiskMap.from_json(json.loads(text), source=DEFAULT_MAP_RESOURCE)


def _default_cmetric() -> dict:
    from .cmetric import CMetricParams

    return {"definition": CMetricParams().definition, "window_s": 5.0, "stride_s": 1.0}


def fit_risk_map(zeta, theta, seeds_info, *, n_clusters: int = 4, features: str = "zeta", random_state: int = 0,
                 n_init: int = 10, theta_range: tuple[float, float] = THETA_RANGE, command: str | None = None,
                 notes: str = "", cmetric: Mapping | None = None, source: str = "calibration") -> RiskMap:
    """Fit M on (zeta, theta) pairs of drivers with known theta.

    Parameters
    ----------
    zeta, theta : [N] float
        CMetric of each driver and the theta it was driven with.
    seeds_info
        JSON-serialisable description of the runs (seeds, scenarios), stored in the provenance.
    n_clusters : int
        Number of classes (4 in the paper; names from ``CLASS_NAMES`` when 4, else ``"class k"``).
    features : {"zeta", "zeta_theta"}
        KMeans on zeta alone, or on (zeta, theta) standardised per coordinate.
    random_state, n_init : int
        KMeans seed and restarts (fixed: the fit is reproducible).
    theta_range : (float, float)
        ``[theta_min, theta_max]`` the map clamps to.
    command : str, optional
        The command that regenerates the map (default: this process' command line).
    notes : str
        Free text for the provenance.
    source : str
        What the drivers of known theta were (``provenance["source"]``): "calibration" (planner-driven
        runs) or "population calibration" (SUMO humans, ``experiments.population_calibration``).
    cmetric : mapping, optional
        How the zetas were made, stored as ``provenance["cmetric"]`` (``{"definition", "window_s",
        "stride_s"}``); default: ``CMetricParams()``'s definition (what ``score_log`` uses by default)
        with 5 s windows, stride 1 s. The planner and ``riskgame cmetric`` use a map with zetas of
        the definition it names (``RiskMap.cmetric_definition``).

    Returns
    -------
    RiskMap
        With ``r2`` of the line, cluster centres ordered by zeta and thresholds between them.
    """
    from sklearn.cluster import KMeans
    from sklearn.linear_model import LinearRegression

    z = np.asarray(zeta, dtype=np.float64).reshape(-1)
    t = np.asarray(theta, dtype=np.float64).reshape(-1)
    if z.shape != t.shape:
        raise ValueError(f"zeta and theta must have the same length, got {z.size} and {t.size}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(t))):
        raise ValueError("zeta and theta must be finite")
    if np.unique(z).size < max(n_clusters, 2):
        raise ValueError(f"need at least {max(n_clusters, 2)} distinct zeta values, got {np.unique(z).size}")
    if features not in ("zeta", "zeta_theta"):
        raise ValueError(f"features must be 'zeta' or 'zeta_theta', got {features!r}")
    line = LinearRegression().fit(z[:, None], t)
    beta1, beta0 = float(line.coef_[0]), float(line.intercept_)
    r2 = float(line.score(z[:, None], t))
    X = z[:, None] if features == "zeta" else np.column_stack([z, t])
    mean, scale = X.mean(axis=0), X.std(axis=0)
    scale[scale == 0] = 1.0
    km = KMeans(n_clusters=n_clusters, random_state=random_state, n_init=n_init).fit((X - mean) / scale)
    label = km.labels_
    centers = np.array([[z[label == k].mean(), t[label == k].mean()] for k in range(n_clusters)])
    centers = centers[np.argsort(centers[:, 0])]
    thresholds = tuple(0.5 * (centers[1:, 0] + centers[:-1, 0]))
    classes = CLASS_NAMES if n_clusters == 4 else tuple(f"class {k}" for k in range(n_clusters))
    provenance = {
        "source": source,
        "command": command if command is not None else " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "seeds": seeds_info,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "package_version": _package_version(),
        "n_points": int(z.size),
        "clustering": {"method": "KMeans", "features": features, "n_clusters": n_clusters,
                       "random_state": random_state, "n_init": n_init},
        "notes": notes,
        "cmetric": dict(cmetric) if cmetric is not None else _default_cmetric(),
    }
    return RiskMap(beta1=beta1, beta0=beta0, r2=r2, theta_min=float(theta_range[0]), theta_max=float(theta_range[1]),
                   thresholds=thresholds, classes=classes, centers=tuple(map(tuple, centers)), provenance=provenance)
