"""Driving costs of one player of the game as small parts, each knowing its value and its
Gauss–Newton model (the ilqgames cost classes, vectorised over time).

A ``CostTerm`` maps the joint path X [T+1, n] to its cost per step (``value -> [T+1]``) and to a
quadratic model about X in absolute coordinates (``gauss_newton -> (Q [T+1, n, n], l [T+1, n])``,
``1/2 x'Q_t x + l_t'x`` up to a constant). A player's state cost is a ``PlayerCost``: a tuple of
terms; its value and model are the sums over the terms. Control effort ``1/2 u_i' R_ii u_i`` is
not a term: it is exactly quadratic and lives in the game's R, so the LQ approximation has no
linear control term.

Every term here is a weighted squared residual ``w r(x)^2`` of a few state coordinates ``cols``
(``SquaredResidual``). For a residual r with Jacobian J (w.r.t. x[cols]) at xbar,
``r^2 ~ r^2 + 2 r J dx + dx'J'J dx``, so ``Q = 2 w J'J`` and ``l = 2 w (J'r - J'J xbar)``. Q is
PSD by construction, which keeps every LQ approximation a well-posed game; the model's gradient
at xbar, ``Q xbar + l = 2 w J'r``, is the exact gradient of the term.

Terms:

* ``Tracking``   ``w (x[k] - ref)^2``           (reference speed, lateral speed; exact)
* ``Path``       ``w (p_y - f(p_x))^2``, f a piecewise-linear centre line (a lane, or the on-ramp
  followed by the target lane)
* ``Hinge``      ``w max(0, s (x[k] - b))^2``   (road edges; s = +1 upper, -1 lower bound; b may
  switch from ``b0`` to ``b1`` where another coordinate passes ``at_value``: the on-ramp's edge
  that ends at the merge point)
* ``Proximity``  ``w max(0, 1 - d)^2``, ``d = sqrt((dx/Lx)^2 + (dy/Ly)^2)``: a non-convex
  collision cost inside an ellipse elongated along the road (ilqgames' ProximityCost with an
  elliptic distance); its gradient does not vanish as two agents overlap
* ``Penalty``    ``(mu/2) max(0, g + lambda/mu)^2`` of a constraint ``g <= 0``
  (``models.constraints``): the augmented-Lagrangian term of the constrained game
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class CostTerm(Protocol):
    """One state cost term over the joint state (indices into x [n])."""

    n: int

    def value(self, X: np.ndarray) -> np.ndarray:
        """Cost per step along X [T+1, n]: [T+1]."""

    def gauss_newton(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Quadratic model about X: Q [T+1, n, n] (PSD), l [T+1, n]."""

    def add_gauss_newton(self, X: np.ndarray, Q: np.ndarray, l: np.ndarray) -> None:
        """Add the model about X into Q [T+1, n, n] and l [T+1, n] in place."""


_cost_kernels = None  # the module models._cost_kernels once loaded (``_kernels``)


def _kernels():
    """``models._cost_kernels``, imported on first use (importing the models does not load numba),
    then kept: the solver loop calls a kernel per term and iteration."""
    global _cost_kernels
    if _cost_kernels is None:
        from . import _cost_kernels
    return _cost_kernels


def _check_cols(name: str, n: int, cols: tuple[int, ...]) -> None:
    if any(c < 0 or c >= n for c in cols) or len(set(cols)) != len(cols):
        raise ValueError(f"{name}: state index out of range or repeated ({cols}, n={n})")


