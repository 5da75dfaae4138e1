"""The compiled cost kernels (``models/_cost_kernels.py``) against their numpy references: the
spacing constraint's value and Jacobian (``Spacing.evaluate_reference``) and a player's
Gauss-Newton model summed residual by residual (``quadratize``) against the dense sum of every
term's own model (``add_gauss_newton``), to 1e-12 relative. The derivatives themselves are checked
against central differences in test_costs.py and test_costs_constraints.py."""

import numpy as np
import pytest

from riskgame.models.constraints import Bound, Spacing
from riskgame.models.costs import Hinge, Path, Penalty, PlayerCost, Proximity, Tracking, quadratize

N_AGENTS, T1 = 4, 31
n = 4 * N_AGENTS


def path(rng, spread=1.0):
    X = np.zeros((T1, n))
    for k in range(N_AGENTS):
        X[:, 4 * k] = 20.0 * k * spread + np.cumsum(rng.uniform(1.0, 3.0, T1)) * rng.choice([0.3, 1.0])
        X[:, 4 * k + 1] = rng.uniform(-3.0, 3.0) + rng.normal(0.0, 0.6, T1)
        X[:, 4 * k + 2] = rng.uniform(0.0, 32.0, T1)
        X[:, 4 * k + 3] = rng.normal(0.0, 0.5, T1)
    return X


SHIFT_X, SHIFT_Y = np.array([-50.0, 20.0, 60.0, 90.0]), np.array([-8.0, -3.0, -0.5, 0.0])  # a ramp's lateral frame


