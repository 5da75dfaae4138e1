"""Bridge throughput: steps/s of ``highway`` with 11 and 100 vehicles, and the bridge's cost
relative to SUMO's own step time.

Variants, each on the same scenario, seed and SUMO options (step 0.1 s, SUMO drives every
vehicle, so only the bridge's reading, logging and publishing costs differ):

* ``plain``              libsumo.simulationStep() alone (SUMO's own step time);
* ``bridge``             CoSimulation.step(): subscriptions + WorldState building, no files;
* ``bridge+csv``         the same plus the run log (trajectories.csv, events.csv, run.json);
* ``bridge+csv+publish`` the same plus the bridge node's per-step send
  (:func:`riskgame.service.bridge_node.publish_state`: ``encode_state`` + put) on a real Zenoh
  peer session listening on ``tcp/127.0.0.1:<free port>``, with a second session connected to
  it whose subscriber receives and counts every sample (``received`` in the table);
* ``bridge+csv+custom``  ``bridge+csv`` plus a caller's ``publish(world_state)``, if given.

``codec`` rows (``--codec-states K``, default 300): the messages alone, on ``K`` states of the
same run: ``encode_state`` (the bridge's send, with its check) and ``decode_state`` (the planner
service's receive, form only and with its road's plausibility bounds), CPU microseconds per message.

``ratio`` is the bridge's cost over SUMO's: ``(ms/step - plain ms/step) / plain ms/step``
(the co-simulation issue's target: under 0.20), from wall-clock time; ``cpu ratio`` the same
from the stepping thread's CPU time (``time.thread_time``), which other load on the machine
disturbs less. Zenoh's own I/O threads and the subscriber are not in the CPU figure.

Run: ``python -m benchmarks.bench_bridge [--steps N] [--repeats R] [--no-zenoh] [--codec-states K]``; prints a
table and writes ``benchmarks/results/bridge.json``. The variants run interleaved, ``R`` rounds
of all of them, and the median per variant is reported.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from riskgame.models.scene import WorldState
from riskgame.sumo_scenarios import CoSimulation, make_scenario
from riskgame.sumo_scenarios.bridge import BridgeConfig, _libsumo, sumo_command

RESULTS = Path(__file__).resolve().parent / "results" / "bridge.json"
DELIVERY_TIMEOUT_S = 10.0  # [s] for the subscriber to receive the last sample of a run


def _plain(scenario, steps: int) -> tuple[float, float]:
    """(wall, CPU) seconds for ``steps`` bare libsumo steps with the bridge's SUMO options."""
    ls = _libsumo()
    with tempfile.TemporaryDirectory() as tmp:
        # the same command line the bridge uses (its log files included), without the bridge
        ls.start(sumo_command(scenario, Path(tmp), BridgeConfig()))
        try:
            t0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(steps):
                ls.simulationStep()
            return time.perf_counter() - t0, time.thread_time() - c0
        finally:
            ls.close()


def _bridge(scenario, steps: int, log: bool, publish: Callable[[WorldState], None] | None) -> tuple[float, float]:
    """(wall, CPU) seconds for ``steps`` bridge steps (and ``publish`` of each state)."""
    with tempfile.TemporaryDirectory() as tmp:
        with CoSimulation(scenario, Path(tmp) / "log" if log else None) as sim:
            t0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(steps):
                ws = sim.step()
                if publish is not None:
                    publish(ws)
            return time.perf_counter() - t0, time.thread_time() - c0


def _codec(scenario, states: int, repeats: int) -> dict[str, float]:
    """[us] per message of ``encode_state`` / ``decode_state`` over ``states`` states of a bridge run:
    the thread's CPU time (``time.thread_time``), best of ``repeats`` passes (the codec's cost, as
    far as possible without the machine's other load)."""
    from riskgame.planner.plausibility import StateLimits
    from riskgame.service.codec import decode_state, encode_state

    with tempfile.TemporaryDirectory() as tmp:
        with CoSimulation(scenario, Path(tmp) / "log") as sim:
            world_states = [sim.step() for _ in range(states)]
    limits = StateLimits()
    payloads = [encode_state(ws) for ws in world_states]
    assert all(decode_state(p) == ws for p, ws in zip(payloads, world_states))
    best = {"encode_state": math.inf, "decode_state": math.inf, "decode_state+limits": math.inf}
    for _ in range(repeats):
        t0 = time.thread_time()
        for ws in world_states:
            encode_state(ws)
        t1 = time.thread_time()
        for p in payloads:
            decode_state(p)
        t2 = time.thread_time()
        for p in payloads:
            decode_state(p, limits)
        t3 = time.thread_time()
        for name, dt in (("encode_state", t1 - t0), ("decode_state", t2 - t1), ("decode_state+limits", t3 - t2)):
            best[name] = min(best[name], 1e6 * dt / states)
    mean_vehicles = statistics.mean(len(ws.vehicles) for ws in world_states)
    return {**{k: round(v, 2) for k, v in best.items()}, "mean_vehicles": round(mean_vehicles, 1),
            "mean_bytes": round(statistics.mean(map(len, payloads)))}


