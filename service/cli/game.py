"""``riskgame solve`` and ``riskgame verify``: LQ game files in, solutions and comparisons out.

Exit status of ``verify``: 0 within tolerance, 1 not, 2 input error, 3 breakdown (or a
non-unique equilibrium), as in ``docs/contracts/lq_game.md``.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

EXIT_OK, EXIT_MISMATCH, EXIT_INPUT, EXIT_BREAKDOWN = 0, 1, 2, 3


def add_parser(sub) -> None:
    p = sub.add_parser("solve", help="solve an LQ/LEQ game file (riskgame.lq_game/1)",
                       description="Solve a risk-sensitive LQ game file for its feedback Nash equilibrium.")
    p.add_argument("game", help="game file (riskgame.lq_game/1 JSON)")
    p.add_argument("--method", choices=("riccati", "ibr"), default="riccati",
                   help="coupled Riccati recursion, or CasADi/IPOPT iterated best response")
    p.add_argument("-o", "--output", help="write the solution (riskgame.lq_solution/1) here; default stdout")
    p.set_defaults(func=run_solve)

    v = sub.add_parser("verify", help="solve a game both ways and compare",
                       description="Solve by Riccati and by CasADi iterated best response, print the largest "
                                   "differences and the Nash gap. Exit 0 within tolerance, 1 not, 2 input "
                                   "error, 3 breakdown.")
    v.add_argument("game", help="game file (riskgame.lq_game/1 JSON)")
    v.add_argument("--tol", type=float, default=1e-6, help="relative tolerance (default 1e-6)")
    v.set_defaults(func=run_verify)


def _load(path: str):
    from riskgame.solvers.game_io import load_game
    from riskgame.solvers.lq_game import GameInputError

    try:
        return load_game(path)
    except GameInputError as exc:
        print(f"riskgame: input error: {exc}", file=sys.stderr)
        return None


def _solve(game, method: str):
    from riskgame.solvers.lq_game import BreakdownError, NonUniqueEquilibriumError

    try:
        if method == "riccati":
            from riskgame.solvers.riccati import solve_riccati, warm_up
            warm_up()  # so that the reported solve time is not the kernels' first load
            return solve_riccati(game)
        from riskgame.solvers.ibr import iterated_best_response
        return iterated_best_response(game)
    except (BreakdownError, NonUniqueEquilibriumError) as exc:
        print(f"riskgame: {exc}", file=sys.stderr)
        return None


def run_solve(args) -> int:
    from riskgame.solvers.game_io import save_solution, solution_to_dict

    game = _load(args.game)
    if game is None:
        return EXIT_INPUT
    sol = _solve(game, args.method)
    if sol is None:
        return EXIT_BREAKDOWN
    if args.output:
        save_solution(args.output, game, sol)
        print(f"wrote {args.output}: method {sol.method}, risk cost "
              + ", ".join(f"{n}={j:.6g}" for n, j in zip(game.names, sol.risk_cost)), file=sys.stderr)
    else:
        json.dump(solution_to_dict(game, sol), sys.stdout)
        sys.stdout.write("\n")
    return EXIT_OK


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the reference's scale: max|a-b| / max(1, max|b|)."""
    return float(np.max(np.abs(a - b), initial=0.0) / max(1.0, float(np.max(np.abs(b), initial=0.0))))


def run_verify(args) -> int:
    from riskgame.solvers.ibr import nash_gap

    game = _load(args.game)
    if game is None:
        return EXIT_INPUT
    ric = _solve(game, "riccati")
    if ric is None:
        return EXIT_BREAKDOWN
    t0 = time.perf_counter()
    ibr = _solve(game, "ibr")
    if ibr is None:
        return EXIT_BREAKDOWN
    ibr_s = time.perf_counter() - t0
    gap = nash_gap(game, ric.strategy)
    rows = [
        ("P", _rel(ibr.strategy.P, ric.strategy.P)),
        ("alpha", _rel(ibr.strategy.alpha, ric.strategy.alpha)),
        ("mean path", _rel(ibr.x_mean, ric.x_mean)),
        ("risk cost", _rel(ibr.risk_cost, ric.risk_cost)),
    ]
    scale = max(1.0, float(np.max(np.abs(ric.risk_cost))))
    rows.append(("Nash gap", float(np.max(gap)) / scale))
    print(f"game {args.game}: N={game.N} n={game.n} T={game.T} theta={list(map(float, game.theta))}")
    print(f"riccati {ric.solve_time_s * 1e3:.3f} ms; ibr {ibr_s:.2f} s, {ibr.iterations} sweeps, "
          f"converged={ibr.converged}")
    print(f"{'quantity':<10} {'rel. diff':>12}  (tolerance {args.tol:g})")
    ok = ibr.converged
    for name, val in rows:
        flag = "ok" if val <= args.tol else "FAIL"
        ok = ok and val <= args.tol
        print(f"{name:<10} {val:12.3e}  {flag}")
    print("Nash gap per player: " + ", ".join(f"{n}={g:.3e}" for n, g in zip(game.names, gap)))
    return EXIT_OK if ok else EXIT_MISMATCH
