"""Fixtures of the service tests."""

from __future__ import annotations

import pytest

from service_samples import make_plan, make_state, make_status, make_verify


@pytest.fixture
def state():
    return make_state()


@pytest.fixture
def plan():
    return make_plan()


@pytest.fixture
def verify():
    return make_verify()


@pytest.fixture
def status():
    return make_status()


@pytest.fixture
def live_planner():
    """``with live_planner(road, theta_source) as net``: a real PlannerService planning on its own
    thread in one Zenoh peer session, a client in another (tcp loopback, a fresh port), the
    client's state publisher up and answered once. ``net`` holds ``svc``, ``client``, ``pub``,
    ``plans`` (a queue of decoded plans) and ``worker`` (the planning thread)."""
    import contextlib
    import queue
    import threading

    import zenoh

    from riskgame.service import keys
    from riskgame.service.codec import decode_plan, encode_state
    from riskgame.service.planner_node import PlannerService, ServiceConfig
    from riskgame.service.zenoh_session import LivelinessWatch, free_port, make_config, put_json

    @contextlib.contextmanager
    def start(road, theta_source, config=ServiceConfig(), first_state=None):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        with zenoh.open(make_config(listen=[endpoint])) as s_planner, \
                zenoh.open(make_config(connect=[endpoint])) as client:
            with LivelinessWatch(client, keys.planner_alive_wildcard(config.world)) as alive:
                svc = PlannerService(s_planner, config, road, theta_source=theta_source)
                stop = threading.Event()
                worker = threading.Thread(target=svc.run, args=(stop,), daemon=True)
                worker.start()
                try:
                    assert alive.wait_alive(10.0, keys.planner_alive_key(config.world, config.ego))
                    plans: queue.Queue = queue.Queue()
                    def on_plan(sample):  # a plan that does not decode fails the test, not the callback
                        try:
                            plans.put(decode_plan(sample.payload.to_bytes()))
                        except Exception as exc:  # noqa: BLE001 - reported through the queue
                            plans.put(AssertionError(f"a published plan did not decode: {exc!r}"))

                    sub = client.declare_subscriber(keys.plan_key(config.world, config.ego), on_plan)
                    # BLOCK: the tests send hostile payloads of 100 KB and more; with zenoh's default
                    # (DROP) a loaded machine lost such a sample and the valid state behind it (a
                    # fresh-clone CI run: neither was counted by the service, 'no plan for step 7')
                    pub = client.declare_publisher(keys.state_key(config.world),
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
                    if first_state is not None:  # the subscription is up once a plan answers a state
                        for _ in range(100):
                            put_json(pub, None, encode_state(first_state))
                            try:
                                plans.get(timeout=0.2)
                                break
                            except queue.Empty:
                                pass
                        else:
                            raise AssertionError("the planner never answered")
                    yield {"svc": svc, "client": client, "pub": pub, "plans": plans, "worker": worker}
                    sub.undeclare()
                finally:
                    stop.set()
                    worker.join(10)
                    svc.close()

    return start