class SquaredResidual:
    """Base of ``w sum_k r_k(x)^2`` terms; subclasses set ``n``, ``cols``, ``weight`` and define
    ``residual(X) -> (r, J)``: one residual (r [T+1], J = dr/dx[cols] [T+1, c], cols a tuple of c
    indices) or K of them (r [T+1, K], J [T+1, K, c], cols [K, c])."""

    n: int
    cols: tuple
    weight: float

    def residual(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def dense(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r [T+1, K], dr/dx [T+1, K, n]): the residuals with their Jacobians in all n columns."""
        r, J = self.residual(X)
        cols = np.asarray(self.cols)
        if r.ndim == 1:
            r, J, cols = r[:, None], J[:, None, :], cols[None, :]
        K = r.shape[1]
        Jd = np.zeros((X.shape[0], K, self.n))
        Jd[:, np.arange(K)[:, None], cols] = J
        return r, Jd

    def value(self, X: np.ndarray) -> np.ndarray:
        r, _ = self.residual(X)
        return self.weight * (r * r if r.ndim == 1 else np.sum(r * r, axis=1))

    def add_gauss_newton(self, X: np.ndarray, Q: np.ndarray, l: np.ndarray) -> None:
        if self.weight == 0.0:
            return
        r, Jd = self.dense(X)
        _accumulate(self.weight, r, Jd, X, Q, l)

    def gauss_newton(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T1 = X.shape[0]
        Q = np.zeros((T1, self.n, self.n))
        l = np.zeros((T1, self.n))
        self.add_gauss_newton(X, Q, l)
        return Q, l


def _accumulate(w, r: np.ndarray, Jd: np.ndarray, X: np.ndarray, Q: np.ndarray, l: np.ndarray) -> None:
    """Q += 2 w J'J, l += 2 w J'(r - J xbar) for residuals r [T+1, K], Jd [T+1, K, n]; w scalar or [K]."""
    w = np.broadcast_to(np.asarray(w, dtype=float), (r.shape[1],))
    WJt = (Jd * (2.0 * w)[None, :, None]).transpose(0, 2, 1)  # [T+1, n, K]
    Q += WJt @ Jd
    l += (WJt @ (r - (Jd @ X[:, :, None])[..., 0])[..., None])[..., 0]


def _nonneg(name: str, w: float) -> float:
    w = float(w)
    if not (w >= 0.0 and np.isfinite(w)):
        raise ValueError(f"{name}: weight must be a non-negative finite number, got {w!r}")
    return w


@dataclass(frozen=True)
class Tracking(SquaredResidual):
    """``w (x[index] - ref)^2``."""

    n: int
    index: int
    ref: float
    weight: float

    def __post_init__(self):
        _check_cols("tracking", self.n, (self.index,))
        object.__setattr__(self, "weight", _nonneg("tracking", self.weight))

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.index,)

    def residual(self, X):
        r = X[:, self.index] - self.ref
        return r, np.ones((X.shape[0], 1))


def polyline(xs: np.ndarray, ys: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """f(px) and f'(px) of the piecewise-linear y(x) through (xs, ys), constant beyond its ends."""
    f = np.interp(px, xs, ys)
    if xs.size < 2:
        return f, np.zeros_like(px)
    seg = np.clip(np.searchsorted(xs, px) - 1, 0, xs.size - 2)
    slope = (ys[seg + 1] - ys[seg]) / (xs[seg + 1] - xs[seg])
    slope = np.where((px < xs[0]) | (px > xs[-1]), 0.0, slope)
    return f, slope


def _set_polyline(term, name: str, cols: tuple[int, ...]) -> None:
    """Validate and freeze a path term's polyline (``path_x`` increasing, ``path_y`` matching)
    and its columns and weight."""
    xs = np.array(term.path_x, dtype=float).ravel()
    ys = np.array(term.path_y, dtype=float).ravel()
    if xs.size < 1 or xs.shape != ys.shape or (xs.size > 1 and np.any(np.diff(xs) <= 0)):
        raise ValueError(f"{name}: polyline x must increase and match y")
    _check_cols(name, term.n, cols)
    xs.setflags(write=False)
    ys.setflags(write=False)
    object.__setattr__(term, "path_x", xs)
    object.__setattr__(term, "path_y", ys)
    object.__setattr__(term, "weight", _nonneg(name, term.weight))


@dataclass(frozen=True)
class Path(SquaredResidual):
    """``w (p_y - f(p_x))^2`` of the agent whose p_x is x[px] (p_y at px + 1) while p_x <
    ``until_x`` (0 from there on); f the polyline through (path_x, path_y) [m], x increasing."""

    n: int
    px: int
    path_x: np.ndarray
    path_y: np.ndarray
    weight: float
    until_x: float = math.inf

    def __post_init__(self):
        _set_polyline(self, "path", (self.px, self.px + 1))

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.px, self.px + 1)

    def residual(self, X):
        """Compiled (``models._cost_kernels.path_residual``); ``residual_reference`` is the same in
        numpy."""
        return _kernels().path_residual(np.ascontiguousarray(X, dtype=np.float64), int(self.px), self.path_x,
                                        self.path_y, float(self.until_x))

    def residual_reference(self, X):
        f, slope = polyline(self.path_x, self.path_y, X[:, self.px])
        r = X[:, self.px + 1] - f
        J = np.stack([-slope, np.ones_like(slope)], axis=-1)
        if self.until_x < math.inf:
            on = X[:, self.px] < self.until_x
            r, J = np.where(on, r, 0.0), np.where(on[:, None], J, 0.0)
        return r, J


