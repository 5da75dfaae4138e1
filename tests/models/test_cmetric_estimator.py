"""One estimator online and offline: the planner's CMetric source and `riskgame cmetric` on the same frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from riskgame.models.behaviour import id_sort_key
from riskgame.models.cmetric import NOT_ENOUGH_CONTEXT
from pathlib import Path

import riskgame.models as _models
from riskgame.models.risk_map import default_risk_map, fit_risk_map, load_risk_map
from riskgame.models.scene import VehicleState, WorldState
from riskgame.models.trajectory_io import LOG_COLUMNS
from riskgame.planner.cmetric_source import CMetricTheta
from riskgame.planner.history import History
from riskgame.service.cli import main

PLANNER_MAP = Path(_models.__file__).parent / "data" / "risk_map_planner_calibration.json"  # paper definition

DT = 0.1  # [s]
HISTORY_FRAMES = 51  # the planner service's 5 s history (service/planner_node.py)


def traffic(rng, steps: int, n: int = 16, lanes: int = 3):
    """A noisy multi-lane flow with lane changers and a few fast drivers: [step] -> [VehicleState]."""
    x = rng.uniform(0, 400, n)
    v = rng.uniform(22, 32, n)
    lane = rng.integers(0, lanes, n)
    change_at = np.where(rng.random(n) < 0.4, rng.integers(5, steps - 5, n), -1)
    frames = []
    for s in range(steps):
        lane_now = np.where((change_at >= 0) & (s >= change_at), np.minimum(lane + 1, lanes - 1), lane)
        speed = v + 0.3 * np.sin(0.2 * s + np.arange(n))
        frames.append([VehicleState(id=f"{k}", role="human", x=float(x[k] + v[k] * s * DT), y=float(3.2 * lane_now[k]),
                                    speed=float(speed[k]), heading=0.0, edge="hw", lane_index=int(lane_now[k]))
                       for k in range(n)])
    return frames


def write_log(path, frames, first: int = 0):
    rows = [",".join(LOG_COLUMNS)]
    for s, vs in enumerate(frames, start=first):
        for v in vs:
            rows.append(f"{s},{s * DT:.2f},{v.id},human,{v.x},{v.y},{v.speed},0.0,0.0,{v.edge},{v.lane_index},"
                        f"{v.x},0.0,5.0,1.8,0.5")
    path.write_text("\n".join(rows) + "\n")
    return path


def driver_map(tmp_path):
    """A map fitted on driver-definition zetas (a stand-in until the calibration is rerun)."""
    z = np.linspace(3.5, 7.5, 40)
    m = fit_risk_map(z, 4.0 - 0.8 * z, {"seeds": "synthetic"}, command="test", cmetric={"definition": "driver"})
    return m, m.save(tmp_path / "driver_map.json")


@pytest.mark.parametrize("definition", ["driver", "paper"])
def test_the_service_and_riskgame_cmetric_give_the_same_class(tmp_path, rng, capsys, definition):
    frames = traffic(rng, 120)
    history = History(HISTORY_FRAMES)
    for s, vs in enumerate(frames):
        history.push(WorldState(world="w", step=s, time=s * DT, dt=DT, vehicles=tuple(vs)))
    risk_map, map_path = driver_map(tmp_path) if definition == "driver" else (load_risk_map(PLANNER_MAP), PLANNER_MAP)
    source = CMetricTheta(risk_map)  # the definition follows the map, as riskgame cmetric's default
    online = source(history, [v.id for v in frames[0]])
    # the same frames the service keeps (its last 5 s), through the command line
    kept = frames[-HISTORY_FRAMES:]
    path = write_log(tmp_path / "trajectories.csv", kept, first=len(frames) - HISTORY_FRAMES)
    assert main(["cmetric", str(path), "--json"] + (["--map", str(map_path)] if map_path else [])) == 0
    offline = json.loads(capsys.readouterr().out)
    radius = 50.0 if definition == "driver" else 20.0
    assert offline["estimator"] == {"definition": definition, "window_s": 5.0, "stride_s": 1.0, "radius_m": radius,
                                    "min_confidence": 0.5, "map_definition": definition}
    assert source.estimator["definition"] == definition and source.estimator["window_s"] == 5.0
    classes = set()
    for vid, est in online.items():
        off = offline["vehicles"][vid]
        assert est.cls == off["class"]
        assert est.theta == pytest.approx(off["theta"], abs=1e-12)
        assert est.cmetric == pytest.approx(off["cmetric"], abs=1e-12)
        classes.add(est.cls)
    assert len(classes) >= 2  # the scene is not one class for everybody


def test_too_little_context_is_neutral_and_says_so(tmp_path):
    history = History(HISTORY_FRAMES)
    for s in range(HISTORY_FRAMES):
        vs = (VehicleState("a", "human", 25.0 * s * DT, 0.0, 25.0, 0.0, edge="hw", lane_index=0),
              VehicleState("b", "human", 40.0 + 25.0 * s * DT, 3.2, 25.0, 0.0, edge="hw", lane_index=1))
        history.push(WorldState("w", s, s * DT, DT, vs))
    est = CMetricTheta(default_risk_map())(history, ["a", "b", "never"])
    assert est["a"].cls == NOT_ENOUGH_CONTEXT and est["a"].theta == 0.0 and est["a"].cmetric is not None
    assert est["never"].theta == 0.0 and "not enough history" in est["never"].cls


def test_cli_orders_numeric_ids_as_numbers_and_takes_the_definition(tmp_path, rng, capsys):
    frames = traffic(rng, 60, n=12)
    path = write_log(tmp_path / "t.csv", frames)
    assert main(["cmetric", str(path), "--json", "--definition", "paper", "--radius", "25", "--window", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["vehicles"]) == [str(k) for k in range(12)]  # 0, 1, 2, ..., 10, 11 (not 0, 1, 10, 11, 2)
    assert out["estimator"]["definition"] == "paper" and out["estimator"]["radius_m"] == 25.0
    assert out["estimator"]["window_s"] == 4.0
    assert set(out["vehicles"]["3"]["parts"]) == {"overspeeding", "overtaking", "sudden_lane_change", "weaving"}
    assert main(["cmetric", str(path), "--definition", "paper"]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0].startswith("definition paper, window 5 s")
    assert "fitted on the driver definition" in captured.err  # the shipped map's zetas are the driver definition's
    assert main(["cmetric", str(path), "--radius", "-1"]) == 2
    assert "--radius" in capsys.readouterr().err
    assert sorted(["h10", "h2", "10", "9", "a"], key=id_sort_key) == ["9", "10", "a", "h2", "h10"]


def test_a_map_names_the_definition_it_was_fitted_on(tmp_path):
    z = np.linspace(3.5, 7.5, 20)
    fitted = fit_risk_map(z, -z, {"seeds": "synthetic"}, command="test")
    assert fitted.cmetric_definition == "driver"  # the default definition, as score_log's
    assert default_risk_map().cmetric_definition == "driver"  # the population calibration
    assert CMetricTheta(default_risk_map()).params.definition == "driver"
    planner_map = load_risk_map(PLANNER_MAP)  # fitted before the driver definition existed: no field
    assert planner_map.cmetric_definition == "paper" and CMetricTheta(planner_map).params.definition == "paper"
    assert CMetricTheta(fitted).params.definition == "driver"


def test_the_online_source_logs_the_estimator_it_scores_with(caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="riskgame.planner.cmetric_source"):
        src = CMetricTheta.default()
    text = caplog.text
    assert f"definition {src.params.definition}, window 5 s, stride 1 s" in text
    assert f"risk map fitted on the {src.risk_map.cmetric_definition} definition" in text
