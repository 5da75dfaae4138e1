"""Fewer, cheaper iterations of the iterative LEQ loop, with the same plans.

* An approximation that is the LQ game just solved after its full step needs no Riccati pass:
  that step is zero (``IleqSettings.reuse_same_model``). Checked against the loop that does the
  pass anyway: the same paths to rounding, the same iteration counts, and the pass it skipped
  does move the path by rounding only.
* The LQ approximations after the first share its validated parts (``LQGame.with_``,
  ``trusted``) and one factorization of W per scene (``ileq._noise_factors``): bit-identical to
  building each on its own; a changed array is still checked.
* The augmented-Lagrangian loop evaluates only the constraints that decide it (``checked``).
"""

from dataclasses import replace

import numpy as np
import pytest

from riskgame.models.costs import Path, PlayerCost, Proximity, Tracking
from riskgame.models.dynamics import NU, NX, PX, VX, joint_matrices, velocity_noise
from riskgame.models.vehicle import VehicleProfile
from riskgame.solvers import ileq
from riskgame.solvers.ileq import ControlBounds, IleqSettings, NonlinearGame, solve_ileq
from riskgame.solvers.lq_game import GameInputError, LQGame, psd_factor

DT, T = 0.1, 30
P = VehicleProfile()
SETTINGS = IleqSettings(time_budget_s=3600.0)


def two_cars(gap: float, prox: float, a_prev=(0.0, 0.0, 0.0, 0.0), v_ref=(20.0, 14.0)) -> NonlinearGame:
    """Two cars in one lane ``gap`` m apart, each tracking its speed and the lane; with
    ``prox`` > 0 a proximity term (non-affine) between them; bounds of the vehicle profile."""
    n, K = 2 * NX, 2
    A, B = joint_matrices(K, DT)
    costs = []
    for k in range(K):
        o = NX * k
        terms = (Tracking(n, o + VX, v_ref[k], 10.0), Path(n, o + PX, np.array([0.0]), np.array([0.0]), 5.0))
        if prox > 0:
            terms += (Proximity(n, o + PX, (NX * (1 - k) + PX,), prox, 12.0, 2.0),)
        costs.append(PlayerCost(n, terms))
    R = np.zeros((K, 2 * NU, 2 * NU))
    for k in range(K):
        R[k, NU * k, NU * k] = R[k, NU * k + 1, NU * k + 1] = 1.0
    b = ControlBounds(lo=[-P.b_emergency, -P.a_lat_max] * K, hi=[P.a_max, P.a_lat_max] * K,
                      rate=[P.jerk_max * DT] * (NU * K), u_prev=a_prev, vel_row=[VX, -1, NX + VX, -1],
                      v_lo=np.zeros(NU * K), v_hi=np.full(NU * K, P.v_max))
    x0 = np.array([0.0, 0.3, 16.0, 0.0, gap, -0.2, 15.0, 0.0])
    return NonlinearGame(A=A, B=B, W=velocity_noise(K, DT, 0.5), costs=tuple(costs), R=R, theta=np.array([0.5, -0.5]),
                         x0=x0, m=(NU,) * K, T=T, dt=DT, bounds=b)


def solve_counting(game, U0=None, settings=SETTINGS, monkeypatch=None):
    """``solve_ileq`` and the number of Riccati passes it ran."""
    passes = []
    inner = ileq.riccati_gains

    def counted(lq):
        passes.append(1)
        return inner(lq)

    monkeypatch.setattr(ileq, "riccati_gains", counted)
    res = solve_ileq(game, U0, settings)
    monkeypatch.setattr(ileq, "riccati_gains", inner)
    return res, len(passes)


