"""Collision attribution, the SUMO-driven reference ego, SUMO's SSM device, FCD output and the
traci/sumo-gui front end of the bridge, against real SUMO (each run in a spawned worker)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

import sumo_workers as w
from riskgame.sumo_scenarios import BridgeConfig, CoSimulation, NoDisplayError, make_scenario, sumo_command

HW = {"ego_in_highway": True, "lanes": 2}


def test_ego_ramming_a_human_is_ego_caused_and_ssm_sees_it(sumo, tmp_path):
    """The ego planned 3 m behind h3 and 10 m/s faster: one contact, the ego SUMO's collider, attributed ego_caused in the
    counters, run.json, collisions.csv and the event; SUMO's SSM device logs the conflict with h3."""
    r = sumo.run(w.safety_job, "highway", 45, 0, str(tmp_path), w.RearEndPlanner("h3", 20), HW,
                 {"ssm": True, "track_plans": False})  # placed 3 m behind h3 at once (no tracking)
    c = r["counters"]
    assert (c["collisions"], c["collisions_ego_caused"], c["collisions_into_ego"], c["collisions_other"]) == (1, 1, 0, 0)
    assert r["run_json"]["counts"]["collisions_ego_caused"] == 1
    (row,) = r["collisions"]
    assert (row["collider"], row["victim"], row["collider_role"], row["victim_role"], row["attribution"]) == \
        ("ego", "h3", "ego", "human", "ego_caused")
    assert 21 <= row["step"] <= 25 and row["collider_speed"] > row["victim_speed"] > 10 and row["victim_speed"] > 10 and row["lane"].startswith("hw_")
    (ev,) = [e for e in r["events"] if e[1] == "collision"]
    assert ev[3].startswith("ego hit h3 (") and "ego_caused" in ev[3]
    assert r["ssm_file"]
    foes = {s["foe"]: s for s in r["ssm"] if s["ego"] == "ego"}
    assert "h3" in foes and foes["h3"]["min_ttc"] < 1.0
    s = r["safety"]
    assert s["collisions_ego_caused"] == 1 and s["ssm_conflicts"] == len(r["ssm"]) and s["min_ttc_s"] < 1.0


def test_human_running_into_the_ego_is_into_ego(sumo, tmp_path):
    """The ego placed standing 2 m ahead of h3 at speed: h3 runs into it (SUMO: h3 collider)."""
    r = sumo.run(w.safety_job, "highway", 40, 0, str(tmp_path), w.StopInFrontPlanner("h3", 20), HW,
                 {"track_plans": False})  # placed standing ahead of h3 at once
    c = r["counters"]
    assert c["collisions_into_ego"] >= 1 and c["collisions_ego_caused"] == 0
    first = r["collisions"][0]
    assert (first["collider"], first["victim"], first["attribution"]) == ("h3", "ego", "into_ego")
    assert r["safety"]["collisions_into_ego"] == c["collisions_into_ego"]
    assert not r["ssm_file"] and r["safety"]["ssm_conflicts"] is None  # the device was off


def test_reference_ego_ignores_plans_and_is_driven_by_sumo(sumo, tmp_path):
    """ego_driver='sumo': plans that would put the ego off the road change nothing; the run is
    byte-identical to the same seed without a controller, and never falls back or plans."""
    a = sumo.submit(w.safety_job, "highway", 60, 4, str(tmp_path / "a"), w.OffRoadPlanner(25.0, y=40.0), HW,
                    {"ego_driver": "sumo"})
    b = sumo.submit(w.safety_job, "highway", 60, 4, str(tmp_path / "b"), None, HW, {"ego_driver": "sumo"})
    a, b = a.result(timeout=120), b.result(timeout=120)
    assert a["trajectories"] == b["trajectories"]
    c = a["counters"]
    assert c["plans_ignored"] == 59 and c["plans_applied"] == 0 and c["fallback_steps"] == 0 and c["plans_received"] == 0
    assert all(e != "" for e in a["log"]["ego"]["edge"])  # stayed on the road
    assert a["run_json"]["bridge"]["ego_driver"] == "sumo"


@pytest.mark.parametrize("driver", ["plan", "sumo"])
def test_traci_front_end_gives_the_same_run_as_libsumo(sumo, tmp_path, driver):
    """traci (SUMO in its own process, what sumo-gui uses) and libsumo: byte-identical run logs,
    for an ego driven by plans (moveToXY: a lane change after the ramp) and by SUMO."""
    ctrl = w.MergeLaneChangePlanner(22.0, y1=-1.6) if driver == "plan" else None
    a = sumo.submit(w.safety_job, "merge", 160, 2, str(tmp_path / "lib"), ctrl, {"humans": 3}, {"ego_driver": driver})
    b = sumo.submit(w.safety_job, "merge", 160, 2, str(tmp_path / "traci"), ctrl, {"humans": 3},
                    {"ego_driver": driver, "traci": True})
    a, b = a.result(timeout=120), b.result(timeout=120)
    assert a["trajectories"] == b["trajectories"]
    assert b["run_json"]["bridge"]["backend"] == "traci" and a["run_json"]["bridge"]["backend"] == "libsumo"
    assert (a["counters"]["plans_applied"] > 50) == (driver == "plan")


def test_fcd_output_is_written(sumo, tmp_path):
    fcd = tmp_path / "fcd.xml"
    sumo.run(w.safety_job, "merge", 20, 0, str(tmp_path / "log"), None, {}, {"fcd_output": str(fcd)})
    root = ET.parse(fcd).getroot()
    steps = root.findall("timestep")
    assert root.tag == "fcd-export" and len(steps) >= 19
    assert {v.get("id") for v in steps[-1].iter("vehicle")} == {"ego", "h0"}


def test_gui_without_a_display_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    sc = make_scenario("merge", 0, out_dir=tmp_path)
    with pytest.raises(NoDisplayError, match="needs a display"):
        CoSimulation(sc, tmp_path, BridgeConfig(gui=True))


def test_sumo_command_of_the_options(tmp_path):
    sc = make_scenario("merge", 0, out_dir=tmp_path, ego_ids=("ego", "ego2"))
    args = sumo_command(sc, tmp_path, BridgeConfig(ssm=True, ssm_thresholds=(2.5, 4.0, 1.5), fcd_output="f.xml"))
    opt = {args[i]: args[i + 1] for i in range(1, len(args) - 1) if args[i].startswith("--")}
    assert opt["--device.ssm.explicit"] == "ego,ego2" and opt["--device.ssm.thresholds"] == "2.5 4 1.5"
    assert opt["--device.ssm.measures"] == "TTC DRAC PET" and opt["--device.ssm.file"] == str(tmp_path / "ssm.xml")
    assert opt["--fcd-output"] == "f.xml"
    gui = sumo_command(sc, tmp_path, BridgeConfig(gui=True))
    assert gui[0].endswith("sumo-gui") and "--start" in gui and "--quit-on-end" in gui
    with pytest.raises(ValueError, match="log_dir"):
        sumo_command(sc, None, BridgeConfig(ssm=True))
    for bad in ({"ego_driver": "human"}, {"ssm_thresholds": (1.0, -1.0, 1.0)}, {"ssm_range_m": 0.0}):
        with pytest.raises(ValueError):
            BridgeConfig(**bad)
    assert math.isfinite(BridgeConfig().ssm_range_m)
