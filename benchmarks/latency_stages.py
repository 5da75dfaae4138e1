"""Where the state -> plan latency over Zenoh goes, stage by stage, in the real closed loop of
``benchmarks.bench_loop`` (``riskgame serve`` and ``riskgame sim highway`` as two processes, SUMO
through libsumo, Zenoh on loopback, lock-step).

Each process runs the real command with timers wrapped around the module-level names of its
path (this benchmark's processes only; nothing is changed for a normal run). Every stamp is
``time.perf_counter()`` (CLOCK_MONOTONIC: one clock for both processes of this machine), so the
stages of one step line up across the two processes:

* bridge: ``encode_state`` (the state's encoding),
* ``state_transport``: from the start of the bridge's zenoh put to the planner's callback
  starting to decode it (the put call itself, ``put_state``, overlaps the planner's stages and
  is shown apart),
* planner: ``decode_state`` (envelope, types, ids, plausibility), ``admit`` (the service's
  checks, hand-over), ``wake`` (the planning thread taking the state), ``check_history`` (the
  loop's own plausibility check, history, up to the estimates), ``estimates`` (the humans'
  thetas), ``plan_step`` (``planner.core.plan_step``: game build, solve, shield: the plan
  itself), ``encode_plan``, ``plan_for_other`` (the rest of ``plan_for``: counters, EgoPlan,
  the outcome freed unless kept), ``publish_other`` (``EgoEndpoint.publish`` up to the put),
* ``plan_transport``: from the start of the planner's put to the bridge's callback starting to
  decode it (``put_plan``: the put call, apart),
* bridge: ``decode_plan``, ``on_plan`` (the bridge's checks and the latency stamp).

Shown apart (not in the sum): the put calls (``put_state``, ``put_plan``), the previous plan's
``PlannerLoop.finish`` (``finish``: the warm start's bound refresh, after the plan is out) and
how much of it was still running when this step's state was sent (``finish_overlap``: the
planning thread takes the state only after it, so this shows up in ``wake`` and around it).

Every garbage collection in both processes is timed too (count, total, largest, by generation).

The stages add up to the bridge's latency (``total``: from before the state's encoding to the end
of the plan's handling, as the bridge's own ``plan_latency_ms`` measures it up to its stamp).

Run: ``python -m benchmarks.latency_stages [--humans 3 6] [--steps 200]``; prints the median and
p99 of each stage and of their sum; writes ``benchmarks/results/latency_stages.json``. With
``--before DIR [--rounds R]`` (a tree as for ``benchmarks.before_after``), that tree and this one
are run alternately and the stages printed side by side; writes
``benchmarks/results/latency_stages_before_after.json``.
"""

from __future__ import annotations

import argparse
import atexit
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from riskgame.service.zenoh_session import free_port

RESULTS = Path(__file__).resolve().parent / "results" / "latency_stages.json"
STAGES = ("encode_state", "state_transport", "decode_state", "admit", "wake", "check_history", "estimates",
          "plan_step", "encode_plan", "plan_for_other", "publish_other", "plan_transport", "decode_plan", "on_plan")
INFO = ("put_state", "put_plan", "finish", "finish_overlap")  # not in the sum (see the module's docstring)

_STAMPS: list[tuple[str, int, float]] = []  # (event, step, perf_counter)


def _stamp(event: str, step: int) -> None:
    _STAMPS.append((event, step, time.perf_counter()))


def _dump_at_exit(path: str) -> None:
    atexit.register(lambda: Path(path).write_text(json.dumps(_STAMPS)))


def _time_collections() -> None:
    """Stamp every garbage collection (``gc0`` / ``gc1``, the generation as the step)."""
    def on_gc(phase, info):
        _stamp("gc0" if phase == "start" else "gc1", info["generation"])
    gc.callbacks.append(on_gc)


def gc_summary(stamps: list, start: float | None = None) -> dict:
    """Collections after ``start`` (perf_counter) by generation: count, total and largest [ms]."""
    out: dict[str, dict] = {}
    t0 = None
    for event, gen, t in stamps:
        if event == "gc0":
            t0 = t
        elif event == "gc1" and t0 is not None and (start is None or t0 >= start):
            g = out.setdefault(str(gen), {"count": 0, "total_ms": 0.0, "max_ms": 0.0})
            g["count"] += 1
            g["total_ms"] += 1e3 * (t - t0)
            g["max_ms"] = max(g["max_ms"], 1e3 * (t - t0))
    return out