def test_an_affine_model_converges_without_the_confirming_pass_to_the_same_path(monkeypatch):
    """Tracking and lane terms only (affine residuals: the model about the new path is the one
    solved), the acceleration at its rate bound for a while: the loop that skips the
    pass returns the path of the loop that runs it (which moves it by rounding only), in the
    same iterations, with one Riccati pass fewer."""
    a_prev = (2.0, 0.0, -2.0, 0.0)
    game = two_cars(gap=40.0, prox=0.0, a_prev=a_prev, v_ref=(17.0, 14.0))
    full, n_full = solve_counting(game, settings=replace(SETTINGS, reuse_same_model=False), monkeypatch=monkeypatch)
    fast, n_fast = solve_counting(game, monkeypatch=monkeypatch)
    assert full.converged and fast.converged
    assert full.iterations == fast.iterations == 2 and n_fast == n_full - 1 == 1
    assert full.history[-1] < 1e-9  # the skipped pass's step: rounding
    np.testing.assert_allclose(fast.X, full.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.U, full.U, rtol=0, atol=1e-9)
    jerk = np.abs(np.diff(np.vstack([a_prev, fast.U]), axis=0))
    assert np.any(jerk >= P.jerk_max * DT - 1e-9)  # a clamp was active: the rate bound
    np.testing.assert_allclose(fast.P, full.P, rtol=0, atol=1e-9)
    assert fast.lq_game is not None and np.array_equal(fast.lq_game.Q, full.lq_game.Q)


def test_a_model_that_changes_is_solved_again_bit_for_bit(monkeypatch):
    """Cars close enough for the proximity term (non-affine) to be active: every iteration's model
    differs from the last one, nothing is skipped and the result is the one without the skip."""
    game = two_cars(gap=8.0, prox=200.0)
    full, n_full = solve_counting(game, settings=replace(SETTINGS, reuse_same_model=False), monkeypatch=monkeypatch)
    fast, n_fast = solve_counting(game, monkeypatch=monkeypatch)
    assert n_fast == n_full and fast.iterations == full.iterations >= 3
    np.testing.assert_array_equal(fast.X, full.X)
    np.testing.assert_array_equal(fast.U, full.U)


def test_after_a_shortened_step_the_pass_is_run(monkeypatch):
    """A trust region that halves every step (eps < 1): the same model does not mean a zero step
    then, so the pass runs and the result is the one without the skip, bit for bit."""
    game = two_cars(gap=40.0, prox=0.0, v_ref=(30.0, 5.0))
    tight = replace(SETTINGS, trust=0.5, max_iter=40)
    full, n_full = solve_counting(game, settings=replace(tight, reuse_same_model=False), monkeypatch=monkeypatch)
    fast, n_fast = solve_counting(game, settings=tight, monkeypatch=monkeypatch)
    assert n_full > 2 and n_fast >= n_full - 1  # at most the pass after the last, full, step is skipped
    if n_fast == n_full:
        np.testing.assert_array_equal(fast.X, full.X)
    else:
        np.testing.assert_allclose(fast.X, full.X, rtol=0, atol=1e-9)


def test_the_approximations_share_the_first_ones_parts_bit_for_bit():
    game = two_cars(gap=10.0, prox=200.0)
    X, _ = game.rollout(np.zeros((T, 2 * NU)))
    X2 = X + 0.3
    a = game.lq_approximation(X, np.array([0.5, -0.5]))
    b = game.lq_approximation(X2, np.array([0.2, -0.1]))
    fresh = replace(game).lq_approximation(X2, np.array([0.2, -0.1]))  # a new game of the same scene
    own = LQGame(A=fresh.A, B=fresh.B, W=np.array(fresh.W), Q=fresh.Q, l=fresh.l, R=fresh.R, theta=fresh.theta,
                 x0=fresh.x0, x0_cov=fresh.x0_cov, m=fresh.m)  # its own factorization of W, fully checked
    for key in ("A", "B", "W", "Q", "l", "R", "theta", "x0", "x0_cov", "noise_factor", "x0_factor"):
        np.testing.assert_array_equal(getattr(b, key), getattr(fresh, key))
        np.testing.assert_array_equal(getattr(b, key), getattr(own, key))
    assert b.A is a.A and b.R is a.R and b.noise_factor is a.noise_factor  # shared, not copied
    np.testing.assert_array_equal(b.noise_factor, psd_factor(np.broadcast_to(game.W, (T,) + game.W.shape)))


