"""Central-difference checks shared by the cost and constraint term tests (ilqgames'
``test_quadraticization`` idea): every term's gradient, and for Gauss–Newton terms Q = 2 w J'J
with J the residual's Jacobian by central differences. Tolerance max(atol, rtol * |ref|)."""

from __future__ import annotations

import numpy as np

H = 1e-6  # central-difference step
ATOL, RTOL = 1e-6, 1e-6


def assert_close(a, ref, atol=ATOL, rtol=RTOL, what=""):
    a, ref = np.asarray(a, float), np.asarray(ref, float)
    tol = np.maximum(atol, rtol * np.abs(ref))
    bad = np.abs(a - ref) > tol
    assert not np.any(bad), f"{what}: max error {np.max(np.abs(a - ref)):.3g} (worst at {np.argwhere(bad)[:3].tolist()})"


def central_diff(f, X, h=H):
    """d f(X)[t, ...] / d X[t, k] per step t: f maps X [T+1, n] -> [T+1, ...]; returns
    [T+1, ..., n] (each step's output depends only on that step's state)."""
    T1, n = X.shape
    out = None
    for k in range(n):
        Xp, Xm = X.copy(), X.copy()
        Xp[:, k] += h
        Xm[:, k] -= h
        d = (np.asarray(f(Xp)) - np.asarray(f(Xm))) / (2 * h)
        if out is None:
            out = np.zeros(d.shape + (n,))
        out[..., k] = d
    return out


def check_gradient(term, X, atol=ATOL, rtol=RTOL):
    """The model's gradient at X, Q X + l, equals the term's gradient by central differences."""
    Q, l = term.gauss_newton(X)
    grad_model = np.einsum("tij,tj->ti", Q, X) + l
    grad_fd = central_diff(term.value, X)
    assert_close(grad_model, grad_fd, atol, rtol, f"{type(term).__name__} gradient")
    assert np.all(np.linalg.eigvalsh(0.5 * (Q + Q.transpose(0, 2, 1))) > -1e-9), "Q not PSD"


def check_gauss_newton(term, X, atol=ATOL, rtol=RTOL):
    """Q = 2 w sum_k J_k'J_k with J_k = dr_k/dx by central differences of the residuals (all n
    columns), and the analytic Jacobian on its columns."""
    Q, _ = term.gauss_newton(X)
    cols = np.atleast_2d(np.asarray(term.cols))

    def r_of(Z):
        return term.residual(Z)[0].reshape(Z.shape[0], -1)

    J = central_diff(r_of, X)  # [T+1, K, n]
    Q_ref = 2.0 * term.weight * np.einsum("tki,tkj->tij", J, J)
    assert_close(Q, Q_ref, atol, rtol, f"{type(term).__name__} Q = 2 w J'J")
    _, Ja = term.residual(X)
    Ja = Ja.reshape(X.shape[0], cols.shape[0], cols.shape[1])
    J_on_cols = np.stack([J[:, k, cols[k]] for k in range(cols.shape[0])], axis=1)
    assert_close(Ja, J_on_cols, atol, rtol, f"{type(term).__name__} residual Jacobian")