@dataclass(frozen=True)
class PathBand(SquaredResidual):
    """``w max(0, |p_y - f(p_x)| - half_width)^2`` while p_x < ``until_x`` (0 from there on): the
    agent (p_x at x[px], p_y at px + 1) kept within ``half_width`` [m] of the polyline f through
    (path_x, path_y) [m], x increasing (a lane's edges along its curved centre line, less half
    the car's width)."""

    n: int
    px: int
    path_x: np.ndarray
    path_y: np.ndarray
    half_width: float
    weight: float
    until_x: float = math.inf

    def __post_init__(self):
        if not (self.half_width >= 0 and math.isfinite(self.half_width)):
            raise ValueError("path band: half_width must be a non-negative finite number")
        _set_polyline(self, "path band", (self.px, self.px + 1))

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.px, self.px + 1)

    def residual(self, X):
        f, slope = polyline(self.path_x, self.path_y, X[:, self.px])
        e = X[:, self.px + 1] - f
        on = (np.abs(e) > self.half_width) & (X[:, self.px] < self.until_x)
        sg = np.where(on, np.sign(e), 0.0)
        return np.where(on, np.abs(e) - self.half_width, 0.0), np.stack([-sg * slope, sg], axis=-1)


@dataclass(frozen=True)
class PathHeading(SquaredResidual):
    """``w (v_y - v_x f'(p_x))^2``: the agent's velocity along the polyline f through (path_x,
    path_y) [m] at its position (p_x at x[px], then p_y, v_x, v_y), f' 0 beyond its ends. A
    tracked lateral speed (``Tracking`` of v_y) would hold one slope over the horizon and one
    speed: past a bend, or braking, it pulls the car off the path sideways. The Jacobian leaves
    out f'' (0 inside each segment)."""

    n: int
    px: int
    path_x: np.ndarray
    path_y: np.ndarray
    weight: float

    def __post_init__(self):
        _set_polyline(self, "path heading", (self.px, self.px + 3))

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.px + 2, self.px + 3)

    def residual(self, X):
        _, slope = polyline(self.path_x, self.path_y, X[:, self.px])
        r = X[:, self.px + 3] - X[:, self.px + 2] * slope
        return r, np.stack([-slope, np.ones_like(slope)], axis=-1)


@dataclass(frozen=True)
class Hinge(SquaredResidual):
    """``w max(0, sign (x[index] - b))^2`` with ``b = b0`` while ``x[at_index] < at_value``, else
    ``b1`` (sign +1: an upper bound, -1: a lower bound)."""

    n: int
    index: int
    sign: float
    b0: float
    b1: float
    at_index: int
    at_value: float
    weight: float

    def __post_init__(self):
        if self.sign not in (1.0, -1.0):
            raise ValueError("hinge: sign must be +1 or -1")
        _check_cols("hinge", self.n, (self.index,))
        _check_cols("hinge switch", self.n, (self.at_index,))
        object.__setattr__(self, "weight", _nonneg("hinge", self.weight))

    @property
    def cols(self) -> tuple[int, ...]:
        return (self.index,)

    def bound(self, X: np.ndarray) -> np.ndarray:
        """The active bound per step: [T+1]."""
        return np.where(X[:, self.at_index] < self.at_value, self.b0, self.b1)

    def residual(self, X):
        """Compiled (``models._cost_kernels.hinge_residual``); ``residual_reference`` is the same
        in numpy."""
        return _kernels().hinge_residual(np.ascontiguousarray(X, dtype=np.float64), int(self.index),
                                         float(self.sign), float(self.b0), float(self.b1), int(self.at_index),
                                         float(self.at_value))

    def residual_reference(self, X):
        z = self.sign * (X[:, self.index] - self.bound(X))
        active = z > 0
        return np.where(active, z, 0.0), np.where(active, self.sign, 0.0)[:, None]


