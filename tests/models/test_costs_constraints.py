"""Constraint terms and their augmented-Lagrangian penalties against central differences, and the
spacing constraint's value against ``models.spacing``."""

import numpy as np
import pytest

from riskgame.models.constraints import INACTIVE, Bound, Spacing
from riskgame.models.costs import Penalty
from riskgame.models.spacing import bumper_gap, required_gap

from cost_checks import assert_close, central_diff, check_gauss_newton, check_gradient

N, T1 = 12, 14


@pytest.fixture
def X():
    """Agent 0 follows agent 1 in about the same lane, closing; lateral offsets inside the gate."""
    rng = np.random.default_rng(3)
    X = np.zeros((T1, N))
    X[:, 0] = np.linspace(0.0, 30.0, T1)
    X[:, 4] = X[:, 0] + rng.uniform(8.0, 25.0, size=T1)
    X[:, 1] = rng.uniform(-0.3, 0.3, size=T1)
    X[:, 5] = X[:, 1] + rng.uniform(0.4, 2.0, size=T1) * rng.choice([-1, 1], size=T1)
    X[:, 2] = rng.uniform(18.0, 30.0, size=T1)
    X[:, 6] = rng.uniform(12.0, 28.0, size=T1)
    X[:, 3] = rng.normal(size=T1)
    X[:, 8] = X[:, 0] + rng.uniform(5.0, 15.0, size=T1)  # a second leader, closer
    X[:, 9] = X[:, 1] + rng.uniform(-1.0, 1.0, size=T1)
    X[:, 10] = rng.uniform(10.0, 25.0, size=T1)
    return X


def spacing(**kw):
    return Spacing(N, 0, (4, 8), (("gap", "a", "b"), ("gap", "a", "c")), len_f=4.5, len_l=(5.0, 4.0), **kw)


@pytest.mark.parametrize("frame", [{}, {"shift_x": np.array([-10.0, 12.0, 40.0]), "shift_y": np.array([-2.0, -0.8, 0.0]),
                                         "framed": (True, False)}], ids=["y", "ramp frame"])
def test_spacing_jacobian_by_central_differences(X, frame):
    c = spacing(**frame)
    g, J = c.evaluate(X)
    J_fd = central_diff(lambda Z: c.evaluate(Z)[0], X)  # [T+1, K, n]
    for k, cols in enumerate(c.cols):
        assert_close(J[:, k], J_fd[:, k, cols], what=f"spacing dg/dx, leader {k}")
        assert np.all(J_fd[:, k, [i for i in range(N) if i not in cols]] == 0)


def test_spacing_value_is_the_spacing_models_definition_where_the_boxes_overlap(X):
    c = spacing(eps=1e-4)
    X = X.copy()
    X[:, 5] = X[:, 1]  # aligned: gate 1
    g, _ = c.evaluate(X)
    g = g[:, 0]
    ref = required_gap(X[:, 2], X[:, 6], c.s0, c.time_headway, c.decel) - bumper_gap(X[:, 4], X[:, 0], 5.0, 4.5)
    assert g[0] == INACTIVE
    assert_close(g[1:], ref[1:], atol=1e-4, what="g vs models.spacing")
    # the smoothing is conservative: never below the exact requirement, at most eps/2 above
    c2 = spacing(eps=0.5)
    g2 = c2.evaluate(X)[0][:, 0]
    assert np.all(g2[1:] >= ref[1:] - 1e-12) and np.all(g2[1:] <= ref[1:] + 0.25 + 1e-12)


def test_spacing_is_off_apart_laterally_and_in_the_other_order(X):
    c = spacing()
    Z = X.copy()
    Z[:, 5] = Z[:, 1] + 3.2  # adjacent lane centres: clearance 1.45 m > gate 1 m
    Z[:, 9] = Z[:, 1] - 3.2
    g, J = c.evaluate(Z)
    assert np.all(g[1:] == 0.0) and np.all(J == 0.0)
    Z = X.copy()
    Z[:, 4] = Z[:, 0] - 20.0  # "leaders" behind: this order does not apply
    Z[:, 8] = Z[:, 0] - 9.0
    g, J = c.evaluate(Z)
    assert np.all(g == INACTIVE) and np.all(J == 0.0)


@pytest.mark.parametrize("lam_scale", [0.0, 5.0])
def test_penalty_terms_by_central_differences(X, lam_scale):
    rng = np.random.default_rng(11)
    for con in (spacing(), Bound(N, (2, 6), (1.0, -1.0), (24.0, 20.0), (("v_max", "a"), ("v_min", "b")))):
        lam = lam_scale * rng.uniform(0, 1, size=(T1, len(con.keys)))
        term = Penalty(con, lam, 30.0)
        assert np.any(term.value(X) > 0)
        check_gradient(term, X, atol=1e-5, rtol=1e-6)
        check_gauss_newton(term, X, atol=1e-5, rtol=1e-6)


def test_spacing_across_a_lateral_frame_gates_the_pair_by_its_offset_from_the_frame():
    """Two cars on a sloped ramp, 20 m apart along it: in y they are 4 m apart and the pair is off;
    across the ramp laid straight (the shift is the ramp's centre line) they are aligned: on."""
    X = np.zeros((3, N))
    X[:, 0], X[:, 4], X[:, 8] = 0.0, 20.0, 200.0
    X[:, 1], X[:, 5] = 0.0, 4.0  # both on the centre line y = 0.2 x
    X[:, 2], X[:, 6] = 25.0, 10.0
    frame = {"shift_x": np.array([-100.0, 100.0]), "shift_y": np.array([-20.0, 20.0])}
    off = spacing()
    on = spacing(framed=(True, True), **frame)
    assert np.all(off.evaluate(X)[0][1:, 0] == 0.0)  # gated off in y (gate 0 times h)
    assert np.all(on.evaluate(X)[0][1:, 0] > 0.0)  # closing fast, aligned across the ramp: violated


def test_bad_constraints_are_rejected():
    with pytest.raises(ValueError):
        Spacing(N, 0, (0,), (("gap", "a", "a"),))
    with pytest.raises(ValueError):
        Spacing(N, 0, (4, 8), (("gap", "a", "b"),))
    with pytest.raises(ValueError):
        Penalty(Bound(N, (2,), (1.0,), (1.0,), (("k",),)), -np.ones(T1), 1.0)
