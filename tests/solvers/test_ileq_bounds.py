"""Plans a car can drive: the control, jerk and speed bounds hold by construction in every
rollout of the iterative LEQ loop, even where the unbounded game would exceed them."""

import numpy as np
import pytest

from riskgame.models.costs import Path, PlayerCost, Tracking
from riskgame.models.dynamics import NU, NX, VX, VY, joint_matrices, velocity_noise
from riskgame.models.road import RoadModel
from riskgame.models.scene import VehicleState, WorldState
from riskgame.models.vehicle import VehicleProfile
from riskgame.planner.core import PlannerConfig, plan_step
from riskgame.solvers.ileq import ControlBounds, IleqSettings, NonlinearGame, solve_ileq

DT, T = 0.1, 30
P = VehicleProfile()


def one_car(v0=10.0, v_ref=45.0, y_ref=3.5, bounds=True, a_prev=(0.0, 0.0)):
    n = NX
    A, B = joint_matrices(1, DT)
    cost = PlayerCost(n, (Tracking(n, VX, v_ref, 50.0), Path(n, 0, np.array([0.0]), np.array([y_ref]), 50.0)))
    R = np.diag([0.2, 0.2])[None]
    b = ControlBounds(lo=[-P.b_emergency, -P.a_lat_max], hi=[P.a_max, P.a_lat_max], rate=[P.jerk_max * DT] * 2,
                      u_prev=a_prev, vel_row=[VX, -1], v_lo=[0.0, 0.0], v_hi=[P.v_max, P.v_max]) if bounds else None
    return NonlinearGame(A=A, B=B, W=velocity_noise(1, DT, 0.5), costs=(cost,), R=R, theta=np.zeros(1),
                         x0=np.array([0.0, 0.0, v0, 0.0]), m=(NU,), T=T, dt=DT, bounds=b)


def check_inside(X, U, a_prev, along_path=False):
    assert np.all(U[:, 0] >= -P.b_emergency - 1e-9) and np.all(U[:, 0] <= P.a_max + 1e-9)
    assert np.all(np.abs(U[:, 1]) <= P.a_lat_max + 1e-9)
    dU = np.diff(np.vstack([a_prev, U]), axis=0)
    # the one exception: the speed bound wins, so braking ends at a standstill (and acceleration
    # at v_max) at once
    stopped = (X[1:, VX] <= 1e-9) | (X[1:, VX] >= P.v_max - 1e-9)
    ok = np.abs(dU) <= P.jerk_max * DT + 1e-9
    assert np.all(ok | stopped[:, None])
    assert np.all(X[:, VX] >= -1e-9) and np.all(X[:, VX] <= P.v_max + 1e-9)
    if along_path:  # bounds with the along-path rule (the planner's): the speed along the path,
        # what a car's log shows, changes within [-b_emergency, a_max] (while moving)
        sp = np.hypot(X[:, VX], X[:, VY])
        along = np.diff(sp) / DT
        moving = sp[:-1] > 1e-6
        assert np.all(along[moving] <= P.a_max + 1e-9) and np.all(along[moving] >= -P.b_emergency - 1e-9)


def test_the_unbounded_game_exceeds_the_bounds_the_bounded_one_stays_inside():
    free = solve_ileq(one_car(bounds=False), settings=IleqSettings(time_budget_s=10.0))
    assert np.max(free.U[:, 0]) > P.a_max + 1 and np.max(np.abs(free.U[:, 1])) > P.a_lat_max
    res = solve_ileq(one_car(), settings=IleqSettings(time_budget_s=10.0))
    check_inside(res.X, res.U, np.zeros(2))
    assert np.isclose(np.max(res.U[:, 0]), P.a_max)  # it uses what the car has


@pytest.mark.parametrize("v0,v_ref,a_prev", [(3.0, -20.0, (0.0, 0.0)), (20.0, 20.0, (-8.0, 3.0)), (48.0, 80.0, (2.6, -4.0))])
def test_stops_jerk_from_the_current_acceleration_and_top_speed(v0, v_ref, a_prev):
    """Asked to reverse, starting from hard braking and a lateral swing, asked past v_max."""
    res = solve_ileq(one_car(v0=v0, v_ref=v_ref, a_prev=a_prev), settings=IleqSettings(time_budget_s=10.0))
    check_inside(res.X, res.U, np.array(a_prev))


def test_plan_step_starts_from_the_egos_measured_acceleration():
    road = RoadModel(lane_y=(0.0, 3.2), speed_limit=30.0)
    ego = VehicleState("ego", "ego", 0.0, 0.0, 20.0, 0.0, accel=-6.0)
    ws = WorldState("w", 0, 0.0, 0.1, (ego,))
    out = plan_step(ws, "ego", road, PlannerConfig(v_ref=30.0), {})
    U = out.result.U
    # no spacing deficit: the plan stays within the comfort jerk from the measured acceleration
    assert -6.0 - P.jerk_comfort * DT - 1e-9 <= U[0, 0] <= -6.0 + P.jerk_comfort * DT + 1e-9
    dU = np.diff(np.vstack([[-6.0, 0.0], U[:, :2]]), axis=0)
    assert np.all(np.abs(dU[:, 0]) <= P.jerk_comfort * DT + 1e-9)
    check_inside(out.result.X, U[:, :2], np.array([-6.0, 0.0]), along_path=True)
    pts = out.plan.trajectory
    assert all(0 <= q.speed <= P.v_max for q in pts)


