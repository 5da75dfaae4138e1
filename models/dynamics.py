"""Point-mass vehicle model of the paper: state [p_x, p_y, v_x, v_y], control [a_x, a_y].

Chandra et al. (ICRA 2022) and Wang et al. (IROS 2020) plan with this double integrator per agent;
it is linear, so the iterative LEQ loop only has to quadratize the costs. Exact zero-order-hold
discretization over a step dt:

    p_{t+1} = p_t + v_t dt + 1/2 a_t dt^2,   v_{t+1} = v_t + a_t dt
"""

from __future__ import annotations

import numpy as np

PX, PY, VX, VY = range(4)  # state indices within one agent
AX, AY = range(2)  # control indices within one agent
NX, NU = 4, 2  # state and control size of one agent


def agent_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One agent's (A [4, 4], B [4, 2]) for step dt [s]."""
    A = np.eye(NX)
    A[PX, VX] = A[PY, VY] = dt
    B = np.zeros((NX, NU))
    B[PX, AX] = B[PY, AY] = 0.5 * dt * dt
    B[VX, AX] = B[VY, AY] = dt
    return A, B


def joint_matrices(n_agents: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Block-diagonal joint dynamics of K agents: A [4K, 4K], B [4K, 2K] (agent k's controls are
    columns 2k:2k+2, its state rows 4k:4k+4)."""
    A1, B1 = agent_matrices(dt)
    A = np.kron(np.eye(n_agents), A1)
    B = np.kron(np.eye(n_agents), B1)
    return A, B


def velocity_noise(n_agents: int, dt: float, accel_std, lat_accel_std=None) -> np.ndarray:
    """Process noise W [4K, 4K] of an unmodelled acceleration acting over one step:
    w = B1 a with a ~ N(0, diag(s_x^2, s_y^2)) gives W = B1 diag(s_x^2, s_y^2) B1' per agent
    (rank 2). ``accel_std`` s_x [m/s2] along x, ``lat_accel_std`` s_y across (default s_x): each a
    number for every agent or a sequence of K, one per agent (agent k's block, rows 4k:4k+4)."""
    _, B1 = agent_matrices(dt)
    sx = np.broadcast_to(np.asarray(accel_std, dtype=float), (n_agents,))
    sy = sx if lat_accel_std is None else np.broadcast_to(np.asarray(lat_accel_std, dtype=float), (n_agents,))
    W = np.zeros((NX * n_agents, NX * n_agents))
    for k in range(n_agents):
        W[NX * k:NX * k + NX, NX * k:NX * k + NX] = B1 @ np.diag([sx[k] ** 2, sy[k] ** 2]) @ B1.T
    return W


def rollout(A: np.ndarray, B: np.ndarray, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """States X [T+1, n] of x_{t+1} = A x_t + B u_t from x0 [n] under U [T, m]."""
    X = np.empty((U.shape[0] + 1, x0.size))
    X[0] = x0
    for t in range(U.shape[0]):
        X[t + 1] = A @ X[t] + B @ U[t]
    return X