class ZenohLoopback:
    """A publisher session and a subscriber session on loopback TCP, the bridge's state key.

    ``publish(ws)`` is the bridge node's send; ``received`` counts the samples the subscriber
    got since :meth:`reset`. Close with :meth:`close` (or use as a context manager).
    """

    def __init__(self, world: str = "bench"):
        import zenoh

        from riskgame.service import keys
        from riskgame.service.bridge_node import publish_state
        from riskgame.service.zenoh_session import declare_json_publisher, free_port, make_config, \
            wait_for_subscribers

        endpoint = f"tcp/127.0.0.1:{free_port()}"
        key = keys.state_key(world)
        self._pub_session = zenoh.open(make_config("peer", listen=[endpoint]))
        self._sub_session = zenoh.open(make_config("peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"]))
        self._cond = threading.Condition()
        self.received = 0
        self._sub = self._sub_session.declare_subscriber(key, self._on_sample)
        self._publisher = declare_json_publisher(self._pub_session, key)
        if not wait_for_subscribers(self._publisher, 10.0):
            self.close()
            raise RuntimeError(f"no subscriber matched {key} on {endpoint} within 10 s")
        self.endpoint = endpoint
        publisher = self._publisher
        self.publish: Callable[[WorldState], None] = lambda ws: publish_state(publisher, ws)

    def _on_sample(self, sample) -> None:
        with self._cond:
            self.received += 1
            self._cond.notify_all()

    def reset(self) -> None:
        with self._cond:
            self.received = 0

    def wait_received(self, n: int, timeout: float = DELIVERY_TIMEOUT_S, quiet: float = 1.0) -> int:
        """Wait until ``n`` samples arrived, none came for ``quiet`` [s] (some were dropped:
        the bridge's publisher drops under congestion) or ``timeout`` [s] passed; the count."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.received < n and time.monotonic() < deadline:
                seen = self.received
                if not self._cond.wait_for(lambda: self.received > seen, min(quiet, deadline - time.monotonic())):
                    break
            return self.received

    def close(self) -> None:
        for entity in (getattr(self, "_publisher", None), getattr(self, "_sub", None)):
            if entity is not None:
                entity.undeclare()
        self._sub_session.close()
        self._pub_session.close()

    def __enter__(self) -> ZenohLoopback:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_benchmark(
    vehicle_counts: tuple[int, ...] = (11, 100),
    steps: int = 1000,
    repeats: int = 3,
    publish: Callable[[WorldState], None] | None = None,
    zenoh: bool = True,
    codec_states: int = 300,
) -> dict:
    """Measure every variant for each vehicle count; returns the JSON-able result."""
    rows = []
    codec_rows = []
    loop = ZenohLoopback() if zenoh else None
    try:
        for n in vehicle_counts:
            scenario = make_scenario("highway", 0, lanes=4, humans=n, density=20.0)
            variants: dict[str, Callable[[], tuple[float, float]]] = {
                "plain": lambda: _plain(scenario, steps),
                "bridge": lambda: _bridge(scenario, steps, False, None),
                "bridge+csv": lambda: _bridge(scenario, steps, True, None),
            }
            if loop is not None:
                variants["bridge+csv+publish"] = lambda: _bridge(scenario, steps, True, loop.publish)
            if publish is not None:
                variants["bridge+csv+custom"] = lambda: _bridge(scenario, steps, True, publish)
            times: dict[str, list[tuple[float, float]]] = {name: [] for name in variants}
            received: list[int] = []
            for _ in range(repeats):  # interleaved rounds: drift hits every variant alike
                for name, fn in variants.items():
                    if name == "bridge+csv+publish":
                        loop.reset()
                    times[name].append(fn())
                    if name == "bridge+csv+publish":
                        received.append(loop.wait_received(steps))
            for name, ts in times.items():
                t = statistics.median(w for w, _ in ts)
                cpu = statistics.median(c for _, c in ts)
                row = {"vehicles": n, "variant": name, "steps": steps, "seconds": round(t, 4),
                       "steps_per_s": round(steps / t, 1), "ms_per_step": round(1000 * t / steps, 4),
                       "cpu_ms_per_step": round(1000 * cpu / steps, 4)}  # fmt: skip
                if name == "bridge+csv+publish":
                    row["received"] = min(received)  # samples the subscriber got, worst run
                rows.append(row)
            if codec_states > 0:
                codec_rows.append({"vehicles": n, "states": codec_states,
                                   **_codec(scenario, codec_states, repeats)})
    finally:
        if loop is not None:
            loop.close()
    base = {r["vehicles"]: r["ms_per_step"] for r in rows if r["variant"] == "plain"}
    base_cpu = {r["vehicles"]: r["cpu_ms_per_step"] for r in rows if r["variant"] == "plain"}
    for r in rows:
        r["overhead_ms_per_step"] = round(r["ms_per_step"] - base[r["vehicles"]], 4)
        r["ratio"] = round(r["overhead_ms_per_step"] / base[r["vehicles"]], 3)
        r["cpu_overhead_ms_per_step"] = round(r["cpu_ms_per_step"] - base_cpu[r["vehicles"]], 4)
        r["cpu_ratio"] = round(r["cpu_overhead_ms_per_step"] / base_cpu[r["vehicles"]], 3)
    return {
        "benchmark": "bridge",
        "scenario": "highway, 4 lanes, density 20 veh/km/lane, step 0.1 s",
        "ratio": "bridge overhead / SUMO's own step time (plain), wall clock; target < 0.20",
        "cpu_ratio": "the same from the stepping thread's CPU time (less sensitive to other load on the machine)",
        "repeats": repeats,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "rows": rows,
        "codec": "[us] CPU time per message over the states of one bridge run, best of the repeats",
        "codec_rows": codec_rows,
    }


def print_table(result: dict) -> None:
    print(f"{'vehicles':>8}  {'variant':<20} {'steps/s':>10} {'ms/step':>9} {'+ms/step':>9} {'ratio':>7}"
          f" {'cpu ms':>9} {'+cpu ms':>9} {'cpu ratio':>9} {'received':>9}")
    for r in result["rows"]:
        got = f"{r['received']}/{r['steps']}" if "received" in r else ""
        print(f"{r['vehicles']:>8}  {r['variant']:<20} {r['steps_per_s']:>10.1f} {r['ms_per_step']:>9.4f} "
              f"{r['overhead_ms_per_step']:>9.4f} {r['ratio']:>7.3f} {r['cpu_ms_per_step']:>9.4f} "
              f"{r['cpu_overhead_ms_per_step']:>9.4f} {r['cpu_ratio']:>9.3f} {got:>9}")
    if result.get("codec_rows"):
        print(f"\n{'vehicles':>8}  {'mean veh':>8} {'bytes':>8} {'encode us':>10} {'decode us':>10} {'+limits us':>10}")
        for r in result["codec_rows"]:
            print(f"{r['vehicles']:>8}  {r['mean_vehicles']:>8.1f} {r['mean_bytes']:>8} {r['encode_state']:>10.2f} "
                  f"{r['decode_state']:>10.2f} {r['decode_state+limits']:>10.2f}")


def main(argv: list[str] | None = None, publish: Callable[[WorldState], None] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="steps per measurement (0.1 s each)")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds of all variants (median reported)")
    parser.add_argument("--vehicles", type=int, nargs="+", default=[11, 100], help="humans in the highway")
    parser.add_argument("--no-zenoh", action="store_true", help="skip the bridge+csv+publish variant")
    parser.add_argument("--codec-states", type=int, default=300,
                        help="states of the codec-only rows (encode_state, decode_state); 0: none")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON result file")
    args = parser.parse_args(argv)
    result = run_benchmark(tuple(args.vehicles), steps=args.steps, repeats=args.repeats, publish=publish,
                           zenoh=not args.no_zenoh, codec_states=args.codec_states)
    print_table(result)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
