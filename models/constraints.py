"""Constraints ``g(x_t) <= 0`` of the game's players, each knowing its value and Jacobian.

A constraint object holds K scalar constraints (vectorised: one call for all of a player's
pairs); constraint k acts on the state coordinates ``cols[k]`` of the joint state x [n] and the
object gives, along a path X [T+1, n], ``evaluate(X) -> (g [T+1, K], dg/dx[cols] [T+1, K, c])``.
Steps where a constraint does not apply (step 0, which no control can change; the other order of
a pair) hold ``INACTIVE``, a satisfied value with zero Jacobian. ``keys[k]`` names constraint k
across replans (agent ids, not indices), so its multipliers can be warm-started. The augmented-Lagrangian term that enforces it in the game is
``models.costs.Penalty``; the outer loop is ``solvers.constrained``.

* ``Spacing``: the follower keeps a speed-dependent gap to the leader when their lateral extents
  overlap or are about to (``models.spacing``):

      h = s0 + T_h v_f + smax((v_f^2 - v_l^2) / (2 b)) - gap,   gap = (x_l - x_f) - (L_f + L_l)/2
      g = gamma(c) (h - sigma_t),   c = |y_f - y_l| - (W_f + W_l)/2  (lateral clearance)

  ``smax(z) = (z + sqrt(z^2 + eps^2)) / 2`` is a smooth max(0, z), above it by at most eps/2
  (conservative); ``gamma`` is the C1 smoothstep of the lateral offset that is 0 from a
  clearance of ``lateral_gate`` on and 1 when the centres are aligned:
  ``s = clip((gate - c) / (gate + (W_f + W_l)/2), 0, 1)``, ``gamma = 3 s^2 - 2 s^3``. Since
  ``gamma h <= 0`` holds exactly when ``h <= 0`` wherever gamma > 0, the gate's size does not
  weaken the constraint for any lateral overlap; it only lets the penalty's gradient point
  sideways too (out of the lane is a way to restore the gap) all the way to full overlap. It
  applies at the steps where the follower is behind the leader (centre x); the pair's other
  order is its own constraint. ``sigma_t`` [m] (``slack``, fixed data, default 0) lets a deficit
  that exists at the start (a cut-in) be closed over time instead of at once (``planner.game_builder``).
* ``Bound``: ``sign (x[index] - bound) <= 0`` (speed in [0, v_max]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .costs import _kernels, set_lateral_frame, shift_at

INACTIVE = -1e3  # value of g [m or m/s] at steps where a constraint does not apply
_NO_SLACK = np.zeros((1, 1))
_NO_SLACK.setflags(write=False)  # typed as a slack is (read-only): one compiled specialization


def _tuple(x, K: int, name: str) -> tuple:
    t = tuple(x) if isinstance(x, (tuple, list, np.ndarray)) else (x,) * K
    if len(t) != K:
        raise ValueError(f"spacing: {name} needs one entry per leader")
    return t


@dataclass(frozen=True)
class Spacing:
    """Speed-dependent spacing of the follower (p_x at x[f], then p_y, v_x) behind each leader
    (p_x at x[l] for l in the tuple ``leaders``), one constraint per leader, named by the tuple
    ``keys`` (one hashable tuple each).
    Lengths L, widths W [m] (per leader for the leaders); s0 [m], time_headway T_h [s], decel b
    [m/s2] > 0; lateral_gate [m] > 0; eps [m] the smoothing of the braking-distance max;
    slack [T+1, K] sigma_t >= 0 (None: 0).

    ``lateral_push`` False: the Jacobian leaves out the gate's lateral derivative (``d gamma /
    d y`` times h), the gate is frozen at the nominal path: the follower keeps the spacing by its
    speed, and a deficit never pushes it sideways (off the road, out of its lane); the value
    still gates by the lateral clearance of the path, so a lane change ends or starts the pair's
    constraint. Which lane a car drives in is the lane choice's and the path cost's to decide.
    True: the exact Jacobian."""

    n: int
    f: int
    leaders: tuple
    keys: tuple
    len_f: float = 5.0
    len_l: tuple | float = 5.0
    wid_f: float = 1.8
    wid_l: tuple | float = 1.8
    s0: float = 2.0
    time_headway: float = 1.5
    decel: float = 3.5
    lateral_gate: float = 1.0
    eps: float = 0.5
    slack: np.ndarray | None = None
    lateral_push: bool = True
    shift_x: np.ndarray | None = None  # the lateral frame of ``framed`` pairs (``models.costs.Proximity``)
    shift_y: np.ndarray | None = None
    framed: tuple = ()

    def __post_init__(self):
        leaders = tuple(int(j) for j in self.leaders)
        K = len(leaders)
        object.__setattr__(self, "leaders", leaders)
        object.__setattr__(self, "keys", tuple(tuple(k) for k in self.keys))
        if len(self.keys) != K:
            raise ValueError("spacing: one key per leader")
        object.__setattr__(self, "len_l", np.array(_tuple(self.len_l, K, "len_l"), dtype=float))
        object.__setattr__(self, "wid_l", np.array(_tuple(self.wid_l, K, "wid_l"), dtype=float))
        if self.slack is not None:
            sl = np.array(self.slack, dtype=float)
            sl = sl.reshape(sl.shape[0], K)
            if np.any(sl < 0) or not np.all(np.isfinite(sl)):
                raise ValueError("spacing: slack must be finite and >= 0")
            sl.setflags(write=False)
            object.__setattr__(self, "slack", sl)
        if K == 0 or self.f in leaders or min((self.f,) + leaders) < 0 or max((self.f,) + leaders) + 2 >= self.n:
            raise ValueError(f"spacing: bad agent indices ({self.f}, {leaders}) for n={self.n}")
        if not (self.decel > 0 and self.lateral_gate > 0 and self.eps > 0 and self.time_headway >= 0
                and self.s0 >= 0):
            raise ValueError("spacing: decel, lateral_gate, eps must be > 0; s0, time_headway >= 0")
        object.__setattr__(self, "_l", np.array(leaders))
        set_lateral_frame(self, "spacing", K)
        cols = np.array([(self.f, self.f + 1, self.f + 2, j, j + 1, j + 2) for j in leaders])
        cols.setflags(write=False)
        object.__setattr__(self, "_cols", cols)

    @property
    def cols(self) -> np.ndarray:
        """[K, 6]: (x_f, y_f, v_f, x_l, y_l, v_l) per leader."""
        return self._cols

    def required(self, vf: np.ndarray, vl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed required gap [m] and its derivatives w.r.t. v_f and v_l (broadcasting)."""
        z = (vf * vf - vl * vl) / (2.0 * self.decel)
        root = np.sqrt(z * z + self.eps * self.eps)
        smax = 0.5 * (z + root)
        dz = 0.5 * (1.0 + z / root)
        return (self.s0 + self.time_headway * vf + smax, self.time_headway + dz * vf / self.decel,
                -dz * vl / self.decel)

    def gate(self, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lateral gate gamma in [0, 1] and d gamma / d dy, dy = y_f - y_l ([T+1, K])."""
        half = 0.5 * (self.wid_f + self.wid_l)
        c = np.abs(dy) - half
        span = self.lateral_gate + half
        s = np.clip((self.lateral_gate - c) / span, 0.0, 1.0)
        inner = (s > 0.0) & (s < 1.0)
        dgam_ds = 6.0 * s * (1.0 - s)
        return s * s * (3.0 - 2.0 * s), np.where(inner, -dgam_ds * np.sign(dy) / span, 0.0)

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(g [T+1, K], dg/dx[cols] [T+1, K, 6]) along X [T+1, n], compiled
        (``models._cost_kernels.spacing_evaluate``; ``evaluate_reference`` is the same in numpy)."""
        has_slack = self.slack is not None
        slack = self.slack if has_slack and self.slack.shape[0] == X.shape[0] else None
        if has_slack and slack is None:  # a slack of another horizon: numpy's broadcasting error
            return self.evaluate_reference(X)
        return _kernels().spacing_evaluate(
            np.ascontiguousarray(X, dtype=np.float64), int(self.f), self._l, float(self.len_f), self.len_l,
            float(self.wid_f), self.wid_l, float(self.s0), float(self.time_headway), float(self.decel),
            float(self.lateral_gate), float(self.eps), slack if has_slack else _NO_SLACK, has_slack,
            bool(self.lateral_push), INACTIVE, self._sx, self._sy, self._framed)

    def evaluate_reference(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``evaluate`` in numpy (the reference of the compiled kernel)."""
        L = self._l
        xf, yf, vf = X[:, self.f, None], X[:, self.f + 1, None], X[:, self.f + 2, None]
        xl, yl, vl = X[:, L], X[:, L + 1], X[:, L + 2]
        gap = (xl - xf) - 0.5 * (self.len_f + self.len_l)  # models.spacing.bumper_gap
        req, dreq_vf, dreq_vl = self.required(vf, vl)
        h = req - gap
        if self.slack is not None:
            h = h - self.slack
        sf, dsf = shift_at(self._sx, self._sy, xf)
        sl, dsl = shift_at(self._sx, self._sy, xl)
        fr = self._framed[None, :]
        gam, dgam = self.gate(np.where(fr, (yf - sf) - (yl - sl), yf - yl))
        g = gam * h
        lat = dgam * h if self.lateral_push else np.zeros_like(h)
        J = np.stack([gam - np.where(fr, lat * dsf, 0.0), lat, gam * dreq_vf, -gam + np.where(fr, lat * dsl, 0.0), -lat,
                      gam * dreq_vl], axis=-1)
        on = xf <= xl
        on[0] = False
        return np.where(on, g, INACTIVE), np.where(on[..., None], J, 0.0)


@dataclass(frozen=True)
class Bound:
    """``sign_k (x[index_k] - bound_k) <= 0`` (sign +1: an upper bound, -1: a lower bound), steps
    1..T, one constraint per entry of the tuples index, sign, bound, keys."""

    n: int
    index: tuple
    sign: tuple
    bound: tuple
    keys: tuple

    def __post_init__(self):
        for name in ("index", "sign", "bound"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "keys", tuple(tuple(k) for k in self.keys))
        K = len(self.index)
        if not (len(self.sign) == len(self.bound) == len(self.keys) == K) or K == 0:
            raise ValueError("bound: one sign, bound and key per index")
        if any(s not in (1.0, -1.0) for s in self.sign) or any(not 0 <= i < self.n for i in self.index):
            raise ValueError("bound: sign must be +1 or -1 and the index inside the state")
        object.__setattr__(self, "_i", np.array(self.index, dtype=np.int64))
        object.__setattr__(self, "_s", np.array(self.sign, dtype=float))
        object.__setattr__(self, "_b", np.array(self.bound, dtype=float))
        object.__setattr__(self, "_cols", np.array(self.index)[:, None])

    @property
    def cols(self) -> np.ndarray:
        return self._cols

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(g [T+1, K], dg/dx[cols] [T+1, K, 1], read-only and shared) along X [T+1, n]; g
        compiled (``models._cost_kernels.bound_evaluate``; ``evaluate_reference`` is the same in
        numpy)."""
        g = _kernels().bound_evaluate(np.ascontiguousarray(X, dtype=np.float64), self._i, self._s, self._b,
                                      INACTIVE)
        return g, self._jacobian(X.shape[0])

    def evaluate_reference(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self._s * (X[:, self._i] - self._b)
        g[0] = INACTIVE
        return g, self._jacobian(X.shape[0])

    def _jacobian(self, T1: int) -> np.ndarray:
        """dg/dx[cols] [T1, K, 1]: sign_k at steps 1..T, 0 at step 0 (built once per T1)."""
        cache = self.__dict__.setdefault("_J", {})
        J = cache.get(T1)
        if J is None:
            J = np.broadcast_to(self._s[None, :, None], (T1, self._i.size, 1)).copy()
            J[0] = 0.0
            J.setflags(write=False)
            cache[T1] = J
        return J
