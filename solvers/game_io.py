"""Game and solution files (``riskgame.lq_game/1``, ``riskgame.lq_solution/1``).

See ``docs/contracts/lq_game.md``. A 3-D array (2-D for vectors) whose first axis has length T is
time-varying, anything else is constant over t. Every malformed input raises ``GameInputError``
with a one-line message naming the key (and player).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .lq_game import GameInputError, LQGame, LQSolution

GAME_FORMAT = "riskgame.lq_game/1"
SOLUTION_FORMAT = "riskgame.lq_solution/1"


def _reject_constant(name: str):
    raise GameInputError(f"non-finite number {name} in the file")


def _array(value, key: str, who: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise GameInputError(f"{key}{who}: not a numeric array") from None
    if a.dtype == object:
        raise GameInputError(f"{key}{who}: ragged array")
    if not np.all(np.isfinite(a)):
        raise GameInputError(f"{key}{who}: contains a non-finite number")
    return a


def _matrix_stack(value, key: str, who: str, T: int, rows: int, cols: int, horizon_len: int) -> np.ndarray:
    """[rows, cols] constant or [horizon_len, rows, cols] time-varying -> [horizon_len, rows, cols]."""
    a = _array(value, key, who)
    if a.shape == (rows, cols):
        return np.broadcast_to(a, (horizon_len, rows, cols)).copy()
    if a.ndim == 3 and a.shape == (horizon_len, rows, cols):
        return a
    raise GameInputError(
        f"{key}{who}: expected shape [{rows}, {cols}] or [{horizon_len}, {rows}, {cols}], got {list(a.shape)}")


def _vector_stack(value, key: str, who: str, n: int, horizon_len: int) -> np.ndarray:
    a = _array(value, key, who)
    if a.shape == (n,):
        return np.broadcast_to(a, (horizon_len, n)).copy()
    if a.shape == (horizon_len, n):
        return a
    raise GameInputError(f"{key}{who}: expected shape [{n}] or [{horizon_len}, {n}], got {list(a.shape)}")


def _require(d: dict, key: str, who: str = ""):
    if key not in d:
        raise GameInputError(f"{key}{who}: missing required key")
    return d[key]


def game_from_dict(d: dict) -> LQGame:
    """Build an ``LQGame`` from a parsed ``riskgame.lq_game/1`` object."""
    if not isinstance(d, dict):
        raise GameInputError("top level: expected a JSON object")
    fmt = d.get("format")
    if fmt != GAME_FORMAT:
        raise GameInputError(f"format: expected {GAME_FORMAT!r}, got {fmt!r}")
    T = _require(d, "horizon")
    if isinstance(T, bool) or not isinstance(T, int) or T < 1:
        raise GameInputError(f"horizon: expected a positive integer, got {T!r}")
    dt = d.get("dt", 0.1)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise GameInputError(f"dt: expected a positive number, got {dt!r}")
    x0 = _array(_require(d, "x0"), "x0", "")
    if x0.ndim != 1 or x0.size == 0:
        raise GameInputError(f"x0: expected a vector, got shape {list(x0.shape)}")
    n = x0.size
    A = _matrix_stack(_require(d, "A"), "A", "", T, n, n, T)
    W = _matrix_stack(d["W"], "W", "", T, n, n, T) if "W" in d else np.zeros((T, n, n))
    if "x0_cov" in d:
        x0_cov = _array(d["x0_cov"], "x0_cov", "")
        if x0_cov.shape != (n, n):
            raise GameInputError(f"x0_cov: expected shape [{n}, {n}], got {list(x0_cov.shape)}")
    else:
        x0_cov = np.zeros((n, n))
    players = _require(d, "players")
    if not isinstance(players, list) or not players:
        raise GameInputError("players: expected a non-empty list")
    N = len(players)
    names, thetas, Bs, m = [], [], [], []
    for k, p in enumerate(players):
        if not isinstance(p, dict):
            raise GameInputError(f"players[{k}]: expected an object")
        name = p.get("name", f"player{k}")
        if not isinstance(name, str):
            raise GameInputError(f"name (player {k}): expected a string")
        who = f" (player {name})"
        theta = _require(p, "theta", who)
        if isinstance(theta, bool) or not isinstance(theta, (int, float)) or not math.isfinite(theta):
            raise GameInputError(f"theta{who}: expected a finite number, got {theta!r}")
        B = _array(_require(p, "B", who), "B", who)
        if B.ndim == 2 and B.shape[0] == n:
            mi = B.shape[1]
        elif B.ndim == 3 and B.shape[0] == T and B.shape[1] == n:
            mi = B.shape[2]
        else:
            raise GameInputError(f"B{who}: expected shape [{n}, m] or [{T}, {n}, m], got {list(B.shape)}")
        if mi < 1:
            raise GameInputError(f"B{who}: a player needs at least one control")
        Bs.append(_matrix_stack(B, "B", who, T, n, mi, T))
        names.append(name)
        thetas.append(float(theta))
        m.append(mi)
    if len(set(names)) != N:
        raise GameInputError("name: player names must be unique")
    M = sum(m)
    off = np.concatenate([[0], np.cumsum(m)])
    Q = np.zeros((N, T + 1, n, n))
    l = np.zeros((N, T + 1, n))
    R = np.zeros((N, T, M, M))
    for i, p in enumerate(players):
        who = f" (player {names[i]})"
        Qi = _matrix_stack(_require(p, "Q", who), "Q", who, T, n, n, T)
        Q[i, :T] = Qi
        Q[i, T] = _matrix_stack(p["Q_T"], "Q_T", who, T, n, n, 1)[0] if "Q_T" in p else Qi[-1]
        if "l" in p:
            l[i, :T] = _vector_stack(p["l"], "l", who, n, T)
        if "l_T" in p:
            l[i, T] = _vector_stack(p["l_T"], "l_T", who, n, 1)[0]
        Rlist = _require(p, "R", who)
        if not isinstance(Rlist, list) or len(Rlist) != N:
            raise GameInputError(f"R{who}: expected a list of {N} matrices R^ij, one per player")
        for j in range(N):
            R[i, :, off[j]:off[j + 1], off[j]:off[j + 1]] = _matrix_stack(
                Rlist[j], f"R[{j}]", who, T, m[j], m[j], T)
    B = np.concatenate(Bs, axis=2)
    return LQGame(A=A, B=B, W=W, Q=Q, l=l, R=R, theta=np.array(thetas), x0=x0, x0_cov=x0_cov,
                  m=tuple(m), names=tuple(names), dt=float(dt))


def load_game(path: str | Path) -> LQGame:
    """Read a game file; ``GameInputError`` (one line) on any problem, including I/O."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GameInputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GameInputError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    try:
        d = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise GameInputError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno})") from None
    return game_from_dict(d)


