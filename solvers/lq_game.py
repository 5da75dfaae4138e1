"""The N-player LEQ game: frozen problem data, strategies and solutions.

Conventions follow ``docs/contracts/lq_game.md``; time is the first axis everywhere.

* ``x_{t+1} = A_t x_t + sum_j B^j_t u^j_t + w_t``, ``w_t ~ N(0, W_t)``
* ``Psi^i = sum_{t<T} [1/2 x_t' Q^i_t x_t + l^i_t' x_t + 1/2 sum_j u^j_t' R^{ij}_t u^j_t]
  + 1/2 x_T' Q^i_T x_T + l^i_T' x_T``
* ``J^i = (1/theta_i) log E exp(theta_i Psi^i)`` (``E Psi^i`` when ``theta_i = 0``)
* strategies ``u^i_t = -P^i_t x_t - alpha^i_t``

Player controls are stacked: ``u_t = [u^1_t; ...; u^N_t]`` of size ``M = sum_i m_i``;
player i owns rows ``slice(offsets[i], offsets[i+1])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class GameInputError(ValueError):
    """Malformed game data; the message names the key (and player)."""


class BreakdownError(ArithmeticError):
    """Neurotic breakdown: ``I - theta_i G' Z^i_{t+1} G`` is not positive definite.

    Player ``player`` has no finite risk cost from step ``step`` on (Wang et al. 2020, Sec. IV).
    """

    def __init__(self, player: int, step: int, detail: str = ""):
        self.player = int(player)
        self.step = int(step)
        msg = f"breakdown: player {player} at step {step}: I - theta G'ZG is not positive definite"
        super().__init__(msg + (f" ({detail})" if detail else ""))


class NonUniqueEquilibriumError(ArithmeticError):
    """The coupled gain system of the feedback Nash recursion is singular at ``step``."""

    def __init__(self, step: int):
        self.step = int(step)
        super().__init__(f"non-unique equilibrium: the coupled gain system is singular at step {step}")


def psd_factor(W: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Factors G with W_t = G_t G_t' for a stack of PSD matrices.

    W: [..., n, n] -> G: [..., n, r], r the largest numerical rank over the stack (columns of
    lower-rank members are zero, which the recursion treats exactly). Eigenvalues below
    ``rtol * max|eig|`` are dropped as zero, so singular W is handled without inverting it.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim == 3 and W.shape[0] > 1 and not np.any(W - W[:1]):
        # constant over time: factor once
        G1 = psd_factor(W[0], rtol)
        return np.ascontiguousarray(np.broadcast_to(G1, (W.shape[0],) + G1.shape))
    if not np.any(W):
        return np.zeros(W.shape[:-1] + (0,))
    lam, V = np.linalg.eigh(W)
    scale = max(float(np.max(np.abs(lam), initial=0.0)), 1e-300)
    lam = np.where(lam > rtol * scale, lam, 0.0)
    r = int(np.max(np.count_nonzero(lam, axis=-1), initial=0))
    order = np.argsort(-lam, axis=-1)[..., :r]
    lam_r = np.take_along_axis(lam, order, axis=-1)
    V_r = np.take_along_axis(V, order[..., None, :], axis=-1)
    return np.ascontiguousarray(V_r * np.sqrt(lam_r)[..., None, :])


def _ro(a: np.ndarray) -> np.ndarray:
    """A read-only float64 C-contiguous array; never freezes the caller's own writable array."""
    b = np.ascontiguousarray(a, dtype=np.float64)
    if b is a and b.flags.writeable:
        b = b.copy()
    b.setflags(write=False)
    return b


def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> None:
    if a.shape != shape:
        raise GameInputError(f"{name}: expected shape {shape}, got {a.shape}")
    # a finite sum has finite terms only (NaN and inf propagate); an overflowing sum asks each entry
    if not np.isfinite(np.sum(a)) and not np.all(np.isfinite(a)):
        raise GameInputError(f"{name}: contains a non-finite number")


_ARRAYS = ("A", "B", "W", "Q", "l", "R", "theta", "x0", "x0_cov")


