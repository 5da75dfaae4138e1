"""``make bench``: every benchmark, one after the other, results in ``benchmarks/results/``, then
every figure of the speed issue's targets (issue 14) beside its target, with the machine's load.

``python -m benchmarks.run [name ...]`` runs only the named benchmarks (e.g. ``bench_riccati``);
the target table then reads the other figures from their last results file and says so.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
from pathlib import Path

BENCHMARKS = ("bench_riccati", "bench_loop", "profile_plan", "bench_bridge", "bench_cmetric", "bench_shield",
              "bench_multi_ego")
RESULTS = Path(__file__).resolve().parent / "results"
#: a results file for the many-egos target, written by the benchmark that measures it
MULTI_EGO = "multi_ego_realtime.json"  # benchmarks/bench_multi_ego.py, real-time pacing


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} / {b:.2f} / {c:.2f} (1/5/15 min) on {os.cpu_count()} cores"


def _read(name: str, fresh: set[str], bench: str) -> tuple[dict | None, str]:
    f = RESULTS / name
    if not f.exists():
        return None, "not measured"
    when = time.strftime("%Y-%m-%d %H:%M", time.gmtime(f.stat().st_mtime))
    return json.loads(f.read_text()), ("this run" if bench in fresh else f"last {name}, file time {when} UTC")


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("met" if ok else "MISSED")


def target_rows(fresh: set[str]) -> list[tuple[str, str, str, str, str]]:
    """(figure, measured, target, verdict, source) for every target of issue 14."""
    rows = []
    ric, src = _read("riccati.json", fresh, "bench_riccati")
    by_n = {r["N"]: r for r in (ric or {}).get("structured", [])}
    for N, target in ((8, 2.0), (4, 0.5)):
        r = by_n.get(N)
        if r is None:
            rows.append((f"LEQ solve T=50, {N} players", "-", f"<= {target:g} ms", "n/a", src))
            continue
        rows.append((f"LEQ solve T=50, {N} players (structured)",
                     f"{r['structured_best_ms']:.3f} ms best, {r['structured_ms']:.3f} median "
                     f"(dense {r['dense_best_ms']:.3f})",
                     f"<= {target:g} ms", _verdict(r["structured_best_ms"] <= target), src))
    r = by_n.get(2)
    if r is not None:
        rows.append(("LEQ solve T=50, 2 players (structured)",
                     f"{r['structured_best_ms']:.3f} ms best, {r['structured_ms']:.3f} median",
                     f"<= today's dense kernel on the same game ({r['dense_best_ms']:.3f} ms best; "
                     f"issue: 0.13-0.36 ms)", _verdict(r["structured_best_ms"] <= r["dense_best_ms"]), src))
    loop, src = _read("loop.json", fresh, "bench_loop")
    cases = {c["humans_in_game"]: c for c in (loop or {}).get("cases", [])}
    for humans, p50, p99 in ((6, 10.0, 30.0), (3, 5.0, None)):
        c = cases.get(humans)
        if c is None:
            rows.append((f"planner latency over Zenoh, 1 ego + {humans} humans", "-", f"p50 <= {p50:g} ms", "n/a", src))
            continue
        ok = c["latency_ms_median"] <= p50 and (p99 is None or c["latency_ms_p99"] <= p99)
        tgt = f"p50 <= {p50:g} ms" + (f", p99 <= {p99:g} ms" if p99 else "")
        rows.append((f"planner latency over Zenoh, 1 ego + {humans} humans",
                     f"p50 {c['latency_ms_median']:.1f} ms, p99 {c['latency_ms_p99']:.1f} ms", tgt, _verdict(ok),
                     src + " (the planner as configured: spacing and road-edge constraints, shield)"))
    multi, src = _read(MULTI_EGO, fresh, "bench_multi_ego")
    case = next((c for c in (multi or {}).get("cases", []) if c.get("case") == "multi"), None)
    if case is None:
        rows.append(("10 egos + 100 humans, riskgame sim --realtime, one multi-ego serve", "-",
                     "every ego a plan every step, median latency <= 50 ms", "n/a", src))
    else:
        med, every = case["latency_ms_median"], bool(case["every_ego_every_step"])
        rows.append(("10 egos + 100 humans, riskgame sim --realtime, one multi-ego serve",
                     f"median {med:.1f} ms, p99 {case['latency_ms_p99']:.1f} ms, every ego every step: {every}",
                     "every ego a plan every step, median latency <= 50 ms", _verdict(med <= 50.0 and every), src))
    return rows


def print_targets(fresh: set[str], load_before: str) -> None:
    print("\n== issue 14 targets (benchmarks, not timed tests)")
    print(f"machine: {load_before} at the start, {_load()} now")
    for fig, val, tgt, verdict, src in target_rows(fresh):
        print(f"- {fig}: {val}  | target {tgt}  | {verdict}  [{src}]")


def main(argv: list[str]) -> int:
    names = argv or BENCHMARKS
    load_before = _load()
    print(f"make bench: {load_before}")
    fresh = set()
    for name in names:
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
        except ModuleNotFoundError as exc:
            print(f"== {name}: not available ({exc})")
            continue
        print(f"\n== {name}")
        mod.main([])
        fresh.add(name)
    print_targets(fresh, load_before)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