def test_the_games_of_one_scene_share_the_path_independent_part():
    """Two games of one scene (another initial state, the next plan's): their first approximations
    share A, B, W, R and W's factor (``ileq._template``), each with its own x0; effort weights with
    a push (``R_push``) are another game's part, with the push on the owner's diagonal."""
    game = two_cars(gap=10.0, prox=200.0)
    X, _ = game.rollout(np.zeros((T, 2 * NU)))
    a = replace(game).lq_approximation(X, game.theta)
    nxt = replace(game, x0=game.x0 + 1.0)
    b = nxt.lq_approximation(X, game.theta)
    assert b.A is a.A and b.B is a.B and b.W is a.W and b.R is a.R and b.noise_factor is a.noise_factor
    np.testing.assert_array_equal(b.x0, nxt.x0)
    np.testing.assert_array_equal(a.x0, game.x0)
    push = np.zeros((T, 2 * NU))
    push[:, 0] = 3.0  # player 0's a_x
    c = replace(game, R_push=push).lq_approximation(X, game.theta)
    assert c.R is not a.R
    np.testing.assert_array_equal(c.R[0][:, 0, 0], a.R[0][:, 0, 0] + 3.0)
    other = c.R.copy()
    other[0][:, 0, 0] -= 3.0
    np.testing.assert_array_equal(other, a.R)


def test_a_copy_still_checks_what_it_changes():
    game = two_cars(gap=10.0, prox=200.0)
    lq = game.lq_approximation(game.rollout(np.zeros((T, 2 * NU)))[0], game.theta)
    Q = np.array(lq.Q)
    Q[1, 3, 0, 0] = np.nan
    with pytest.raises(GameInputError, match="Q: contains a non-finite"):
        lq.with_(Q=Q)
    with pytest.raises(GameInputError, match="theta: expected shape"):
        lq.with_(theta=np.zeros(3))
    A = np.array(lq.A)
    A[0, 0, 0] = np.inf  # a writable array named trusted is checked all the same
    with pytest.raises(GameInputError, match="A: contains a non-finite"):
        LQGame(A=A, B=lq.B, W=lq.W, Q=lq.Q, l=lq.l, R=lq.R, theta=lq.theta, x0=lq.x0, x0_cov=lq.x0_cov, m=lq.m,
               trusted=frozenset({"A"}))


def test_the_outer_loop_evaluates_and_updates_the_checked_players_constraints_only():
    """``solve_constrained(checked=(0,))``: the violation it reports and the multipliers it updates
    are those of player 0's constraints along the returned path, computed here on their own; the
    other player's multipliers come back as they were given (it models, it does not decide)."""
    from riskgame.models.constraints import Spacing
    from riskgame.solvers.constrained import ALSettings, solve_constrained

    game = two_cars(gap=14.0, prox=0.0, v_ref=(22.0, 14.0))  # the follower (0) closes on its leader
    n = game.x0.size
    cons = ((Spacing(n, 0, (NX,), (("gap", "f", "l"),)),), (Spacing(n, NX, (0,), (("gap", "l", "f"),)),))
    given = {("gap", "f", "l"): np.full(T + 1, 0.5), ("gap", "l", "f"): np.full(T + 1, 2.0)}
    al = ALSettings(max_outer=1)
    res = solve_constrained(game, cons, multipliers=given, settings=al, ileq=SETTINGS, checked=(0,))
    g0 = cons[0][0].evaluate(res.inner.X)[0][:, 0]
    assert res.outer == 1 and res.violation == pytest.approx(max(0.0, float(np.max(g0))), abs=0)
    assert res.violation > al.tol  # the constraint binds: its multiplier moves
    np.testing.assert_array_equal(res.multipliers[("gap", "f", "l")],
                                  np.clip(given[("gap", "f", "l")] + al.mu0 * g0, 0.0, al.lambda_max))
    np.testing.assert_array_equal(res.multipliers[("gap", "l", "f")], given[("gap", "l", "f")])
    every = solve_constrained(game, cons, multipliers=given, settings=al, ileq=SETTINGS, checked=None)
    g1 = cons[1][0].evaluate(every.inner.X)[0][:, 0]
    np.testing.assert_array_equal(every.multipliers[("gap", "l", "f")],
                                  np.clip(given[("gap", "l", "f")] + al.mu0 * g1, 0.0, al.lambda_max))


# -- the focused stop: only the paths the focus player's strategy depends on must converge ----------

