"""Scenario factories, geometry, the net cache and locating SUMO (no simulation runs here)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from riskgame.sumo_scenarios import SCENARIOS, ScenarioGeometry, SumoNotFoundError, make_scenario
from riskgame.sumo_scenarios.binaries import find_tool
from riskgame.sumo_scenarios.netbuild import build_net, cache_dir
from riskgame.sumo_scenarios.scenarios import DATA_DIR, NETCONVERT_OPTIONS

SOURCE_TREE = Path(__file__).resolve().parents[2]


def test_registry_lists_both_scenarios():
    assert {"merge", "highway"} <= set(SCENARIOS)
    assert "lanes" in SCENARIOS["highway"].parameters and "lanes" not in SCENARIOS["merge"].parameters


def test_unknown_names_are_rejected():
    with pytest.raises(ValueError, match="unknown scenario 'ring'"):
        make_scenario("ring")
    with pytest.raises(ValueError, match="does not take 'lanes'"):
        make_scenario("merge", lanes=3)
    with pytest.raises(ValueError, match="lanes must be 2, 3 or 4"):
        make_scenario("highway", lanes=5)
    with pytest.raises(ValueError, match=r"aggressiveness must be in \[0, 1\]"):
        make_scenario("merge", aggressiveness=1.5)


def test_merge_geometry_is_the_documented_one(tmp_path):
    sc = make_scenario("merge", 0, out_dir=tmp_path)
    g = sc.geometry
    assert isinstance(g, ScenarioGeometry)
    assert g.lane_centers_y == pytest.approx((-1.6, 1.6)) and g.lane_width == pytest.approx(3.2)
    assert (g.road_y_min, g.road_y_max) == pytest.approx((-3.2, 3.2))
    assert (g.x_min, g.x_max, g.speed_limit) == pytest.approx((0.0, 1600.0, 25.0))
    assert g.merge_x == pytest.approx(596.0) and g.ramp.acc_lane_end_x == g.merge_x
    assert g.ramp.acc_lane_y == pytest.approx(-4.8) and g.ramp.acc_lane_start_x == pytest.approx(401.48)
    assert g.ramp.start == pytest.approx((200.0, -36.8)) and g.ramp.speed_limit == pytest.approx(20.0)
    assert g.nearest_lane(-1.0) == 0 and g.nearest_lane(2.0) == 1


@pytest.mark.parametrize("lanes", [2, 3, 4])
def test_highway_lane_centres(tmp_path, lanes):
    g = make_scenario("highway", 0, lanes=lanes, out_dir=tmp_path).geometry
    expected = tuple((i - (lanes - 1) / 2) * 3.2 for i in range(lanes))
    assert g.lane_centers_y == pytest.approx(expected)
    assert (g.x_min, g.x_max, g.speed_limit, g.merge_x) == (0.0, 8000.0, 30.0, None)


def test_scenario_vehicles_roles_and_true_aggressiveness(tmp_path):
    sc = make_scenario("merge", 3, humans=4, out_dir=tmp_path)
    assert sc.ego_ids == ("ego",) and sc.human_ids == ("h0", "h1", "h2", "h3")
    agg = sc.true_aggressiveness()
    assert set(agg) == set(sc.human_ids) and all(0.0 <= a <= 1.0 for a in agg.values())
    h0 = sc.vehicle("h0")
    assert h0.route[0] == "hw_in" and h0.depart_lane == 0  # in the target lane
    assert sc.vehicle("ego").route[0] == "ramp"
    # same seed, same draw; explicit values are used as given
    assert make_scenario("merge", 3, humans=4, out_dir=tmp_path / "b").true_aggressiveness() == agg
    sc = make_scenario("highway", 0, humans=4, aggressiveness=[0.0, 0.25, 0.5, 1.0], out_dir=tmp_path / "c")
    assert sc.true_aggressiveness() == {"h0": 0.0, "h1": 0.25, "h2": 0.5, "h3": 1.0}
    assert sc.ego_ids == ()
    sc = make_scenario("highway", 0, ego_in_highway=True, out_dir=tmp_path / "d")
    assert sc.ego_ids == ("ego",) and len(sc.vehicles) == 11


def test_density_sets_the_spacing(tmp_path):
    def block_length(density):
        sc = make_scenario("highway", 0, lanes=4, humans=40, density=density, out_dir=tmp_path / str(density))
        pos = [v.depart_pos for v in sc.vehicles]
        return max(pos) - min(pos)

    assert block_length(10.0) == pytest.approx(2 * block_length(20.0), rel=0.1)  # 40 veh / 4 lanes


def test_run_dir_files_and_sumocfg(tmp_path):
    sc = make_scenario("highway", 1, lanes=3, out_dir=tmp_path)
    f = sc.files
    assert f.run_dir == tmp_path.resolve() and f.cfg.parent == f.run_dir and f.routes.parent == f.run_dir
    cfg = ET.parse(f.cfg).getroot()
    assert Path(cfg.find("input/net-file").get("value")) == f.net
    assert cfg.find("input/route-files").get("value") == f.routes.name
    assert (f.run_dir / "highway.view.xml").is_file()  # the cfg's gui-settings-file
    routes = ET.parse(f.routes).getroot()
    assert {v.get("id") for v in routes.iter("vehicle")} == {v.id for v in sc.vehicles}
    assert len(list(routes.iter("vType"))) == len(sc.human_ids) + 1  # one per human + the ego type
    assert sc.gui_command()[-2:] == ["-c", str(f.cfg)]


def test_net_is_cached_outside_the_source_tree(tmp_path):
    net = make_scenario("merge", 0, out_dir=tmp_path).files.net
    assert net.is_file() and net.parent == cache_dir() / "nets"
    assert SOURCE_TREE not in net.parents
    assert make_scenario("merge", 1, out_dir=tmp_path / "b").files.net == net  # reused


def test_editing_a_source_builds_a_new_net(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    src = tmp_path / "src"
    shutil.copytree(DATA_DIR / "highway", src)
    sources = {"--node-files": src / "highway.nod.xml", "--edge-files": src / "highway.edg.xml"}
    opts = NETCONVERT_OPTIONS + ("--default.lanenumber", "2")
    a = build_net("hw-test", sources, opts)
    assert a.parent == tmp_path / "cache" / "riskgame" / "nets"
    assert build_net("hw-test", sources, opts) == a
    edg = sources["--edge-files"]
    edg.write_text(edg.read_text().replace('speed="30.0"', 'speed="20.0"'))
    b = build_net("hw-test", sources, opts)
    assert b != a and 'speed="20.00"' in b.read_text()


def test_missing_tool_error_names_the_places_searched():
    with pytest.raises(SumoNotFoundError, match="searched .*no-such-sumo-tool"):
        find_tool("no-such-sumo-tool")


def test_import_needs_no_sumo_home():
    env = {k: v for k, v in os.environ.items() if k != "SUMO_HOME"}
    env["PATH"] = "/usr/bin:/bin"
    code = "import riskgame.sumo_scenarios as s; print(sorted(s.SCENARIOS))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "merge" in out.stdout


def test_merge_lane_ego_takes_h0s_place():
    from riskgame.sumo_scenarios import make_scenario

    sc = make_scenario("merge", 0, lane_ego="ego2", humans=3)
    roles = {v.id: v.role for v in sc.vehicles}
    assert roles["ego"] == roles["ego2"] == "ego" and "h0" not in roles
    assert set(sc.true_aggressiveness()) == {"h1", "h2"}
    with pytest.raises(ValueError, match="also a ramp ego"):
        make_scenario("merge", 0, lane_ego="ego")


def test_merge_with_a_human_on_the_ramp_and_the_ego_in_lane_0():
    """The scene the other way round: no ramp ego, the ego in h0's place, a SUMO human merging
    from the ramp's first slot (its aggressiveness follows the others'); the ramp holds two."""
    from riskgame.sumo_scenarios import make_scenario

    sc = make_scenario("merge", 3, ego_ids=[], lane_ego="ego", ramp_humans=1, humans=4, aggressiveness=[0.1, 0.2, 0.3, 0.4, 0.9])
    by_id = {v.id: v for v in sc.vehicles}
    assert sc.ego_ids == ("ego",) and by_id["ego"].route[0] == "hw_in" and by_id["ego"].depart_lane == 0
    ramp = by_id["h4"]
    assert ramp.role == "human" and ramp.route[0] == "ramp" and ramp.depart_pos == 30.0 and ramp.aggressiveness == 0.9
    assert set(sc.true_aggressiveness()) == {"h1", "h2", "h3", "h4"} and sc.params["ramp_humans"] == 1
    behind = make_scenario("merge", 3, ramp_humans=1)  # the paper's ego first on the ramp, the human 25 m behind
    assert {v.id: v.depart_pos for v in behind.vehicles if v.route[0] == "ramp"} == {"ego": 30.0, "h1": 5.0}
    with pytest.raises(ValueError, match="room for two"):
        make_scenario("merge", 0, ego_ids=["ego", "ego2"], ramp_humans=1)
    with pytest.raises(ValueError, match="none only with lane_ego"):
        make_scenario("merge", 0, ego_ids=[])
    with pytest.raises(ValueError, match="ramp_humans"):
        make_scenario("merge", 0, ramp_humans=-1)
    ahead = make_scenario("merge", 3, ramp_leaders=1, humans=2, aggressiveness=[0.1, 0.2, 0.0])
    on_ramp = {v.id: (v.depart_pos, v.aggressiveness) for v in ahead.vehicles if v.route[0] == "ramp"}
    assert on_ramp == {"ego": (30.0, None), "h2": (55.0, 0.0)} and ahead.params["ramp_leaders"] == 1
    with pytest.raises(ValueError, match="ramp_leaders"):
        make_scenario("merge", 0, ramp_leaders=3)