def _instrument_planner() -> None:
    """Timers on the planner process's path (``service.planner_node``, ``planner.loop``)."""
    from riskgame.planner import loop as loop_mod
    from riskgame.service import planner_node as pn

    decode = pn.decode_state

    def decode_state(payload, limits=None):
        t0 = time.perf_counter()
        state = decode(payload, limits=limits)
        _STAMPS.append(("p_decode0", state.step, t0))
        _stamp("p_decode1", state.step)
        return state
    pn.decode_state = decode_state

    on_state = pn.PlannerService._on_state

    def _on_state(self, state, sample):
        on_state(self, state, sample)
        _stamp("p_admitted", state.step)
    pn.PlannerService._on_state = _on_state

    plan_for = pn.plan_for

    def timed_plan_for(loop, world, state, *a, **k):
        _stamp("p_plan0", state.step)
        out = plan_for(loop, world, state, *a, **k)
        _stamp("p_plan1", state.step)
        return out
    pn.plan_for = timed_plan_for

    for mod, name, before, after in ((loop_mod.PlannerLoop, "finish", "p_fin0", "p_fin1"),
                                     (loop_mod, "estimate_each", "p_est0", "p_est1"),
                                     (loop_mod, "plan_step", "p_ps0", "p_ps1"),
                                     (pn, "encode_plan", "p_enc0", "p_enc1")):
        fn = getattr(mod, name)

        def timed(*a, _fn=fn, _b=before, _e=after, **k):
            _stamp(_b, -1)
            out = _fn(*a, **k)
            _stamp(_e, -1)
            return out
        setattr(mod, name, timed)

    put = pn.put_json

    def put_json(target, key, payload):
        _stamp("p_put0", -1)
        put(target, key, payload)
        _stamp("p_put1", -1)
    pn.put_json = put_json


def _instrument_bridge() -> None:
    """Timers on the bridge process's path (``service.bridge_node``)."""
    from riskgame.service import bridge_node as bn

    publish = bn.publish_state

    def publish_state(publisher, ws):
        _stamp("b_pub0", ws.step)
        publish(publisher, ws)
        _stamp("b_pub1", ws.step)
    bn.publish_state = publish_state

    encode = bn.encode_state

    def encode_state(ws, **k):
        out = encode(ws, **k)
        _stamp("b_enc1", ws.step)
        return out
    bn.encode_state = encode_state

    decode = bn.decode_plan

    def decode_plan(payload):
        t0 = time.perf_counter()
        plan = decode(payload)
        _STAMPS.append(("b_dec0", plan.step, t0))
        _stamp("b_dec1", plan.step)
        return plan
    bn.decode_plan = decode_plan

    on_plan = bn.BridgeNode._on_plan

    def _on_plan(self, plan, sample):
        on_plan(self, plan, sample)
        _stamp("b_done", plan.step)
    bn.BridgeNode._on_plan = _on_plan


def _steps(stamps: list, step_events: tuple[str, ...]) -> dict[int, dict[str, float]]:
    """The stamps by step; events stamped without a step (-1) take the step of the last
    ``step_events`` stamp before them (the planner plans one state at a time)."""
    out: dict[int, dict[str, float]] = {}
    current = None
    for event, step, t in sorted(stamps, key=lambda s: s[2]):
        if step >= 0:
            if event in step_events:
                current = step
            out.setdefault(step, {})[event] = t
        elif current is not None:
            out.setdefault(current, {}).setdefault(event, t)  # the first of the step (one encode, one put)
    return out