@dataclass(frozen=True)
class Proximity(SquaredResidual):
    """``w sum_j max(0, 1 - d_j)^2``, ``d_j = sqrt((dx/Lx)^2 + (dy/Ly)^2)`` between the agent at
    x[pi] (p_x, p_y at pi, pi + 1) and each other agent at x[j], j in ``pj`` (an index or a
    tuple); Lx, Ly [m] the ellipse half-axes. ``framed`` (one bool per other, default none):
    for those pairs dy is measured across a lateral frame, ``dy = (y_i - s(x_i)) - (y_j - s(x_j))``
    with s the shift through (shift_x, shift_y) [m] (``models.road.RoadModel.ramp_shift``: the
    on-ramp laid straight)."""

    n: int
    pi: int
    pj: tuple | int
    weight: float
    Lx: float = 6.0
    Ly: float = 1.6
    shift_x: np.ndarray | None = None
    shift_y: np.ndarray | None = None
    framed: tuple = ()

    def __post_init__(self):
        pj = tuple(int(j) for j in (self.pj if isinstance(self.pj, (tuple, list)) else (self.pj,)))
        object.__setattr__(self, "pj", pj)
        pi, n = int(self.pi), self.n
        for j in pj:  # each row (p_x, p_y of i, p_x, p_y of j) in range, no index twice
            if not (min(pi, j) >= 0 and max(pi, j) + 1 < n and abs(pi - j) >= 2):
                _check_cols("proximity", n, (pi, pi + 1, j, j + 1))
        if not (self.Lx > 0 and self.Ly > 0):
            raise ValueError("proximity: half-axes must be positive")
        object.__setattr__(self, "weight", _nonneg("proximity", self.weight))
        object.__setattr__(self, "_j", np.array(pj, dtype=np.int64))
        set_lateral_frame(self, "proximity", len(pj))

    @property
    def cols(self) -> np.ndarray:
        return np.array([(self.pi, self.pi + 1, j, j + 1) for j in self.pj])

    def residual(self, X):
        """Compiled (``models._cost_kernels.proximity_residual``); ``residual_reference`` is the
        same in numpy."""
        return _kernels().proximity_residual(np.ascontiguousarray(X, dtype=np.float64), int(self.pi),
                                             self._j, float(self.Lx), float(self.Ly), self._sx, self._sy,
                                             self._framed)

    def residual_reference(self, X):
        dx = X[:, self.pi, None] - X[:, self._j]
        dy = X[:, self.pi + 1, None] - X[:, self._j + 1]
        si, dsi = shift_at(self._sx, self._sy, X[:, self.pi, None])
        sj, dsj = shift_at(self._sx, self._sy, X[:, self._j])
        fr = self._framed[None, :]
        dy = np.where(fr, dy - si + sj, dy)
        d = np.sqrt((dx / self.Lx) ** 2 + (dy / self.Ly) ** 2)
        active = d < 1.0
        ds = np.maximum(d, 1e-9)
        # dr/d(pix, piy, pjx, pjy) = -(gx - gy s'_i, gy, -gx + gy s'_j, -gy), g = (dx/Lx^2, dy/Ly^2) / d
        gx = np.where(active, dx / (self.Lx ** 2 * ds), 0.0)
        gy = np.where(active, dy / (self.Ly ** 2 * ds), 0.0)
        return np.where(active, 1.0 - d, 0.0), np.stack([-gx + np.where(fr, gy * dsi, 0.0), -gy,
                                                         gx - np.where(fr, gy * dsj, 0.0), gy], axis=-1)


_NO_SHIFT = np.zeros(0)
_NO_SHIFT.setflags(write=False)