def two_pairs(gap_between: float) -> NonlinearGame:
    """Four cars in one lane: the ego (0) 8 m behind car 1, both at 15 m/s and wanting it, and
    cars 2 and 3, 6 m apart, starting ``gap_between`` m ahead of car 1, car 2 wanting 25 m/s behind
    car 3 at 15 (a contest that takes the loop many iterations); every car has a proximity term to
    every other (elliptic, 12 m x 2 m) and tracks its own speed."""
    K = 4
    n = NX * K
    A, B = joint_matrices(K, DT)
    v_ref = (15.0, 15.0, 25.0, 15.0)
    costs = []
    for k in range(K):
        o = NX * k
        others = tuple(NX * j + PX for j in range(K) if j != k)
        costs.append(PlayerCost(n, (Tracking(n, o + VX, v_ref[k], 10.0), Path(n, o + PX, np.array([0.0]), np.array([0.0]), 5.0),
                                    Proximity(n, o + PX, others, 200.0, 12.0, 2.0))))
    R = np.zeros((K, NU * K, NU * K))
    for k in range(K):
        R[k, NU * k, NU * k] = R[k, NU * k + 1, NU * k + 1] = 1.0
    x1 = 8.0
    x0 = np.array([0.0, 0.3, 15.0, 0.0, x1, -0.2, 15.0, 0.0,
                   x1 + gap_between, 0.1, 18.0, 0.0, x1 + gap_between + 6.0, -0.1, 15.0, 0.0])
    return NonlinearGame(A=A, B=B, W=velocity_noise(K, DT, 0.5), costs=tuple(costs), R=R,
                         theta=np.array([0.5, -0.5, 0.3, 0.0]), x0=x0, m=(NU,) * K, T=T, dt=DT)


def test_the_interaction_component_is_the_players_the_costs_link():
    """Far apart (300 m), the pairs are two components; within reach (car 2 10 m ahead of car 1)
    one. A game without a block per player (states not a multiple of the players) links all."""
    for gap, expected in ((300.0, [True, True, False, False]), (10.0, [True] * 4)):
        game = two_pairs(gap)
        X, _ = game.rollout(np.zeros((T, 4 * NU)))
        lq = game.lq_approximation(X, game.theta)
        assert ileq.interacting(lq, 0).tolist() == expected
        assert ileq.interacting(lq, 2).tolist() == (expected if gap < 100 else [False, False, True, True])
    odd = LQGame(A=np.tile(np.eye(3), (2, 1, 1)), B=np.tile(np.eye(3)[:, :2], (2, 1, 1)), W=np.zeros((2, 3, 3)),
                 Q=np.tile(np.eye(3), (2, 3, 1, 1)), l=np.zeros((2, 3, 3)), R=np.tile(np.eye(2), (2, 2, 1, 1)),
                 theta=np.zeros(2), x0=np.zeros(3), x0_cov=np.zeros((3, 3)), m=(1, 1))
    assert ileq.interacting(odd, 0).tolist() == [True, True]


def test_the_rest_of_the_game_does_not_move_the_component_s_strategy():
    """The claim ``interacting`` rests on: in the LQ game of the two far pairs, changing the far
    pair's costs (their Q, l, thetas) leaves the near pair's gains and offsets bit-for-bit
    unchanged, and those gains do not read the far pair's states."""
    from riskgame.solvers.riccati import riccati_gains

    game = two_pairs(300.0)
    X, _ = game.rollout(np.zeros((T, 4 * NU)))
    lq = game.lq_approximation(X, game.theta)
    rng = np.random.default_rng(3)
    Q, l = np.array(lq.Q), np.array(lq.l)
    far = slice(2 * NX, 4 * NX)
    for p in (2, 3):
        q = rng.standard_normal((2 * NX, 2 * NX))
        Q[p][:, far, far] += q @ q.T
        l[p][:, far] += rng.standard_normal((T + 1, 2 * NX))
    other = lq.with_(Q=Q, l=l, theta=np.array([0.5, -0.5, -1.0, 0.4]))
    P1, a1, _ = riccati_gains(lq)
    P2, a2, _ = riccati_gains(other)
    near_u = slice(0, 2 * NU)
    np.testing.assert_array_equal(P1[:, near_u], P2[:, near_u])
    np.testing.assert_array_equal(a1[:, near_u], a2[:, near_u])
    assert not np.any(P1[:, near_u, far])