def stage_table(bridge: list, planner: list) -> dict[str, list[float]]:
    """Per step (those with every stamp): each stage's duration [ms]."""
    b = _steps([s for s in bridge if not s[0].startswith("gc")], ())
    p = _steps([s for s in planner if not s[0].startswith("gc")], ("p_plan0",))
    rows: dict[str, list[float]] = {s: [] for s in (*STAGES, "total", "bridge_latency", *INFO)}
    for step, bs in sorted(b.items()):
        ps = p.get(step, {})
        need_b = ("b_pub0", "b_enc1", "b_pub1", "b_dec0", "b_dec1", "b_done")
        need_p = ("p_decode0", "p_decode1", "p_admitted", "p_plan0", "p_est0", "p_est1", "p_ps0", "p_ps1", "p_enc0",
                  "p_enc1", "p_plan1", "p_put0", "p_put1")
        if not all(k in bs for k in need_b) or not all(k in ps for k in need_p):
            continue
        d = {"encode_state": bs["b_enc1"] - bs["b_pub0"],
             "state_transport": ps["p_decode0"] - bs["b_enc1"], "decode_state": ps["p_decode1"] - ps["p_decode0"],
             "admit": ps["p_admitted"] - ps["p_decode1"], "wake": ps["p_plan0"] - ps["p_admitted"],
             "check_history": ps["p_est0"] - ps["p_plan0"], "estimates": ps["p_est1"] - ps["p_est0"],
             "plan_step": ps["p_ps1"] - ps["p_ps0"],
             "encode_plan": ps["p_enc1"] - ps["p_enc0"],
             "plan_for_other": (ps["p_ps0"] - ps["p_est1"]) + (ps["p_enc0"] - ps["p_ps1"]) + (ps["p_plan1"] - ps["p_enc1"]),
             "publish_other": ps["p_put0"] - ps["p_plan1"], "plan_transport": bs["b_dec0"] - ps["p_put0"],
             "decode_plan": bs["b_dec1"] - bs["b_dec0"], "on_plan": bs["b_done"] - bs["b_dec1"]}
        if ps["p_admitted"] > ps["p_plan0"]:  # the planning thread took the state before the callback returned
            d["wake"], d["admit"] = 0.0, ps["p_plan0"] - ps["p_decode1"]
        for s, v in d.items():
            rows[s].append(1e3 * v)
        rows["total"].append(1e3 * sum(d.values()))
        rows["put_state"].append(1e3 * (bs["b_pub1"] - bs["b_enc1"]))
        rows["put_plan"].append(1e3 * (ps["p_put1"] - ps["p_put0"]))
        prev = p.get(step - 1, {})
        if "p_fin0" in prev and "p_fin1" in prev:
            rows["finish"].append(1e3 * (prev["p_fin1"] - prev["p_fin0"]))
            rows["finish_overlap"].append(1e3 * max(0.0, prev["p_fin1"] - bs["b_enc1"]))
        rows["bridge_latency"].append(1e3 * (bs["b_done"] - bs["b_pub0"]))
    return rows


def summarize(rows: dict[str, list[float]]) -> dict:
    return {s: {"median": float(np.median(v)), "mean": float(np.mean(v)), "p99": float(np.percentile(v, 99))}
            for s, v in rows.items() if v}