@dataclass(frozen=True)
class LQGame:
    """Risk-sensitive LQ game data, all float64, read-only.

    Shapes (T control steps, n states, N players, m = per-player control sizes, M = sum(m)):

    A: [T, n, n]; B: [T, n, M] (player i's columns ``offsets[i]:offsets[i+1]``);
    W: [T, n, n] noise covariance (symmetric PSD, may be singular);
    Q: [N, T+1, n, n] (index T is the terminal Q_T); l: [N, T+1, n];
    R: [N, T, M, M] block diagonal, block (j, j) of player i is R^{ij};
    theta: [N]; x0: [n]; x0_cov: [n, n].
    """

    A: np.ndarray
    B: np.ndarray
    W: np.ndarray
    Q: np.ndarray
    l: np.ndarray
    R: np.ndarray
    theta: np.ndarray
    x0: np.ndarray
    x0_cov: np.ndarray
    m: tuple[int, ...]
    names: tuple[str, ...] = ()
    dt: float = 0.1
    #: validate symmetry, definiteness and block structure (shapes and finiteness are always
    #: checked); the iterative LEQ loop, whose approximations are PSD by construction, skips it
    check: bool = field(default=True, repr=False, compare=False)
    #: (noise_factor, x0_factor) already known for these W and x0_cov (``with_`` and the iterative
    #: LEQ loop, whose approximations share one W), trusted as given; None: factored here
    factors: tuple | None = field(default=None, repr=False, compare=False)
    #: names of the arrays taken unchanged from an already validated game (``with_``): they are
    #: read-only float64 and finite already, so only their shapes are checked again (the
    #: iterative LEQ loop builds one approximation per iteration with the same A, B, W, R)
    trusted: frozenset = field(default=frozenset(), repr=False, compare=False)
    #: derived: W_t = G_t G_t' with G: [T, n, r]; x0_cov = L0 L0' with L0: [n, r0]
    noise_factor: np.ndarray = field(init=False, repr=False, compare=False)
    x0_factor: np.ndarray = field(init=False, repr=False, compare=False)
    _offsets: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        m = tuple(int(k) for k in self.m)
        if not m or min(m) < 1:
            raise GameInputError("m: every player needs at least one control")
        object.__setattr__(self, "m", m)
        N, M = len(m), sum(m)
        A = np.asarray(self.A, dtype=np.float64)
        if A.ndim != 3 or A.shape[1] != A.shape[2]:
            raise GameInputError(f"A: expected shape [T, n, n], got {A.shape}")
        T, n = A.shape[0], A.shape[1]
        if T < 1:
            raise GameInputError("horizon: must be at least 1")
        arrays = {
            "A": (A, (T, n, n)),
            "B": (np.asarray(self.B, dtype=np.float64), (T, n, M)),
            "W": (np.asarray(self.W, dtype=np.float64), (T, n, n)),
            "Q": (np.asarray(self.Q, dtype=np.float64), (N, T + 1, n, n)),
            "l": (np.asarray(self.l, dtype=np.float64), (N, T + 1, n)),
            "R": (np.asarray(self.R, dtype=np.float64), (N, T, M, M)),
            "theta": (np.asarray(self.theta, dtype=np.float64), (N,)),
            "x0": (np.asarray(self.x0, dtype=np.float64), (n,)),
            "x0_cov": (np.asarray(self.x0_cov, dtype=np.float64), (n, n)),
        }
        for key, (a, shape) in arrays.items():
            if key in self.trusted and not a.flags.writeable:
                if a.shape != shape:
                    raise GameInputError(f"{key}: expected shape {shape}, got {a.shape}")
            else:
                _check(key, a, shape)
            object.__setattr__(self, key, _ro(a))
        object.__setattr__(self, "trusted", frozenset())  # not kept: a copy checks what it changes
        names = tuple(self.names) or tuple(f"player{i}" for i in range(N))
        if len(names) != N:
            raise GameInputError(f"names: expected {N} names, got {len(names)}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "_offsets", tuple(int(k) for k in np.concatenate([[0], np.cumsum(m)])))
        if self.check:
            self._validate(names)
        G, L0 = self.factors if self.factors is not None else (psd_factor(self.W), psd_factor(self.x0_cov))
        object.__setattr__(self, "noise_factor", _ro(G))
        object.__setattr__(self, "x0_factor", _ro(L0))
        object.__setattr__(self, "factors", None)  # not kept twice

    def _validate(self, names: tuple[str, ...]) -> None:
        N = len(self.m)
        sym_tol = 1e-9
        if not np.allclose(self.W, self.W.transpose(0, 2, 1), atol=sym_tol, rtol=0):
            raise GameInputError("W: not symmetric")
        if np.min(np.linalg.eigvalsh(self.W)) < -1e-9 * max(1.0, np.abs(self.W).max()):
            raise GameInputError("W: not positive semidefinite")
        if not np.allclose(self.x0_cov, self.x0_cov.T, atol=sym_tol, rtol=0):
            raise GameInputError("x0_cov: not symmetric")
        if np.min(np.linalg.eigvalsh(self.x0_cov)) < -1e-9 * max(1.0, np.abs(self.x0_cov).max()):
            raise GameInputError("x0_cov: not positive semidefinite")
        for i in range(N):
            if not np.allclose(self.Q[i], self.Q[i].transpose(0, 2, 1), atol=sym_tol, rtol=0):
                raise GameInputError(f"Q: not symmetric (player {names[i]})")
            Rii = self.R[i][:, self.sl(i), self.sl(i)]
            if not np.allclose(Rii, Rii.transpose(0, 2, 1), atol=sym_tol, rtol=0):
                raise GameInputError(f"R: R^ii not symmetric (player {names[i]})")
            if np.min(np.linalg.eigvalsh(Rii)) <= 0:
                raise GameInputError(f"R: R^ii is not positive definite (player {names[i]})")
            off = self.R[i].copy()
            for j in range(N):
                off[:, self.sl(j), self.sl(j)] = 0.0
            if np.any(off != 0):
                raise GameInputError(f"R: cross-player blocks must be zero (player {names[i]})")

    # -- sizes -------------------------------------------------------------------------------
    @property
    def T(self) -> int:
        """Horizon: number of control steps."""
        return self.A.shape[0]

    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def N(self) -> int:
        return len(self.m)

    @property
    def M(self) -> int:
        return sum(self.m)

    @property
    def offsets(self) -> tuple[int, ...]:
        return self._offsets

    def sl(self, i: int) -> slice:
        """Rows of player i in the stacked control."""
        o = self.offsets
        return slice(o[i], o[i + 1])

    def with_theta(self, theta) -> "LQGame":
        """The same game with other risk parameters."""
        return self.with_(theta=np.asarray(theta, float))

    def with_(self, **changes) -> "LQGame":
        """A copy with some fields replaced (validated again; the arrays kept are this game's,
        already checked: only their shapes are checked again, ``trusted``)."""
        fields = dict(A=self.A, B=self.B, W=self.W, Q=self.Q, l=self.l, R=self.R,
                      theta=self.theta, x0=self.x0, x0_cov=self.x0_cov, m=self.m,
                      names=self.names, dt=self.dt, check=self.check)
        if "W" not in changes and "x0_cov" not in changes:
            fields["factors"] = (self.noise_factor, self.x0_factor)
        fields["trusted"] = frozenset(k for k in _ARRAYS if k not in changes)
        fields.update(changes)
        return LQGame(**fields)


@dataclass(frozen=True)
class Strategy:
    """Affine feedback strategies ``u_t = -P_t x_t - alpha_t`` (stacked over players).

    P: [T, M, n]; alpha: [T, M].
    """

    P: np.ndarray
    alpha: np.ndarray

    def __post_init__(self):
        P = np.asarray(self.P, dtype=np.float64)
        a = np.asarray(self.alpha, dtype=np.float64)
        if P.ndim != 3 or a.shape != P.shape[:2]:
            raise GameInputError(f"strategy: P {P.shape} and alpha {a.shape} do not match")
        object.__setattr__(self, "P", _ro(P))
        object.__setattr__(self, "alpha", _ro(a))

    def player(self, game: LQGame, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Player i's gains: P^i [T, m_i, n], alpha^i [T, m_i]."""
        s = game.sl(i)
        return self.P[:, s, :], self.alpha[:, s]

    def replace_player(self, game: LQGame, i: int, P_i, alpha_i) -> "Strategy":
        """A copy with player i's gains replaced."""
        P, a = self.P.copy(), self.alpha.copy()
        s = game.sl(i)
        P[:, s, :] = P_i
        a[:, s] = alpha_i
        return Strategy(P, a)


@dataclass(frozen=True)
class LQSolution:
    """A solved game: strategies, mean path (w = 0, x_0 = x0), exact risk costs.

    x_mean: [T+1, n]; u_mean: [T, M]; risk_cost: [N].
    """

    strategy: Strategy
    x_mean: np.ndarray
    u_mean: np.ndarray
    risk_cost: np.ndarray
    method: str
    converged: bool = True
    iterations: int = 1
    solve_time_s: float = 0.0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        for key in ("x_mean", "u_mean", "risk_cost"):
            object.__setattr__(self, key, _ro(np.asarray(getattr(self, key), dtype=np.float64)))
