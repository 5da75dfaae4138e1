"""Riccati LEQ solver speed: the 2-player case, the dense and the structured kernel side by side
for N = 2..8 players on the planner's structure, scaling in N and T, and ratios against a plain
numpy implementation of the same recursion and (when available) the CasADi best response.

Run: ``python -m benchmarks.bench_riccati [--quick]``; prints tables (with issue 14's targets
beside the figures), writes ``benchmarks/results/riccati.json``. Each time is the median (and the
best) of repeated solves in this process, all variants measured side by side, interleaved, in
several rounds with the machine's load average noted per round (the machine is shared: the best
of many repeats is the figure least disturbed by other processes; the table reports the median
over rounds, and the structured / dense ratio within each round).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from riskgame.solvers.lq_game import LQGame
from riskgame.solvers.random_games import planner_structured_game
from riskgame.solvers.riccati import riccati_gains, riccati_pass, solve_riccati, warm_up

RESULTS = Path(__file__).resolve().parent / "results" / "riccati.json"


def bench_game(N: int, n_per: int, T: int, seed: int = 0) -> LQGame:
    """N players, each with an n_per-state double-integrator-like block and a 2-D control;
    coupled quadratic costs, noise on every state, thetas of mixed sign."""
    rng = np.random.default_rng(seed)
    n, M = N * n_per, 2 * N
    A = 0.95 * np.eye(n) + 0.05 * rng.standard_normal((n, n)) / np.sqrt(n)  # stable: no breakdown at T=400
    B = 0.1 * rng.standard_normal((n, M))
    Q, l, R = [], [], []
    for i in range(N):
        q = rng.standard_normal((n, n))
        Q.append(np.tile(q @ q.T / n + 0.1 * np.eye(n), (T + 1, 1, 1)))
        l.append(0.1 * rng.standard_normal((T + 1, n)))
        r = np.eye(M) * 0.1
        r[2 * i:2 * i + 2, 2 * i:2 * i + 2] = np.eye(2)
        R.append(np.tile(r, (T, 1, 1)))
    theta = np.linspace(-0.2, 0.2, N)
    return LQGame(A=np.tile(A, (T, 1, 1)), B=np.tile(B, (T, 1, 1)), W=np.tile(1e-4 * np.eye(n), (T, 1, 1)),
                  Q=np.array(Q), l=np.array(l), R=np.array(R), theta=theta, x0=rng.standard_normal(n),
                  x0_cov=np.zeros((n, n)), m=(2,) * N)


def planner_game(N: int, T: int, seed: int = 0) -> LQGame:
    """The planner's structure (``solvers.random_games.planner_structured_game``), thetas of
    mixed sign."""
    return planner_structured_game(np.random.default_rng(seed), N, T, np.linspace(-0.2, 0.2, N))


#: issue 14's targets for the LEQ solve at T = 50 [ms]; 2 players: no slower than the dense
#: kernel on the same game (today's solver; 0.13-0.36 ms in the issue)
TARGET_MS = {8: 2.0, 4: 0.5}


def side_by_side(fns: dict, repeats: int, budget_s: float) -> dict:
    """Wall-clock median, best [s] and count of each function, and the best process CPU time [s]
    (all threads: less disturbed by other load than the wall clock); calls interleaved so that
    load changes hit all alike."""
    ts = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    t_end = time.perf_counter() + budget_s
    for _ in range(repeats):
        for k, fn in fns.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
        if time.perf_counter() > t_end and len(ts[k]) >= 5:
            break
    return {k: (float(np.median(v)), float(np.min(v)), len(v), float(np.min(cpu[k]))) for k, v in ts.items()}


def structured_table(Ns, T: int, repeats: int, budget_s: float, rounds: int = 3) -> list[dict]:
    """Dense vs structured kernel (and the structured pass with theta*) on ``planner_game``.

    ``rounds`` rounds, each measuring all variants of one N interleaved (``side_by_side``) with the
    load average noted before it; a figure is the median over rounds of each round's best (and of
    each round's median), and the structured / dense ratio is taken within a round, so that load
    changes between rounds cancel in it."""
    rows = []
    print(f"\nLEQ solve on the planner's structure (N double integrators, T={T}), [ms]: median over "
          f"{rounds} rounds of the best / of the median of interleaved repeats; load {_load()}")
    print(f"{'N':>3} {'n':>4} {'dense':>15} {'structured':>15} {'+ theta*':>15} {'ratio s/d':>9}   "
          f"target (verdict on the structured best)   load (1 min) per round")
    for N in Ns:
        g = planner_game(N, T)
        P_d = riccati_gains(g, structure="dense")[0]
        P_s = riccati_gains(g, structure="structured")[0]
        err = float(np.max(np.abs(P_s - P_d)) / np.max(np.abs(P_d)))
        assert err < 1e-10, f"structured and dense kernels disagree: {err:.1e}"
        fns = {"dense": lambda: riccati_gains(g, structure="dense"),
               "structured": lambda: riccati_gains(g, structure="structured"),
               "bound": lambda: riccati_pass(g, bound=True, structure="structured"),
               "auto": lambda: solve_riccati(g)}
        per_round, loads = [], []
        for _ in range(rounds):
            loads.append(os.getloadavg()[0])
            per_round.append(side_by_side(fns, repeats, budget_s / rounds))
        med = {k: {"best": float(np.median([r[k][1] for r in per_round])),
                   "median": float(np.median([r[k][0] for r in per_round])),
                   "cpu_best": float(np.median([r[k][3] for r in per_round]))} for k in fns}
        ratio = float(np.median([r["structured"][1] / r["dense"][1] for r in per_round]))
        sb, db = med["structured"]["best"], med["dense"]["best"]
        target = TARGET_MS.get(N)
        if N == 2:
            tgt = f"<= dense ({db * 1e3:.3f}): {'met' if sb <= db else 'MISSED'}"
        elif target is not None:
            tgt = f"<= {target:g} ms: {'met' if sb * 1e3 <= target else 'MISSED'} (CPU {med['structured']['cpu_best'] * 1e3:.3f})"
        else:
            tgt = ""
        cell = " ".join(f"{med[k]['best'] * 1e3:7.3f} / {med[k]['median'] * 1e3:6.3f}" for k in ("dense", "structured", "bound"))
        print(f"{N:>3} {g.n:>4} {cell} {ratio:9.2f}   {tgt:<40} {' '.join(f'{x:.1f}' for x in loads)}")
        rows.append({"N": N, "n": g.n, "T": T, "rounds": rounds, "load_1min_per_round": loads,
                     "dense_ms": med["dense"]["median"] * 1e3, "dense_best_ms": db * 1e3,
                     "structured_ms": med["structured"]["median"] * 1e3, "structured_best_ms": sb * 1e3,
                     "structured_bound_ms": med["bound"]["median"] * 1e3,
                     "structured_bound_best_ms": med["bound"]["best"] * 1e3,
                     "dense_cpu_best_ms": med["dense"]["cpu_best"] * 1e3,
                     "structured_cpu_best_ms": med["structured"]["cpu_best"] * 1e3,
                     "structured_bound_cpu_best_ms": med["bound"]["cpu_best"] * 1e3,
                     "ratio_structured_to_dense": ratio,
                     "auto_solve_ms": med["auto"]["median"] * 1e3, "repeats": per_round[0]["dense"][2],
                     "max_rel_diff_P": err, "target_ms": target})
    return rows


def against_revision(rev: str, Ns, T: int, repeats: int, rounds: int = 3) -> list[dict]:
    """Before / after: the structured kernel of git revision ``rev`` (its solvers/_kernels.py,
    compiled here from ``git show``) and today's, called side by side on the same arguments
    (kernel calls only, no Python wrapper), in ``rounds`` rounds; [ms] median over rounds of
    each round's best, the ratio within each round."""
    import importlib.util
    import subprocess
    import sys
    import tempfile

    from riskgame.solvers import _kernels as K
    from riskgame.solvers.riccati import SINGULAR_RTOL, cached_structure

    root = Path(__file__).resolve().parent.parent
    src = subprocess.run(["git", "show", f"{rev}:solvers/_kernels.py"], cwd=root, check=True,
                         capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "kernels_before.py"
        f.write_text(src.replace("cache=True", "cache=False"))
        spec = importlib.util.spec_from_file_location("kernels_before", f)
        old = importlib.util.module_from_spec(spec)
        sys.modules["kernels_before"] = old
        spec.loader.exec_module(old)
    rows = []
    print(f"\nbefore ({rev}) / after, structured kernel on planner_game, T={T}, [ms] median over {rounds} "
          f"rounds of the best; load {_load()}")
    print(f"{'N':>3} {'before':>8} {'after':>8} {'after/before':>12}   load (1 min) per round")
    for N in Ns:
        g = planner_game(N, T)
        s = cached_structure(g)
        args = (s.ptr, s.rows, s.values, s.G, s.g_ptr, s.g_rows, s.g_values, g.Q, g.l, g.R, g.theta,
                np.asarray(g.offsets, dtype=np.int64), g.x0, g.x0_factor, SINGULAR_RTOL)
        a, b = old.riccati_structured_kernel(*args, False), K.riccati_structured_kernel(*args, False)
        assert np.max(np.abs(a[0] - b[0])) <= 1e-10 * np.max(np.abs(a[0]))
        fns = {"before": lambda: old.riccati_structured_kernel(*args, False),
               "after": lambda: K.riccati_structured_kernel(*args, False),
               "before_bound": lambda: old.riccati_structured_kernel(*args, True),
               "after_bound": lambda: K.riccati_structured_kernel(*args, True)}
        res, loads = [], []
        for _ in range(rounds):
            loads.append(os.getloadavg()[0])
            res.append(side_by_side(fns, repeats, 1e9))
        best = {k: float(np.median([r[k][1] for r in res])) * 1e3 for k in fns}
        ratio = float(np.median([r["after"][1] / r["before"][1] for r in res]))
        ratio_b = float(np.median([r["after_bound"][1] / r["before_bound"][1] for r in res]))
        print(f"{N:>3} {best['before']:8.3f} {best['after']:8.3f} {ratio:12.2f}   "
              f"(with theta*: {best['before_bound']:.3f} -> {best['after_bound']:.3f}, {ratio_b:.2f})   "
              f"{' '.join(f'{x:.1f}' for x in loads)}")
        rows.append({"N": N, "rev": rev, "loads": loads, **{f"{k}_best_ms": v for k, v in best.items()},
                     "ratio": ratio, "ratio_bound": ratio_b})
    return rows


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.2f} / {b:.2f} / {c:.2f} (1/5/15 min, {os.cpu_count()} cores)"