def shift_at(sx: np.ndarray, sy: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s(x), s'(x)) of the piecewise-linear lateral shift through (sx, sy) [P], constant beyond
    its ends; 0 without one (P = 0). The compiled ``_cost_kernels.lateral_shift`` is the same."""
    if sx.size == 0:
        return np.zeros_like(x), np.zeros_like(x)
    s, slope = polyline(sx, sy, x)
    return s, np.where((x > sx[0]) & (x < sx[-1]), slope, 0.0)


def set_lateral_frame(term, name: str, K: int) -> None:
    """Validate and store a pair term's lateral frame (``shift_x``, ``shift_y``, ``framed``)."""
    framed = tuple(bool(f) for f in term.framed) if term.framed else (False,) * K
    if len(framed) != K:
        raise ValueError(f"{name}: framed needs one entry per other agent")
    if term.shift_x is None:
        if any(framed):
            raise ValueError(f"{name}: framed pairs need shift_x and shift_y")
        sx = sy = _NO_SHIFT
    else:
        sx = np.array(term.shift_x, dtype=float).ravel()
        sy = np.array(term.shift_y, dtype=float).ravel()
        if sx.size < 2 or sx.shape != sy.shape or np.any(np.diff(sx) <= 0) or not np.all(np.isfinite(sy)):
            raise ValueError(f"{name}: the shift's x must increase, match its y and have two points")
        sx.setflags(write=False)
        sy.setflags(write=False)
    object.__setattr__(term, "framed", framed)
    object.__setattr__(term, "_framed", np.array(framed, dtype=np.bool_))
    object.__setattr__(term, "_sx", sx)
    object.__setattr__(term, "_sy", sy)


@dataclass(frozen=True)
class Penalty(SquaredResidual):
    """Augmented-Lagrangian term of constraints ``g(x) <= 0`` (Nocedal & Wright 2006, eq.
    17.65; ilqgames' constrained solver): ``(mu/2) sum_k max(0, g_k + lambda_k/mu)^2`` per step,
    lam [T+1, K] the multipliers, mu > 0 the penalty. ``constraint`` is any object with ``n``,
    ``cols`` [K, c], ``keys`` (K) and ``evaluate(X) -> (g [T+1, K], dg/dx[cols] [T+1, K, c])``
    (``models.constraints``)."""

    constraint: object
    lam: np.ndarray
    mu: float

    def __post_init__(self):
        K = len(self.constraint.keys)
        lam = np.array(self.lam, dtype=float).reshape(-1, K)
        # min >= 0 fails for a NaN too (numpy's min propagates it), max < inf for +inf
        if lam.size and not (lam.min() >= 0 and lam.max() < math.inf) or not self.mu > 0:
            raise ValueError("penalty: multipliers must be >= 0 and finite, mu > 0")
        lam.setflags(write=False)
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "_lam_c", np.array(lam))  # writable C copy: one compiled signature

    @property
    def n(self) -> int:
        return self.constraint.n

    @property
    def cols(self):
        return self.constraint.cols

    @property
    def weight(self) -> float:
        return 0.5 * self.mu

    def residual(self, X):
        """Compiled (``models._cost_kernels.penalty_residual``); ``residual_reference`` is the same
        in numpy."""
        g, J = self.constraint.evaluate(X)
        if self.lam.shape != g.shape:  # numpy's broadcasting (or its error)
            return self.residual_reference(X)
        return _kernels().penalty_residual(np.ascontiguousarray(g, dtype=np.float64),
                                           np.ascontiguousarray(J, dtype=np.float64), self._lam_c, float(self.mu))

    def residual_reference(self, X):
        g, J = self.constraint.evaluate(X)
        z = g + self.lam / self.mu
        active = z > 0
        return np.where(active, z, 0.0), np.where(active[..., None], J, 0.0)


def _layout(term: SquaredResidual) -> tuple[list, int, int]:
    """(cols raveled [K c] as ints, K, c) of a squared residual's ``cols`` (a tuple of c indices
    for one residual, [K, c] for K), kept on the term (its cols never change: the terms are
    frozen); a penalty's on its constraint (the same cols), which the constrained loop wraps in a
    new penalty every outer iteration."""
    store = getattr(term.constraint if isinstance(term, Penalty) else term, "__dict__", {})
    lay = store.get("_layout")
    if lay is None:
        cols = term.cols
        if isinstance(cols, tuple) and cols and all(isinstance(c, int) for c in cols):
            lay = (list(cols), 1, len(cols))
        else:
            cols = np.atleast_2d(np.asarray(cols))
            lay = (cols.ravel().astype(np.int64).tolist(), cols.shape[0], cols.shape[1])
        store["_layout"] = lay
    return lay


