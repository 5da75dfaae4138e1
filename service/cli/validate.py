"""``riskgame validate-cmetric``: CMetric against SUMO humans whose aggressiveness is known.

Spearman rho between true aggressiveness and zeta, and the ROC AUC separating the most and least
aggressive thirds, over SUMO-only highway runs (``experiments/cmetric_validation.py``). Writes a JSON of every
human's point, a scatter PNG and a short markdown report.
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path

from riskgame.service.errors import UserError

HAND_WRITTEN = "<!-- hand-written: kept when the report is regenerated -->"


def _ints(text: str, what: str) -> list[int]:
    try:
        out = []
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                out += list(range(int(a), int(b) + 1))
            else:
                out.append(int(part))
        return out
    except ValueError:
        raise UserError(f"{what} {text!r}: expected comma-separated integers or ranges like 100-111") from None


def add_parser(sub) -> None:
    p = sub.add_parser("validate-cmetric", help="CMetric vs the true aggressiveness of SUMO humans",
                       description="SUMO drives every vehicle of highway runs on held-out seeds; each human's "
                                   "windowed-mean CMetric is compared with its true aggressiveness: Spearman rho "
                                   "and the ROC AUC of the top vs bottom third.")
    p.add_argument("--seeds", default="100-111", help="seeds, e.g. 100-111 or 100,101 (default 100-111)")
    p.add_argument("--lanes", default="2,3,4", help="lane counts cycled over the seeds (default 2,3,4)")
    p.add_argument("--densities", default="12,20,35,50",
                   help="densities [veh/km/lane] cycled over the seeds (default 12,20,35,50)")
    p.add_argument("--duration", type=float, default=60.0, help="[s] simulated per run (default 60)")
    p.add_argument("--humans", type=int, default=None, help="humans per run (default: the scenario's 11)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel, one process each (default 1)")
    p.add_argument("--out", default="out/validation", help="folder for the JSON and PNG (default out/validation)")
    p.add_argument("--report", metavar="FILE", default=None,
                   help="markdown report to write (e.g. docs/cmetric_validation.md; default <out>/report.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    from dataclasses import asdict

    from riskgame.experiments.cmetric_validation import ValidationSettings, evaluate, plan_runs, plot_validation, report_markdown, run_all

    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    if not args.duration > 0:
        raise UserError("--duration must be positive")
    seeds = _ints(args.seeds, "--seeds")
    lanes = _ints(args.lanes, "--lanes")
    if any(n not in (2, 3, 4) for n in lanes):
        raise UserError("--lanes: each lane count must be 2, 3 or 4")
    try:
        densities = [float(d) for d in args.densities.split(",")]
    except ValueError:
        raise UserError(f"--densities {args.densities!r}: expected comma-separated numbers") from None
    if any(not d > 0 for d in densities):
        raise UserError("--densities must be positive")
    if args.humans is not None and args.humans < 2:
        raise UserError("--humans must be at least 2")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None
    runs = plan_runs(seeds, lanes, densities)
    settings = ValidationSettings(duration_s=args.duration, humans=args.humans)
    print(f"riskgame validate-cmetric: {len(runs)} SUMO-only highway runs of {args.duration:g} s, --jobs {args.jobs}",
          flush=True)
    t0 = time.perf_counter()
    records = run_all(runs, settings, jobs=args.jobs, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    result = evaluate(records)
    parts = ["riskgame", "validate-cmetric", "--seeds", args.seeds, "--lanes", args.lanes, "--densities",
             args.densities, "--duration", f"{args.duration:g}", "--jobs", str(args.jobs), "--out", args.out]
    if args.humans is not None:
        parts += ["--humans", str(args.humans)]
    if args.report:
        parts += ["--report", args.report]
    command = " ".join(shlex.quote(p) for p in parts)
    json_path = out / "cmetric_validation.json"
    fig_path = out / "cmetric_validation.png"
    json_path.write_text(json.dumps({"schema": "riskgame.cmetric_validation/1", "command": command,
                                     "settings": asdict(settings),
                                     "result": result.to_json(), "wall_s": wall, "runs": records}, indent=1) + "\n")
    plot_validation(records, result, fig_path)
    report = Path(args.report) if args.report else out / "report.md"
    report.parent.mkdir(parents=True, exist_ok=True)

    def rel(p: Path) -> str:
        try:
            return os.path.relpath(p.resolve(), report.parent.resolve())
        except ValueError:
            return str(p)

    text = report_markdown(result, runs, settings, command, wall, rel(fig_path), rel(json_path))
    if report.is_file():  # keep the hand-written analysis below the marker of an earlier report
        old = report.read_text()
        if HAND_WRITTEN in old:
            text = text.rstrip("\n") + "\n\n" + old[old.index(HAND_WRITTEN):]
    report.write_text(text)

    def f(x):
        return "n/a" if x is None else f"{x:.3f}"

    print(f"  Spearman rho(a, zeta) = {f(result.rho)} (target >= 0.8), tercile AUC = {f(result.auc)} "
          f"(target >= 0.9), n = {result.n} humans ({result.n_unscored} unscored)")
    print(f"  mean within-run rho = {f(result.rho_per_run_mean)}; humans at the floor zeta = 3: "
          f"{100 * result.zeta_at_floor:.0f} %")
    print(f"  baseline, the mean speed over the run: rho = {f(result.rho_speed)}, AUC = {f(result.auc_speed)}")
    print(f"  by density: " + ", ".join(f"{k}: {f(v['rho'])}" for k, v in result.by_density.items()))
    print(f"  json: {json_path}\n  figure: {fig_path}\n  report: {report}\n  wall time {wall:.0f} s")
    return 0