def numpy_riccati(g: LQGame):
    """The same recursion (contracts/lq_game.md) as a plain numpy loop: the baseline."""
    T, n, N = g.T, g.n, g.N
    Z = [g.Q[i, T].copy() for i in range(N)]
    z = [g.l[i, T].copy() for i in range(N)]
    P = np.zeros((T, g.M, n))
    a = np.zeros((T, g.M))
    for t in reversed(range(T)):
        W = g.W[t]
        Zt, zt = [], []
        for i in range(N):
            S = np.eye(n) - g.theta[i] * W @ Z[i]
            Zt.append(np.linalg.solve(S.T, Z[i].T).T)
            zt.append(np.linalg.solve(np.eye(n) - g.theta[i] * Z[i] @ W, z[i]))
        S = np.zeros((g.M, g.M))
        rhs = np.zeros((g.M, n + 1))
        for i in range(N):
            s = g.sl(i)
            BZ = g.B[t][:, s].T @ Zt[i]
            S[s] = BZ @ g.B[t]
            S[s, s] += g.R[i, t][s, s]
            rhs[s, :n] = BZ @ g.A[t]
            rhs[s, n] = g.B[t][:, s].T @ zt[i]
        X = np.linalg.solve(S, rhs)
        P[t], a[t] = X[:, :n], X[:, n]
        F = g.A[t] - g.B[t] @ P[t]
        beta = -g.B[t] @ a[t]
        for i in range(N):
            Ri = g.R[i, t]
            Z[i] = g.Q[i, t] + P[t].T @ Ri @ P[t] + F.T @ Zt[i] @ F
            z[i] = g.l[i, t] + P[t].T @ Ri @ a[t] + F.T @ (zt[i] + Zt[i] @ beta)
    return P, a