def game_to_dict(game: LQGame) -> dict:
    """The game as a ``riskgame.lq_game/1`` object (time-varying arrays written in full)."""
    players = []
    for i in range(game.N):
        s = game.sl(i)
        players.append({
            "name": game.names[i],
            "theta": float(game.theta[i]),
            "B": game.B[:, :, s].tolist(),
            "Q": game.Q[i, :game.T].tolist(),
            "l": game.l[i, :game.T].tolist(),
            "R": [game.R[i][:, game.sl(j), game.sl(j)].tolist() for j in range(game.N)],
            "Q_T": game.Q[i, game.T].tolist(),
            "l_T": game.l[i, game.T].tolist(),
        })
    return {"format": GAME_FORMAT, "horizon": game.T, "dt": game.dt, "A": game.A.tolist(),
            "W": game.W.tolist(), "x0": game.x0.tolist(), "x0_cov": game.x0_cov.tolist(),
            "players": players}


def solution_to_dict(game: LQGame, sol: LQSolution) -> dict:
    """A ``riskgame.lq_solution/1`` object; per-player blocks [T][N][m_i][n]."""
    P = [[sol.strategy.P[t, game.sl(i), :].tolist() for i in range(game.N)] for t in range(game.T)]
    a = [[sol.strategy.alpha[t, game.sl(i)].tolist() for i in range(game.N)] for t in range(game.T)]
    u = [[sol.u_mean[t, game.sl(i)].tolist() for i in range(game.N)] for t in range(game.T)]
    return {"format": SOLUTION_FORMAT, "method": sol.method, "P": P, "alpha": a,
            "x_mean": sol.x_mean.tolist(), "u_mean": u, "risk_cost": sol.risk_cost.tolist(),
            "converged": bool(sol.converged), "iterations": int(sol.iterations),
            "solve_time_s": float(sol.solve_time_s)}


def save_solution(path: str | Path, game: LQGame, sol: LQSolution) -> None:
    Path(path).write_text(json.dumps(solution_to_dict(game, sol)) + "\n", encoding="utf-8")