def test_no_sideways_motion_without_forward_motion_and_heading_within_bound():
    """A car nearly stopped at the end of an acceleration lane, asked to move 3 m sideways: its
    lateral speed stays within tan(heading_max) of its forward speed at every step of the plan, so
    its heading (and its box) never turns across the next lane; a moving car may steer."""
    import math

    from riskgame.models.road import RoadModel
    from riskgame.models.scene import VehicleState, WorldState
    from riskgame.models.vehicle import VehicleProfile
    from riskgame.planner.core import PlannerConfig, plan_step

    road = RoadModel(lane_y=(-1.6, 1.6), lane_width=3.2, ramp_y=-4.8, ramp_end_x=596.0, speed_limit=25.0)
    cfg = PlannerConfig(target_lane=0)
    k = math.tan(VehicleProfile().heading_max)
    for speed in (0.3, 20.0):
        ws = WorldState("w", 1, 0.1, 0.1, (VehicleState("ego", "ego", 590.0, -4.8, speed, 0.0),))
        out = plan_step(ws, "ego", road, cfg, {})
        X = out.result.X
        vx, vy = X[1:, 2], X[1:, 3]
        assert np.all(np.abs(vy) <= k * np.maximum(vx, 0.0) + 1e-9), speed
        assert all(abs(p.heading) <= VehicleProfile().heading_max + 1e-9 for p in out.plan.trajectory)
        if speed > 10:
            assert np.max(np.abs(vy)) > 0.1  # a moving car still changes lanes


def bounds_pair(release_dt=float("nan"), u_prev=(0.0, 0.0)):
    return ControlBounds(lo=[-P.b_emergency, -P.a_lat_max], hi=[P.a_max, P.a_lat_max], rate=[P.jerk_max * DT] * 2,
                         u_prev=u_prev, vel_row=[VX, -1], v_lo=[0.0, -np.inf], v_hi=[P.v_max, np.inf],
                         lon_of=[-1, 0], lat_row=[-1, 3], lat_ratio=np.tan(P.heading_max), release_dt=release_dt)


def test_the_acceleration_along_a_slanted_path_stays_within_a_max():
    """On a path at 15 deg to the road's x, a_x = a_max plus a lateral a_y would speed the car up
    along its path beyond a_max: the velocity it drives is scaled back (its direction kept), so
    the speed over the step changes by exactly a_max dt, and braking by at most b_emergency dt."""
    A, B = joint_matrices(1, DT)
    h = np.radians(15.0)
    x = np.array([0.0, 0.0, 10 * np.cos(h), 10 * np.sin(h)])
    speed = lambda v: float(np.hypot(v[2], v[3]))  # noqa: E731
    want = np.array([2.6, 1.0])
    u = bounds_pair().clamp(want.copy(), want.copy(), A @ x, B)
    v_want, v_got = (A @ x + B @ want)[2:], (A @ x + B @ u)[2:]
    assert v_want[0] * v_got[1] - v_want[1] * v_got[0] == pytest.approx(0.0, abs=1e-12) and v_want @ v_got > 0
    assert (speed(A @ x + B @ u) - speed(x)) / DT == pytest.approx(P.a_max, abs=1e-9)
    u = bounds_pair().clamp(np.array([-9.0, -1.0]), np.array([-9.0, -1.0]), A @ x, B)
    assert (speed(A @ x + B @ u) - speed(x)) / DT >= -P.b_emergency - 1e-9


def test_the_jerk_along_the_path_stays_within_the_rate_bound_in_a_lane_change():
    """A car on a slanted path (a ramp at 18 deg) steering straight at 10 m/s3 of a_y (its bound)
    while a_x holds: the speed its log shows changes with the lateral velocity, beyond the rate
    bound of a_x (2.5 m/s3 here); clamped, the acceleration along the path changes by at most the
    rate per step, from the measured acceleration along the path (path_accel_prev) on."""
    A, B = joint_matrices(1, DT)
    rate = P.jerk_comfort * DT
    b = ControlBounds(lo=[-P.b_emergency, -P.a_lat_max], hi=[P.a_max, P.a_lat_max], rate=[rate, P.jerk_max * DT],
                      u_prev=[1.0, 0.0], vel_row=[VX, -1], v_lo=[0.0, -np.inf], v_hi=[P.v_max, np.inf],
                      lon_of=[-1, 0], lat_row=[-1, 3], lat_ratio=np.tan(P.heading_max), release_dt=DT,
                      path_accel_prev=[1.0, np.nan])
    x = np.array([0.0, 0.0, 12.0, 4.0])
    u_prev, a_prev, along, free = b.u_prev, 1.0, [], []
    for t in range(25):
        Ax = A @ x
        want = np.array([1.0, -min(4.0, 1.0 * (t + 1))])
        u = b.clamp(want.copy(), u_prev, Ax, B, b.path_accel_prev if t == 0 else None)
        x1 = Ax + B @ u
        a = (np.hypot(x1[2], x1[3]) - np.hypot(x[2], x[3])) / DT
        along.append(a - a_prev)
        x1f = Ax + B @ want
        free.append((np.hypot(x1f[2], x1f[3]) - np.hypot(x[2], x[3])) / DT)
        x, u_prev, a_prev = x1, u, a
    assert np.max(np.abs(along)) <= rate + 1e-9
    assert np.max(np.abs(np.diff(np.r_[1.0, free]))) > 1.2 * rate  # unclamped, the lateral part shows


