"""Figures. matplotlib is imported inside each function (Agg canvas, no pyplot, no global backend)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from riskgame.models.risk_map import RiskMap

__all__ = ["plot_risk_map"]

CLASS_COLOURS = ("#1a9850", "#91cf60", "#fc8d59", "#d73027")  # very conservative .. very aggressive


def _points(points, name: str) -> np.ndarray:
    a = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, 2))
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name} must have shape [N, 2] (zeta, theta), got {a.shape}")
    return a


def plot_risk_map(risk_map: RiskMap, train_points, test_points, path: str | PathLike) -> Path:
    """Fig. 3a of Chandra et al. (ICRA 2022): theta against zeta, drivers coloured by class.

    Parameters
    ----------
    risk_map : RiskMap
        Draws its line (clamped to ``[theta_min, theta_max]``) and its zeta thresholds.
    train_points, test_points : [N, 2] float or None
        (zeta, theta) of the drivers the map was fitted on (hollow markers) and of new drivers
        (filled markers), coloured by ``risk_map.classify(zeta)``.
    path : path-like
        PNG to write.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    train, test = _points(train_points, "train_points"), _points(test_points, "test_points")
    fig = Figure(figsize=(6.0, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    zs = np.concatenate([train[:, 0], test[:, 0], [3.0, 8.0]])
    lo, hi = float(zs.min()) - 0.3, float(zs.max()) + 0.3
    grid = np.linspace(lo, hi, 200)
    ax.plot(grid, [risk_map.theta(z)[0] for z in grid], color="0.2", lw=1.5,
            label=f"theta = {risk_map.beta1:.2f} zeta + {risk_map.beta0:.2f}"
                  + (f" (R² = {risk_map.r2:.2f})" if risk_map.r2 is not None else ""))
    for t in risk_map.thresholds:
        ax.axvline(t, color="0.6", ls="--", lw=0.8)
    colour = {name: CLASS_COLOURS[k % len(CLASS_COLOURS)] for k, name in enumerate(risk_map.classes)}
    for pts, filled in ((train, False), (test, True)):
        if len(pts) == 0:
            continue
        c = [colour[risk_map.classify(z)] for z in pts[:, 0]]
        ax.scatter(pts[:, 0], pts[:, 1], s=36, linewidths=1.2, edgecolors=c, facecolors=c if filled else "none")
    handles = [Line2D([], [], color="0.2", lw=1.5)]
    labels = [ax.get_lines()[0].get_label()]
    for name in risk_map.classes:
        handles.append(Line2D([], [], ls="", marker="o", color=colour[name]))
        labels.append(name)
    handles += [Line2D([], [], ls="", marker="o", mfc="none", mec="0.3"), Line2D([], [], ls="", marker="o", color="0.3")]
    labels += ["training drivers", "test drivers"]
    ax.legend(handles, labels, fontsize=7, loc="upper right")
    ax.set_xlim(lo, hi)
    ax.set_xlabel("CMetric zeta (higher = more aggressive)")
    ax.set_ylabel("risk sensitivity theta")
    source = risk_map.provenance.get("source", "")
    ax.set_title("Behaviour to risk map" + (f" ({source})" if source else ""), fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png")
    return path
