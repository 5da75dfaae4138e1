"""The compiled clamped rollout of the iterative LEQ loop (``_kernels.clamped_rollout_kernel``)
against its reference, ``ControlBounds.clamp`` step by step in Python: random multi-agent games
whose controls hit every clamp (rate band, box, brake release, velocity and heading bounds, the
speed along the path from a given or computed previous acceleration along it), open loop and
with feedback, to 1e-12 (m, m/s, m/s2)."""

import numpy as np
import pytest

from riskgame.models.costs import PlayerCost
from riskgame.models.dynamics import NU, NX, VX, VY, joint_matrices, velocity_noise
from riskgame.solvers.ileq import ControlBounds, NonlinearGame, _rollout_feedback, _rollout_feedback_reference

DT, T = 0.1, 30


def game(rng, agents: int, bounded: bool = True) -> NonlinearGame:
    n, M = NX * agents, NU * agents
    A, B = joint_matrices(agents, DT)
    b = None
    if bounded:
        lon = np.arange(0, M, 2)
        b = ControlBounds(lo=np.tile([-8.0, -3.0], agents), hi=np.tile([2.5, 3.0], agents),
                          rate=np.tile([1.0, 0.5], agents), u_prev=rng.uniform(-4, 2, M),
                          rate_max=np.tile([rng.choice([1.0, 2.0]), 0.5], agents),
                          vel_row=np.ravel([[NX * k + VX, -1] for k in range(agents)]),
                          v_lo=np.zeros(M), v_hi=np.full(M, 36.0),
                          lon_of=np.ravel([[-1, lon[k]] for k in range(agents)]),
                          lat_row=np.ravel([[-1, NX * k + VY] for k in range(agents)]),
                          lat_ratio=0.15, release_dt=DT,
                          path_accel_prev=np.ravel([[rng.choice([np.nan, rng.uniform(-5, 3)]), np.nan]
                                                    for _ in range(agents)]))
    x0 = np.ravel([[rng.uniform(0, 100), rng.uniform(-4, 4), rng.choice([0.5, 3.0, 20.0, 35.5]), rng.uniform(-2, 2)]
                   for _ in range(agents)])
    return NonlinearGame(A=A, B=B, W=velocity_noise(agents, DT, 0.5), costs=tuple(PlayerCost(n) for _ in range(agents)),
                         R=np.tile(np.eye(M), (agents, 1, 1)), theta=np.zeros(agents), x0=x0,
                         m=(NU,) * agents, T=T, dt=DT, bounds=b)


@pytest.mark.parametrize("agents,bounded", [(1, True), (3, True), (7, True), (3, False)])
def test_compiled_rollout_equals_the_python_reference(agents, bounded):
    rng = np.random.default_rng(agents)
    for _ in range(20):
        g = game(rng, agents, bounded)
        U = rng.normal(0.0, 6.0, (T, NU * agents))
        Xk, Uk = g.rollout(U)
        Xr, Ur = g.rollout_reference(U)
        np.testing.assert_allclose(Xk, Xr, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Uk, Ur, rtol=0, atol=1e-12)
        P = rng.normal(0.0, 0.5, (T, NU * agents, NX * agents))
        d = rng.normal(0.0, 3.0, (T, NU * agents))
        for eps in (1.0, 0.25):
            a = _rollout_feedback(g, Xr, Ur, P, d, eps)
            r = _rollout_feedback_reference(g, Xr, Ur, P, d, eps)
            np.testing.assert_allclose(a[0], r[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(a[1], r[1], rtol=0, atol=1e-12)
        if bounded:  # the clamps did act
            assert not np.allclose(Uk, U)


def test_a_non_finite_control_stays_non_finite():
    """NaN propagates through the clamps as through np.maximum/np.minimum (the line search
    rejects a non-finite step: a clamp must not turn it into a finite one)."""
    g = game(np.random.default_rng(0), 2)
    U = np.zeros((T, 4))
    U[5, 0] = np.nan
    Xk, _ = g.rollout(U)
    Xr, _ = g.rollout_reference(U)
    assert np.array_equal(np.isnan(Xk), np.isnan(Xr)) and np.isnan(Xk).any()