def spacings(rng):
    out = []
    for f in range(N_AGENTS):
        leaders = tuple(4 * j for j in range(N_AGENTS) if j != f)
        for push in (True, False):
            for slack in (None, rng.uniform(0.0, 3.0, (T1, len(leaders)))):
                for frame in ({}, {"shift_x": SHIFT_X, "shift_y": SHIFT_Y, "framed": tuple(rng.random(3) < 0.6)}):
                    out.append(Spacing(n, 4 * f, leaders, tuple(("gap", f, j, push) for j in leaders),
                                       len_l=tuple(rng.uniform(4.0, 12.0, len(leaders))), wid_l=1.9,
                                       lateral_push=push, slack=slack, **frame))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_compiled_spacing_equals_its_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    X = path(rng, spread=rng.choice([0.2, 1.0]))
    for c in spacings(rng):
        g, J = c.evaluate(X)
        gr, Jr = c.evaluate_reference(X)
        np.testing.assert_allclose(g, gr, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(J, Jr, rtol=1e-12, atol=1e-12)


def player_cost(rng, f: int) -> PlayerCost:
    others = tuple(4 * j for j in range(N_AGENTS) if j != f)
    sp = [c for c in spacings(rng) if c.f == 4 * f][0]
    bound = Bound(n, (4 * f + 2, 4 * f + 2), (1.0, -1.0), (30.0, 0.0), (("v_max", f), ("v_min", f)))
    return PlayerCost(n, (
        Tracking(n, 4 * f + 2, 25.0, 1.0), Tracking(n, 4 * f + 3, 0.0, 2.0),
        Path(n, 4 * f, np.array([0.0, 100.0, 200.0]), np.array([0.0, 0.0, 3.2]), 5.0),
        Hinge(n, 4 * f + 1, 1.0, 2.0, 0.5, 4 * f, 30.0, 50.0), Hinge(n, 4 * f + 1, -1.0, -2.0, -2.0, 4 * f, 1e9, 50.0),
        Proximity(n, 4 * f, others, 40.0, Lx=9.0, Ly=2.6),
        Proximity(n, 4 * f, others, 40.0, Lx=9.0, Ly=2.6, shift_x=SHIFT_X, shift_y=SHIFT_Y,
                  framed=tuple(rng.random(len(others)) < 0.6)),
        Penalty(sp, rng.uniform(0.0, 5.0, (T1, len(others))), 20.0),
        Penalty(bound, rng.uniform(0.0, 1.0, (T1, 2)), 80.0)))


def dense_model(cost: PlayerCost, X):
    Q, l = np.zeros((T1, n, n)), np.zeros((T1, n))
    for t in cost.terms:
        t.add_gauss_newton(X, Q, l)
    return 0.5 * (Q + Q.transpose(0, 2, 1)), l


@pytest.mark.parametrize("seed", range(6))
def test_sparse_gauss_newton_sum_equals_the_dense_one(seed):
    rng = np.random.default_rng(100 + seed)
    X = path(rng, spread=0.3)
    for f in range(N_AGENTS):
        cost = player_cost(rng, f)
        Q, l = quadratize(cost, X)
        Qr, lr = dense_model(cost, X)
        assert np.array_equal(Q, Q.transpose(0, 2, 1))  # exactly symmetric
        scale = max(1.0, np.abs(Qr).max())
        np.testing.assert_allclose(Q, Qr, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(l, lr, rtol=0, atol=1e-12 * max(1.0, np.abs(lr).max()))
        assert np.abs(Qr).max() > 0


@pytest.mark.parametrize("seed", range(4))
def test_compiled_proximity_hinge_and_penalty_residuals_equal_their_numpy_references(seed):
    rng = np.random.default_rng(200 + seed)
    X = path(rng, spread=0.1)
    active = set()
    for f in range(N_AGENTS):
        cost = player_cost(rng, f)
        for term in cost.terms:
            if isinstance(term, (Proximity, Penalty, Hinge, Path)):
                r, J = term.residual(X)
                rr, Jr = term.residual_reference(X)
                np.testing.assert_allclose(r, rr, rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(J, Jr, rtol=1e-12, atol=1e-12)
                if np.any(r > 0):
                    active.add(type(getattr(term, "constraint", term)).__name__)
    assert active == {"Proximity", "Spacing", "Bound", "Hinge", "Path"}  # every kind was active somewhere


@pytest.mark.parametrize("seed", range(4))
def test_compiled_path_residual_equals_its_numpy_reference(seed):
    """Polylines of 1 to 5 points, p_x before, on (at the vertices exactly) and past them, with
    and without an end (``until_x``): the same residual and Jacobian as ``polyline`` gives."""
    rng = np.random.default_rng(300 + seed)
    X = path(rng, spread=0.5)
    for size in range(1, 6):
        xs = np.sort(rng.choice(np.arange(-20.0, 120.0, 2.0), size, replace=False))
        ys = rng.uniform(-4.0, 4.0, size)
        X[:size, 0] = xs  # exactly at the vertices
        X[size:2 * size, 0] = xs + 1e-9
        for until in (np.inf, float(rng.uniform(0.0, 60.0)), float(xs[-1])):
            term = Path(n, 0, xs, ys, 3.0, until)
            r, J = term.residual(X)
            rr, Jr = term.residual_reference(X)
            np.testing.assert_allclose(r, rr, rtol=1e-15, atol=1e-15)
            np.testing.assert_allclose(J, Jr, rtol=1e-15, atol=1e-15)


def test_compiled_bound_equals_its_numpy_reference():
    rng = np.random.default_rng(400)
    X = path(rng)
    c = Bound(n, (2, 2, 5, 1), (1.0, -1.0, 1.0, -1.0), (16.0, 0.0, 12.5, -3.0), tuple((k,) for k in "abcd"))
    g, J = c.evaluate(X)
    gr, Jr = c.evaluate_reference(X)
    assert np.array_equal(g, gr) and np.array_equal(J, Jr)
    assert np.any(g[1:] > 0) and np.any(g[1:] < 0)


def test_plus_lays_out_like_a_cost_built_in_one_go():
    """``PlayerCost.plus`` (the constrained loop's penalties) extends the residual layout instead of
    rebuilding it: the same terms, layout and model as the cost built from all terms at once."""
    rng = np.random.default_rng(7)
    base = player_cost(rng, 1)
    head, tail = PlayerCost(n, base.terms[:5]), base.terms[5:]
    joined = head.plus(*tail)
    assert joined == base
    for key in ("_col", "_ptr"):
        assert np.array_equal(getattr(joined, key), getattr(base, key))
    assert joined._rows == base._rows and joined._all_residuals == base._all_residuals
    X = path(rng, spread=0.3)
    for a, b in zip(quadratize(joined, X), quadratize(base, X)):
        assert np.array_equal(a, b)
    assert head.plus() == head