def run_case(humans: int, steps: int, env: dict | None = None, cwd: str | None = None) -> dict:
    """One instrumented lock-step run (the processes and arguments of ``bench_loop.latency_case``)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    load = os.getloadavg()[0]
    me = [sys.executable, "-m", "benchmarks.latency_stages"]
    with tempfile.TemporaryDirectory() as tmp:
        pf, bf = Path(tmp) / "planner.json", Path(tmp) / "bridge.json"
        planner = subprocess.Popen(me + ["--role", "planner", "--stamps", str(pf), "--", "serve", "--listen", endpoint,
                                         "--scenario", "highway", "--lanes", "3", "--max-humans", str(humans),
                                         "--radius", "150", "--theta-human", "0.5"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
        try:
            subprocess.run(me + ["--role", "bridge", "--stamps", str(bf), "--", "sim", "highway", "--connect",
                                 endpoint, "--steps", str(steps), "--log", tmp, "--wait-planners", "120",
                                 "--param", "ego_in_highway=true", "--param", "lanes=3"],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
        finally:
            planner.send_signal(signal.SIGTERM)
            planner.wait(timeout=30)
        bs, ps = json.loads(bf.read_text()), json.loads(pf.read_text())
        rows = stage_table(bs, ps)
    for v in rows.values():
        del v[:5]  # the first steps: kernels, caches, the first plan's longer wait
    first = min((t for e, _, t in bs if e == "b_pub0"), default=None)  # collections once the loop runs
    return {"humans": humans, "steps": steps, "load_1min_before": load, "measured_steps": len(rows["total"]),
            "stages": summarize(rows), "gc_bridge": gc_summary(bs, first), "gc_planner": gc_summary(ps, first)}


def print_case(r: dict) -> None:
    s = r["stages"]
    print(f"{r['humans']} humans, {r['measured_steps']} steps, load {r['load_1min_before']:.2f}: "
          f"bridge latency p50 {s['bridge_latency']['median']:.2f} p99 {s['bridge_latency']['p99']:.2f} ms")
    print(f"  {'stage':>15} {'p50 ms':>7} {'mean ms':>7} {'p99 ms':>7}")
    for st in (*STAGES, "total", *INFO):
        print(f"  {st:>15} {s[st]['median']:7.3f} {s[st]['mean']:7.3f} {s[st]['p99']:7.3f}")
    for q in ("median", "mean"):
        print(f"  outside plan_step ({q}s of the stages): {sum(s[st][q] for st in STAGES if st != 'plan_step'):.3f} ms")
    for who in ("bridge", "planner"):
        gcs = ", ".join(f"gen {g}: {v['count']} x, {v['total_ms']:.1f} ms, largest {v['max_ms']:.2f} ms"
                        for g, v in sorted(r[f"gc_{who}"].items()))
        print(f"  garbage collections in the {who} during the run: {gcs or 'none'}")


def compare(before: str, humans: list[int], steps: int, rounds: int) -> list:
    """Each scene run with the ``before`` tree and this one alternately (the order swapped each
    time, so that the machine's load hits both alike), ``rounds`` times; prints the stages side by
    side (median and p99 of each, before -> after)."""
    from benchmarks.before_after import HERE, _env

    out = []
    with tempfile.TemporaryDirectory(prefix="riskgame-stages-") as tmp:
        bench = Path(tmp) / "bench"
        shutil.copytree(HERE, bench / "benchmarks", ignore=shutil.ignore_patterns("results", "__pycache__"))
        trees = {"before": _env([str(Path(before).resolve()), str(bench)]), "after": _env([str(bench)])}
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        i = 0
        for rnd in range(rounds):
            for k in humans:
                order = ("before", "after") if i % 2 == 0 else ("after", "before")
                i += 1
                row = {"humans": k, "round": rnd}
                for which in order:
                    row[which] = run_case(k, steps, env=trees[which], cwd=str(run_dir))
                out.append(row)
                print_pair(row)
    return out


def print_pair(row: dict) -> None:
    b, a = row["before"]["stages"], row["after"]["stages"]
    print(f"{row['humans']} humans (round {row['round']}), {row['before']['measured_steps']} / "
          f"{row['after']['measured_steps']} steps, load {row['before']['load_1min_before']:.2f} / "
          f"{row['after']['load_1min_before']:.2f} (before / after)")
    print(f"  {'stage [ms]':>15} {'p50 before':>10} {'p50 after':>9} {'p99 before':>10} {'p99 after':>9} "
          f"{'mean before':>11} {'mean after':>10}")
    for st in ("bridge_latency", *STAGES, "total", *INFO):
        print(f"  {st:>15} {b[st]['median']:10.3f} {a[st]['median']:9.3f} {b[st]['p99']:10.3f} {a[st]['p99']:9.3f} "
              f"{b[st]['mean']:11.3f} {a[st]['mean']:10.3f}")
    for q in ("median", "mean"):
        ob = sum(b[st][q] for st in STAGES if st != "plan_step")
        oa = sum(a[st][q] for st in STAGES if st != "plan_step")
        print(f"  outside plan_step ({q}s of the stages): {ob:.3f} -> {oa:.3f} ms")
    for who in ("bridge", "planner"):
        for which in ("before", "after"):
            gcs = ", ".join(f"gen {g}: {v['count']} x, {v['total_ms']:.1f} ms, largest {v['max_ms']:.2f} ms"
                            for g, v in sorted(row[which][f"gc_{who}"].items()))
            print(f"  garbage collections, {who}, {which}: {gcs or 'none'}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="latency_stages")
    ap.add_argument("--humans", type=int, nargs="+", default=[3, 6])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--before", metavar="DIR", help="also a tree of the 'before' riskgame package (as for "
                                                    "benchmarks.before_after), run alternately with this one")
    ap.add_argument("--rounds", type=int, default=1, help="with --before: runs per tree and scene (alternating)")
    ap.add_argument("--role", choices=("planner", "bridge"), help=argparse.SUPPRESS)  # internal: one process
    ap.add_argument("--stamps", help=argparse.SUPPRESS)
    ap.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role:
        _dump_at_exit(args.stamps)
        _time_collections()
        (_instrument_planner if args.role == "planner" else _instrument_bridge)()
        from riskgame.service.cli import main as cli

        rest = args.rest[1:] if args.rest[:1] == ["--"] else args.rest
        sys.exit(cli(rest))
    out = {"load_before": os.getloadavg(), "cpu_count": os.cpu_count(), "cases": []}
    if args.before:
        out["before"] = str(Path(args.before).resolve())
        out["rounds"] = compare(args.before, args.humans, args.steps, args.rounds)
    else:
        for k in args.humans:
            r = run_case(k, args.steps)
            out["cases"].append(r)
            print_case(r)
    out["load_after"] = os.getloadavg()
    print(f"machine load (1 min) {out['load_before'][0]:.2f} before, {out['load_after'][0]:.2f} after, "
          f"{os.cpu_count()} cores")
    path = RESULTS.with_name("latency_stages_before_after.json") if args.before else RESULTS
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
