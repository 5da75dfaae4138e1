"""Figures, and the rule that the models import no plotting library."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from riskgame.models.risk_map import default_risk_map
from riskgame.experiments.figures import plot_risk_map


def test_plot_risk_map_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    z = rng.uniform(3, 8, 40)
    train = np.column_stack([z, 3.65 - 0.76 * z + rng.normal(0, 0.2, 40)])
    path = plot_risk_map(default_risk_map(), train, train[:5] + 0.05, tmp_path / "fig3a.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    plot_risk_map(default_risk_map(), train, None, tmp_path / "train_only.png")


def test_models_import_no_plotting_or_transport():
    code = ("import sys, riskgame.models.cmetric, riskgame.models.trajectory_io, riskgame.models.risk_map, "
            "riskgame.models.behaviour; bad = [m for m in ('matplotlib', 'zenoh', 'networkx') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