def test_a_focused_stop_keeps_the_focus_player_s_path_in_fewer_iterations():
    """The far pair still settling its own interaction: with ``focus=0`` the loop stops when the
    near pair has converged, the ego's path is that of the loop that converges every path
    (within its tolerance), in fewer iterations; a focus that is no player is an error."""
    game = two_pairs(300.0)
    full = solve_ileq(game, None, SETTINGS)
    focused = solve_ileq(game, None, replace(SETTINGS, focus=0))
    assert full.converged and focused.converged
    assert focused.iterations < full.iterations
    ego = slice(0, NX)
    assert np.max(np.abs(focused.X[:, ego] - full.X[:, ego])) < SETTINGS.tol
    near = solve_ileq(two_pairs(10.0), None, replace(SETTINGS, focus=0))
    assert near.iterations == solve_ileq(two_pairs(10.0), None, SETTINGS).iterations  # one component: as before
    with pytest.raises(ValueError, match="focus"):
        solve_ileq(game, None, replace(SETTINGS, focus=4))


def test_the_game_solved_per_component_has_the_joint_game_s_gains():
    """``ileq._gains`` with the components of the two far pairs: the gains and offsets of the joint
    Riccati pass to rounding (1e-12 relative), 0 across the components, with the pairs' players
    consecutive (blocks sliced) and interleaved (gathered); a breakdown inside a component names
    the player of the joint game, as the joint pass does."""
    from riskgame.solvers.lq_game import BreakdownError
    from riskgame.solvers.riccati import riccati_gains

    game = two_pairs(300.0)
    X, _ = game.rollout(np.zeros((T, 4 * NU)))
    lq = game.lq_approximation(X, game.theta)
    groups = ileq.components(lq)
    assert groups.tolist() == [0, 0, 1, 1]
    P, a, _ = riccati_gains(lq)
    Pc, ac = ileq._gains(lq, groups)
    scale = np.abs(P).max()
    np.testing.assert_allclose(Pc, P, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(ac, a, rtol=0, atol=1e-12 * np.abs(a).max())
    assert not np.any(Pc[:, :2 * NU, 2 * NX:]) and not np.any(Pc[:, 2 * NU:, :2 * NX])
    # the players interleaved (0, 2, 1, 3): components {0, 2} and {1, 3}, solved by gathers
    order = [0, 2, 1, 3]
    xs = np.concatenate([np.arange(NX * k, NX * k + NX) for k in order])
    us = np.concatenate([np.arange(NU * k, NU * k + NU) for k in order])
    mixed = LQGame(A=lq.A[:, xs][:, :, xs], B=lq.B[:, xs][:, :, us], W=lq.W[:, xs][:, :, xs],
                   Q=lq.Q[order][:, :, xs][:, :, :, xs], l=lq.l[order][:, :, xs], R=lq.R[order][:, :, us][:, :, :, us],
                   theta=lq.theta[order], x0=lq.x0[xs], x0_cov=lq.x0_cov[np.ix_(xs, xs)], m=lq.m)
    mixed_groups = ileq.components(mixed)
    assert mixed_groups.tolist() == [0, 1, 0, 1]
    Pm, am, _ = riccati_gains(mixed)
    Pmc, amc = ileq._gains(mixed, mixed_groups)
    np.testing.assert_allclose(Pmc, Pm, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(amc, am, rtol=0, atol=1e-12 * np.abs(am).max())
    back_u, back_x = np.argsort(us), np.argsort(xs)  # the same game, its players in the first order again
    np.testing.assert_allclose(Pmc[:, back_u][:, :, back_x], Pc, rtol=0, atol=1e-12 * scale)
    hot = lq.with_(theta=np.array([0.5, -0.5, 0.3, 1e6]))
    with pytest.raises(BreakdownError) as joint:
        riccati_gains(hot)
    with pytest.raises(BreakdownError) as split:
        ileq._gains(hot, groups)
    assert split.value.player == joint.value.player == 3
