"""Fixtures of the deployment tests: a test PKI made by deploy/make-test-certs.sh, a second
(rogue) CA, and a :class:`Deployment` that stops everything it started."""

from __future__ import annotations

import time

import pytest

from deploy_harness import BASE_IDENTITIES, Deployment, make_certs, openssl_missing


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Plan once in this process before any planner process starts: numba compiles the kernels
    into its cache when the solver code changed (a minute or more on a busy machine), so that the
    planners the tests start load them in seconds and the first lock-step plan is not late."""
    from riskgame.models.scene import VehicleState, WorldState
    from riskgame.planner.core import PlannerConfig, plan_step
    from riskgame.planner.estimates import FixedTheta
    from riskgame.planner.history import History
    from riskgame.sumo_scenarios.roads import road_for_scenario
    from riskgame.solvers.riccati import warm_up

    t0 = time.monotonic()
    warm_up()
    road = road_for_scenario("merge")
    state = WorldState("default", 1, 0.1, 0.1, (VehicleState("ego", "ego", 400.0, -4.8, 25.0, 0.0),
                                                VehicleState("h1", "human", 410.0, -1.6, 28.0, 0.0)))
    history = History(51)
    history.push(state)
    plan_step(state, "ego", road, PlannerConfig(target_lane=0), FixedTheta()(history, ["h1"]))
    return time.monotonic() - t0


@pytest.fixture(scope="session")
def pki(tmp_path_factory):
    """The deployment's CA and one certificate per identity (router, bridge, viewer, planners)."""
    why = openssl_missing()
    if why:
        pytest.skip(why)
    return make_certs(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="session")
def rogue_pki(tmp_path_factory):
    """Certificates with the same names, signed by another CA: what an impostor could make."""
    why = openssl_missing()
    if why:
        pytest.skip(why)
    return make_certs(tmp_path_factory.mktemp("rogue-pki"))


@pytest.fixture
def deployment(tmp_path, pki):
    dep = Deployment(tmp_path, pki, BASE_IDENTITIES)
    yield dep
    dep.close()