def median_time(fn, repeats: int, budget_s: float = 5.0) -> float:
    ts = []
    t_end = time.perf_counter() + budget_s
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and len(ts) >= 5:
            break
    return float(np.median(ts))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="bench_riccati")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, no T scaling, no CasADi")
    ap.add_argument("--against", metavar="REV", help="only the before/after table of the structured kernel "
                    "against git revision REV (e.g. main)")
    args = ap.parse_args(argv)
    if args.against:
        warm_up()
        return {"against": against_revision(args.against, (2, 4, 8), 50, 200)}
    warm_up()
    out = {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
           "load_before": os.getloadavg(), "cases": [], "structured": [], "scaling": []}
    print(f"machine load (1/5/15 min): {_load()}")
    print("Riccati LEQ solve, median [ms] (numba kernel; numpy loop of the same recursion as baseline)")
    print(f"{'case':<28} {'riccati':>9} {'numpy':>9} {'ratio':>7}")
    for label, N, n_per, T in (("2 players x 2 states, T=50", 2, 2, 50), ("2 players x 4 states, T=50", 2, 4, 50)):
        g = bench_game(N, n_per, T)
        ric = median_time(lambda: solve_riccati(g), 300 if args.quick else 2000)
        ref = median_time(lambda: numpy_riccati(g), 20 if args.quick else 200)
        P_ref, _ = numpy_riccati(g)
        assert np.allclose(solve_riccati(g).strategy.P, P_ref, rtol=1e-9, atol=1e-9)
        out["cases"].append({"case": label, "N": N, "n": N * n_per, "T": T, "riccati_ms": ric * 1e3,
                             "numpy_ms": ref * 1e3, "speedup": ref / ric})
        print(f"{label:<28} {ric * 1e3:9.3f} {ref * 1e3:9.3f} {ref / ric:7.1f}x")
    out["structured"] = structured_table(range(2, 9), 50, 100 if args.quick else 400,
                                         3.0 if args.quick else 12.0, rounds=2 if args.quick else 3)
    try:
        from riskgame.solvers.ibr import iterated_best_response
    except ImportError:
        iterated_best_response = None
    if iterated_best_response is not None and not args.quick:
        g = bench_game(2, 2, 50)
        ric = median_time(lambda: solve_riccati(g), 500)
        t0 = time.perf_counter()
        iterated_best_response(g.with_(x0_cov=1e-2 * np.eye(g.n)), init=None)
        ibr = time.perf_counter() - t0
        out["ibr"] = {"case": "2 players x 2 states, T=50", "ibr_s": ibr, "ratio_to_riccati": ibr / ric}
        print(f"CasADi iterated best response on the same game: {ibr:.2f} s ({ibr / ric:,.0f}x the Riccati solve)")
    if not args.quick:
        print("\nscaling: N players x 4 states, dense random dynamics (bench_game; the dense kernel), "
              "median [ms]")
        Ts = (25, 50, 100, 200, 400)
        print(f"{'N':>3} " + " ".join(f"{'T=' + str(T):>9}" for T in Ts))
        for N in range(2, 9):
            row = []
            for T in Ts:
                g = bench_game(N, 4, T)
                t = median_time(lambda: solve_riccati(g), 200, budget_s=2.0)
                row.append(t * 1e3)
                out["scaling"].append({"N": N, "n": 4 * N, "T": T, "riccati_ms": t * 1e3})
            print(f"{N:>3} " + " ".join(f"{v:9.3f}" for v in row))
    out["load_after"] = os.getloadavg()
    print(f"machine load after (1/5/15 min): {_load()}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {RESULTS}")
    return out


if __name__ == "__main__":
    main()