@dataclass(frozen=True)
class PlayerCost:
    """A player's state cost over the joint state x [n]: a tuple of terms, summed."""

    n: int
    terms: tuple = ()

    def __post_init__(self):
        terms = tuple(self.terms)
        for t in terms:  # duck-typed (isinstance on a runtime Protocol is slow in the solver loop)
            if not (callable(getattr(t, "value", None)) and callable(getattr(t, "add_gauss_newton", None))
                    and getattr(t, "n", None) == self.n):
                raise ValueError(f"player cost: {type(t).__name__} is not a cost term over n={self.n}")
        object.__setattr__(self, "terms", terms)
        # the stacked squared residuals' Jacobian entries, residual by residual: residual k's
        # entries e in ptr[k]..ptr[k+1] at state coordinate col[e], its square-root weight sw[k]
        # (``_cost_kernels``)
        col, ptr, sw = [], [0], []
        for t in terms:
            if isinstance(t, SquaredResidual):
                flat, K, c = _layout(t)
                col += flat
                ptr += range(ptr[-1] + c, ptr[-1] + c * K + 1, c)
                sw += [math.sqrt(t.weight)] * K
        object.__setattr__(self, "_col", np.array(col, dtype=np.int64))
        object.__setattr__(self, "_ptr", np.array(ptr, dtype=np.int64))
        object.__setattr__(self, "_sw", np.array(sw, dtype=np.float64))
        object.__setattr__(self, "_rows", len(sw))
        object.__setattr__(self, "_all_residuals", all(isinstance(t, SquaredResidual) for t in terms))

    def without(self, *kinds: type) -> "PlayerCost":
        """The same cost without the terms of the given classes."""
        return PlayerCost(self.n, tuple(t for t in self.terms if not isinstance(t, kinds)))

    def plus(self, *terms) -> "PlayerCost":
        """The same cost with more terms (only the new ones are checked and laid out again: the
        constrained loop adds its penalties to every player's cost once per outer iteration)."""
        more = PlayerCost(self.n, terms)
        out = object.__new__(PlayerCost)
        for name, value in (("n", self.n), ("terms", self.terms + more.terms),
                            ("_col", np.concatenate([self._col, more._col])),
                            ("_ptr", np.concatenate([self._ptr, self._ptr[-1] + more._ptr[1:]])),
                            ("_sw", np.concatenate([self._sw, more._sw])),
                            ("_rows", self._rows + more._rows),
                            ("_all_residuals", self._all_residuals and more._all_residuals)):
            object.__setattr__(out, name, value)
        return out


def quadratize(cost: PlayerCost, X: np.ndarray, out: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Newton model ``1/2 x'Q_t x + l_t'x`` of the state cost about X [T+1, n]: the sum of
    its terms' models. Returns Q [T+1, n, n] (PSD, symmetric), l [T+1, n]; ``out``: (Q, l)
    C-contiguous float64 arrays of those shapes to write them into (overwritten)."""
    T1, n = X.shape
    if out is None:
        Q = np.zeros((T1, n, n))
        l = np.zeros((T1, n))
    else:
        Q, l = out
        Q[...] = 0.0
        l[...] = 0.0
    X = np.ascontiguousarray(X, dtype=np.float64)
    rs, Js = [], []  # every squared residual at once: one pass for all of them
    for term in cost.terms:
        if isinstance(term, SquaredResidual):
            r, J = term.residual(X)
            rs.append(r.reshape(T1, -1))
            Js.append(J.reshape(T1, -1))
        else:
            term.add_gauss_newton(X, Q, l)
    if rs:
        _kernels().gauss_newton_accumulate(np.concatenate(rs, axis=1), np.concatenate(Js, axis=1), cost._ptr,
                                           cost._col, cost._sw, X, Q, l)
    if not cost._all_residuals:  # the squared residuals' model is exactly symmetric already
        Q[...] = 0.5 * (Q + Q.transpose(0, 2, 1))
    return Q, l


def state_cost(cost: PlayerCost, X: np.ndarray) -> np.ndarray:
    """The exact (non-quadratized) state cost per step: [T+1], the sum of its terms' values."""
    c = np.zeros(X.shape[0])
    for term in cost.terms:
        c += term.value(X)
    return c
