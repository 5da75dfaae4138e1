"""Every cost term's derivatives against central differences, and the player cost as a sum."""

import numpy as np
import pytest

from riskgame.models.costs import (CostTerm, Hinge, Path, PathBand, PathHeading, PlayerCost, Proximity, Tracking,
                                   quadratize, state_cost)

from cost_checks import assert_close, check_gauss_newton, check_gradient

N = 12  # three agents [px, py, vx, vy]
T1 = 12


@pytest.fixture
def X():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(T1, N))
    X[:, 0] = np.linspace(0.0, 12.0, T1) + 0.1 * rng.normal(size=T1)  # agent 0 px
    X[:, 4] = X[:, 0] + rng.uniform(-6, 6, size=T1)  # agent 1 px near agent 0
    X[:, 5] = X[:, 1] + rng.uniform(-1.5, 1.5, size=T1)
    X[:, 8] = X[:, 0] + rng.uniform(-8, 8, size=T1)  # agent 2
    X[:, 9] = X[:, 1] + rng.uniform(-2.5, 2.5, size=T1)
    return X


def terms():
    return [
        Tracking(N, 2, 25.0, 1.5),
        Path(N, 0, np.array([-5.0, 3.0, 20.0]), np.array([-4.8, -4.0, -1.6]), 2.0),
        Path(N, 0, np.array([-5.0, 3.0, 20.0]), np.array([-4.8, -4.0, -1.6]), 2.0, until_x=6.05),
        PathHeading(N, 0, np.array([-5.0, 3.0, 20.0]), np.array([-4.8, -4.0, -1.6]), 1.0),
        PathBand(N, 0, np.array([-5.0, 3.0, 20.0]), np.array([-4.8, -4.0, -1.6]), 0.7, 50.0, until_x=9.05),
        Hinge(N, 1, 1.0, 0.2, 0.2, 0, np.inf, 50.0),
        Hinge(N, 1, -1.0, -0.3, 0.1, 0, 6.05, 50.0),
        Proximity(N, 0, 4, 400.0, 9.0, 2.6),
        Proximity(N, 4, 0, 100.0, 6.0, 1.6),
        Proximity(N, 0, (4, 8), 400.0, 9.0, 2.6),  # one term, two others
        Proximity(N, 0, (4, 8), 400.0, 9.0, 2.6, shift_x=np.array([-5.0, 6.0, 20.0]), shift_y=np.array([-1.5, -0.4, 0.0]),
                  framed=(True, False)),  # the first pair across a lateral frame
    ]


@pytest.mark.parametrize("term", terms(), ids=lambda t: type(t).__name__)
def test_gradient_and_gauss_newton_by_central_differences(term, X):
    assert isinstance(term, CostTerm)
    assert np.any(term.value(X) > 0), "the test path must activate the term"
    check_gradient(term, X)
    check_gauss_newton(term, X)


def test_tracking_is_exact():
    t = Tracking(N, 3, 1.0, 2.0)
    X = np.random.default_rng(1).normal(size=(T1, N))
    Q, l = t.gauss_newton(X)
    model = 0.5 * np.einsum("ti,tij,tj->t", X, Q, X) + np.einsum("ti,ti->t", l, X)
    assert_close(model + 2.0 * 1.0, t.value(X), what="tracking model")  # + the constant w ref^2


def test_player_cost_is_the_sum_of_its_terms(X):
    cost = PlayerCost(N, tuple(terms()))
    Q, l = quadratize(cost, X)
    parts = [t.gauss_newton(X) for t in cost.terms]
    assert_close(Q, sum(p[0] for p in parts), what="Q")
    assert_close(l, sum(p[1] for p in parts), what="l")
    assert_close(state_cost(cost, X), sum(t.value(X) for t in cost.terms), what="value")
    assert len(cost.without(Proximity).terms) == 7


def test_path_heading_is_zero_along_the_path_and_path_stops_at_until_x():
    """A car moving along the polyline's direction (braking or not) has no heading residual; one
    holding the slope of an earlier segment past its corner has; ``until_x`` ends a path term."""
    xs, ys = np.array([0.0, 10.0, 30.0]), np.array([0.0, 2.0, 2.5])
    heading = PathHeading(4, 0, xs, ys, 1.0)
    px = np.linspace(0.5, 29.5, 12)
    vx = np.linspace(20.0, 8.0, 12)  # braking
    slope = np.where(px < 10.0, 0.2, 0.025)
    X = np.stack([px, np.interp(px, xs, ys), vx, vx * slope], axis=1)
    assert np.max(np.abs(heading.value(X))) < 1e-20
    X_held = X.copy()
    X_held[:, 3] = vx * 0.2  # the first segment's slope held past the corner
    assert np.all(heading.value(X_held)[px > 10.0] > 1.0)
    path = Path(4, 0, xs, ys, 1.0, until_x=10.0)
    X_off = X.copy()
    X_off[:, 1] += 1.0
    assert np.all(path.value(X_off)[px < 10.0] == pytest.approx(1.0)) and np.all(path.value(X_off)[px >= 10.0] == 0.0)


def test_bad_terms_are_rejected():
    with pytest.raises(ValueError, match="out of range"):
        Tracking(N, N, 0.0, 1.0)
    with pytest.raises(ValueError, match="non-negative"):
        Tracking(N, 0, 0.0, -1.0)
    with pytest.raises(ValueError, match="increase"):
        Path(N, 0, np.array([1.0, 0.0]), np.array([0.0, 0.0]), 1.0)
    with pytest.raises(ValueError, match="increase"):
        PathHeading(N, 0, np.array([1.0, 0.0]), np.array([0.0, 0.0]), 1.0)
    with pytest.raises(ValueError, match="half_width"):
        PathBand(N, 0, np.array([0.0, 1.0]), np.array([0.0, 0.0]), -0.1, 1.0)
    with pytest.raises(ValueError, match="framed"):
        Proximity(N, 0, (4, 8), 1.0, framed=(True, False))  # a frame needs its shift
    with pytest.raises(ValueError, match="not a cost term"):
        PlayerCost(4, (Tracking(N, 0, 0.0, 1.0),))