def test_a_stop_releases_the_brake_within_the_jerk_bound():
    """Braking hard to a standstill: with the release, every change of acceleration (the last
    one at the stop included) stays within jerk_max dt; without it the stop ends the braking
    in one step."""
    A, B = joint_matrices(1, DT)
    for release, within in ((DT, True), (float("nan"), False)):
        b = bounds_pair(release, u_prev=(-8.0, 0.0))
        x, a, jumps = np.array([0.0, 0.0, 6.0, 0.0]), np.array([-8.0, 0.0]), []
        for _ in range(60):
            Ax = A @ x
            u = b.clamp(np.array([-9.0, 0.0]), a, Ax, B)
            jumps.append(abs(u[0] - a[0]))
            x, a = Ax + B @ u, u
        assert x[VX] < 1e-9  # it stands
        assert (max(jumps) <= P.jerk_max * DT + 1e-9) == within


def test_a_brake_the_comfort_rate_cannot_release_in_time_is_released_within_the_physical_rate():
    """Handed over at 0.5 m/s still braking at 3 m/s2 (after an emergency response), a plan at the
    comfort rate could not release the brake before the stop (the stop would end the braking in
    one step: 30 m/s3): the release is at rate_max (jerk_max), every change along the path within
    it, and the car stands still at the end."""
    A, B = joint_matrices(1, DT)
    h = 0.3
    b = ControlBounds(lo=[-P.b_emergency, -P.a_lat_max], hi=[P.a_max, P.a_lat_max],
                      rate=[P.jerk_comfort * DT, P.jerk_max * DT], rate_max=[P.jerk_max * DT] * 2,
                      u_prev=[-3.0 * np.cos(h), -3.0 * np.sin(h)], vel_row=[VX, -1], v_lo=[0.0, -np.inf],
                      v_hi=[P.v_max, np.inf], lon_of=[-1, 0], lat_row=[-1, 3], lat_ratio=np.tan(P.heading_max),
                      release_dt=DT, path_accel_prev=[-3.0, np.nan])
    x = np.array([0.0, 0.0, 0.5 * np.cos(h), 0.5 * np.sin(h)])
    u_prev, a_prev, jumps = b.u_prev, -3.0, []
    for t in range(40):
        Ax = A @ x
        u = b.clamp(np.array([-3.0 * np.cos(h), -3.0 * np.sin(h)]), u_prev, Ax, B, b.path_accel_prev if t == 0 else None)
        x1 = Ax + B @ u
        a = (np.hypot(x1[2], x1[3]) - np.hypot(x[2], x[3])) / DT
        jumps.append(abs(a - a_prev))
        x, u_prev, a_prev = x1, u, a
    assert np.hypot(x[2], x[3]) < 1e-9
    assert max(jumps) <= P.jerk_max * DT + 1e-9
    assert max(jumps) > P.jerk_comfort * DT + 1e-3  # the comfort rate alone could not do it


def test_the_acceleration_across_the_path_stays_within_a_lat_max_when_braking_at_a_heading():
    """Braking at 3 m/s2 while turning at a heading of 0.2 rad with a_y = a_lat_max: the part of
    the braking across the road's x adds to a_y's part across the direction of travel (4.5 m/s2);
    clamped, the acceleration normal to the travel is a_lat_max."""
    A, B = joint_matrices(1, DT)
    h = 0.2
    x = np.array([0.0, 0.0, 8.0 * np.cos(h), 8.0 * np.sin(h)])
    want = np.array([-3.0 * np.cos(h), P.a_lat_max])
    b = bounds_pair(u_prev=want)
    t_hat = x[2:] / np.hypot(x[2], x[3])
    n_hat = np.array([-t_hat[1], t_hat[0]])
    assert n_hat @ want > P.a_lat_max + 0.3  # unclamped
    u = b.clamp(want.copy(), want.copy(), A @ x, B)
    assert abs(n_hat @ u) <= P.a_lat_max + 1e-9
