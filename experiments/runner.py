"""Run experiments: their cells as one sweep, then each one's analysis and an index of verdicts."""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path

from .run_report import append_safety_section
from .sweep import run_sweep


@dataclass(frozen=True)
class Experiment:
    name: str
    module: str  # under riskgame.experiments
    analyse: str  # function name in the module
    cells_fn: str = "cells"  # the module's function listing the cells

    def _mod(self):
        return importlib.import_module(f"riskgame.experiments.{self.module}")

    def cells(self, grid: str, runs: int | None, risk_map):
        return getattr(self._mod(), self.cells_fn)(grid, runs, risk_map)

    def grids(self) -> dict:
        return self._mod().GRIDS

    def run_analysis(self, cells, results, out: Path, context: dict) -> dict:
        return getattr(self._mod(), self.analyse)(cells, results, out, context)


EXPERIMENTS = {e.name: e for e in (
    Experiment("lane-changes", "exp_lane_changes", "analyse"),
    Experiment("merge-distance", "exp_merge", "analyse_distance"),
    Experiment("merge-yield", "exp_merge", "analyse_yield"),
    Experiment("baseline", "exp_baseline", "analyse"),
    Experiment("trajectories", "exp_trajectories", "analyse"),
    Experiment("theta-vs-cmetric", "exp_theta_cmetric", "analyse"),
    Experiment("equilibrium-merge", "exp_equilibrium", "analyse_merge"),
    Experiment("equilibrium-baseline", "exp_equilibrium", "analyse_baseline", "baseline_cells"),
    Experiment("two-egos-merge", "exp_equilibrium", "analyse_two_egos", "two_ego_cells"),
    Experiment("safety", "exp_safety", "analyse"),
)}
GRID_NAMES = ("tiny", "full", "sample", "merge")  # "sample", "merge": only experiments that define them (safety)


def reproduce(names, grid: str, out: Path, *, runs: int | None = None, cache: Path | None = None,
              scheduler: str | None = None, workers: int = 2, client=None, isolate: bool = False,
              progress: bool = True, command: str = "", risk_map=None, risk_map_source: str | None = None) -> dict:
    """Run the experiments ``names`` on ``grid``; returns ``{name: summary}`` and writes
    ``<out>/<name>/`` plus ``<out>/index.md``. ``cache`` defaults to ``<out>/cache``.

    ``risk_map`` (default: the shipped map) is the zeta -> theta map of every experiment: the
    online estimates of the cells, the humans' true theta (``truth``) and the classes."""
    from riskgame.models.risk_map import default_risk_map

    if risk_map is None:
        risk_map = default_risk_map()
        risk_map_source = risk_map_source or "the shipped map (models/data/risk_map_default.json)"
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ValueError(f"unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)}")
    if grid not in GRID_NAMES:
        raise ValueError(f"grid must be one of {GRID_NAMES}, got {grid!r}")
    if runs is not None and runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    lacking = [n for n in names if grid not in EXPERIMENTS[n].grids()]
    if lacking:
        having = [n for n in EXPERIMENTS if grid in EXPERIMENTS[n].grids()]
        raise ValueError(f"grid {grid!r} is not defined for {', '.join(lacking)} (it is for: {', '.join(having)})")
    out = Path(out)
    cache = out / "cache" if cache is None else Path(cache)
    plan = {n: EXPERIMENTS[n].cells(grid, runs, risk_map) for n in names}
    every = [c for n in names for c in plan[n]]
    results, stats = run_sweep(every, cache, scheduler=scheduler, workers=workers, client=client, isolate=isolate,
                               progress=progress, desc=",".join(names) if len(names) < 3 else "experiments")
    by_key = {c.key: r for c, r in zip(every, results)}
    summaries = {}
    for n in names:
        exp = EXPERIMENTS[n]
        cells = plan[n]
        res = [by_key[c.key] for c in cells]
        d = out / n
        d.mkdir(parents=True, exist_ok=True)
        context = {"command": command, "grid": grid,
                   "runs": runs if runs is not None else exp.grids()[grid]["runs"],
                   "cells": len(cells), "cached": sum(1 for c in cells if c.key not in stats.computed_keys),
                   "cell_wall_s": sum(float(r.get("wall_s") or 0.0) for r in res),
                   "wall_s": stats.wall_s, "workers": stats.workers or workers, "risk_map": risk_map,
                   "risk_map_source": risk_map_source or "given"}
        summary = exp.run_analysis(cells, res, d, context)
        if n != "safety":  # its own report is all about it; every other one gets the same section
            append_safety_section(d / "report.md", res)
        summary = {"experiment": n, "grid": grid, "runs": context["runs"], "cells": len(cells),
                   "risk_map": f"theta = {risk_map.beta0:.3f} {risk_map.beta1:+.3f} zeta ({context['risk_map_source']})",
                   "cell_wall_s": round(context["cell_wall_s"], 1),
                   **summary}
        (d / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
        summaries[n] = summary
    write_index(out)
    return summaries


def write_index(out: Path) -> Path:
    """``<out>/index.md``: one line per experiment found under ``out`` (its claim verdicts)."""
    lines = ["# Reproduced results", "",
             "Each report gives the claim, our number, the paper's where it has one, and whether the claim holds "
             "in this closed loop. Regenerate: `make reproduce` (or `riskgame reproduce all --grid full`).", "",
             "| experiment | grid | runs per cell | cells | run time of its cells [s] | verdicts | report |",
             "|---|---|---|---|---|---|---|"]
    for name in EXPERIMENTS:
        f = out / name / "summary.json"
        if not f.is_file():
            continue
        s = json.loads(f.read_text())
        verdicts = ", ".join(f"{k.removeprefix('verdict_') if k != 'verdict' else 'claim'}: {v}"
                             for k, v in s.items() if k.startswith("verdict")) or "illustration"
        lines.append(f"| {name} | {s['grid']} | {s['runs']} | {s['cells']} | {s['cell_wall_s']:.0f} | {verdicts} | "
                     f"[{name}/report.md]({name}/report.md) |")
    path = out / "index.md"
    path.write_text("\n".join(lines) + "\n")
    return path
