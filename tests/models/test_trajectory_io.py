"""Readers: the co-simulation log, SUMO FCD and NGSIM, on small files; malformed files; score_file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from riskgame.models.behaviour import score_file
from riskgame.models.cmetric import STYLES, CMetricParams
from riskgame.models.trajectory_io import (FEET, LOG_COLUMNS, TrajectoryFormatError, read_fcd, read_log, read_ngsim,
                                           read_trajectories)

HEADER = ",".join(LOG_COLUMNS)


def log_row(step, vid, x, y, speed, lane, edge="main1", role="human", dt=0.1):
    return (f"{step},{step * dt:.2f},{vid},{role},{x},{y},{speed},0.0,0.0,{edge},{lane},{x},0.0,5.0,1.8,"
            f"{'' if role == 'ego' else 0.5}")


def write_log(path, rows):
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    return path


def highway_rows(steps=80):
    rows = []
    for s in range(steps):
        t = s * 0.1
        rows.append(log_row(s, "ego", 25.0 * t, -1.6, 25.0, 0, role="ego"))
        rows.append(log_row(s, "h1", 10.0 + 25.0 * t, -1.6, 25.0, 0))
        rows.append(log_row(s, "h2", -20.0 + 32.0 * t, 1.6, 32.0, 1))
    return rows


# --------------------------------------------------------------------------------------------------
# co-simulation log


def test_read_log(tmp_path):
    log = read_log(write_log(tmp_path / "trajectories.csv", highway_rows(20)))
    assert log.ids == ("ego", "h1", "h2") and log.n_rows == 60 and log.dt == pytest.approx(0.1)
    w = log.to_window()
    assert w.xy.shape == (20, 3, 2) and w.frames.tolist() == list(range(20))
    assert w.xy[10, 2].tolist() == pytest.approx([-20.0 + 32.0, 1.6])
    assert w.speed[0].tolist() == [25.0, 25.0, 32.0] and w.lane[0].tolist() == [0, 0, 1]
    assert len(set(w.road[0].tolist())) == 1 and w.road[0, 0] >= 0


def test_read_log_columns_in_any_order_and_empty_lane(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("id,step,time,x,y,speed,lane_index\na,0,0.0,1,2,3,\na,1,0.1,2,2,3,1\n")
    w = read_log(p).to_window()
    assert w.lane[:, 0].tolist() == [-1, 1] and w.road[0, 0] == -1


@pytest.mark.parametrize("text, line, message", [
    ("", 1, "empty file"),
    ("step,time,id,x,y\n", 1, "lacks column.*speed.*lane_index"),
    (HEADER + "\n" + log_row(0, "a", 1.0, 2.0, 3.0, 0) + "\n" + log_row(1, "a", "abc", 2.0, 3.0, 0) + "\n", 3,
     "column 'x': cannot parse 'abc' as a number"),
    (HEADER + "\n" + log_row(0, "a", 1.0, 2.0, 3.0, 0)[:-8] + "\n", 2, "expected 16 fields, found 14"),
    (HEADER + "\n" + log_row(0, "a", 1.0, 2.0, "nan", 0) + "\n", 2, "column 'speed': 'nan' is not a finite"),
    (HEADER + "\n" + log_row(0, "a", 1.0, 2.0, 3.0, "1.5") + "\n", 2, "column 'lane_index': '1.5' is not an integer"),
    (HEADER + "\n" + log_row(0, "a", 1.0, 2.0, 3.0, 0) + "\n" + log_row(0, "a", 9.0, 2.0, 3.0, 0) + "\n", 3,
     "second, different row for step 0 and id 'a' \\(first at line 2\\)"),
])
def test_read_log_malformed(tmp_path, text, line, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(TrajectoryFormatError, match=message) as exc:
        read_log(p)
    assert exc.value.line == line
    assert str(exc.value).startswith(f"{p}:{line}: ") and "\n" not in str(exc.value)


def test_read_log_keeps_a_repeated_row_once(tmp_path):
    row = log_row(0, "a", 1.0, 2.0, 3.0, 0)
    assert read_log(write_log(tmp_path / "t.csv", [row, row])).n_rows == 1


# --------------------------------------------------------------------------------------------------
# SUMO FCD

FCD = """<?xml version="1.0" encoding="UTF-8"?>
<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">
    <timestep time="0.00">
        <vehicle id="h0" x="10.00" y="-1.60" angle="90.00" type="human" speed="25.00" pos="10.00" lane="main1_0" slope="0.00"/>
        <vehicle id="h1" x="30.00" y="1.60" angle="90.00" type="human" speed="30.00" pos="30.00" lane="main1_1" slope="0.00"/>
        <person id="p0" x="0" y="0" angle="0" speed="1" pos="0" edge="side" slope="0"/>
    </timestep>
    <timestep time="0.10">
        <vehicle id="h0" x="12.50" y="-1.60" angle="90.00" type="human" speed="25.00" pos="12.50" lane="main1_0" slope="0.00"/>
        <vehicle id="h1" x="33.00" y="1.60" angle="90.00" type="human" speed="30.00" pos="0.50" lane=":J1_0_1" slope="0.00"/>
    </timestep>
    <timestep time="0.20">
        <vehicle id="h1" x="36.00" y="1.60" angle="90.00" type="human" speed="30.00" pos="3.50" lane="main2_0" slope="0.00"/>
    </timestep>
</fcd-export>
"""


def test_read_fcd(tmp_path):
    p = tmp_path / "fcd.xml"
    p.write_text(FCD)
    log = read_fcd(p)
    assert log.ids == ("h0", "h1") and log.dt == pytest.approx(0.1)
    w = log.to_window()
    assert w.frames.tolist() == [0, 1, 2]
    assert np.isnan(w.xy[2, 0]).all()  # h0 gone at 0.2 s
    assert w.xy[1, 1].tolist() == [33.0, 1.6] and w.speed[:, 1].tolist() == [30.0, 30.0, 30.0]
    assert w.lane[:, 1].tolist() == [1, 1, 0]  # suffix of the lane id (internal lane ":J1_0_1" -> 1)
    roads = w.road[:, 1].tolist()
    assert len(set(roads)) == 3  # main1, :J1_0 and main2 are three roads: no lane change is counted
    assert read_trajectories(p, "fcd").n_rows == log.n_rows


@pytest.mark.parametrize("edit, line, col, message", [
    (lambda s: s.replace('<timestep time="0.20">', '<timestep time="0.20"'), 13, 9, "malformed XML: not well-formed"),
    (lambda s: s.replace('x="12.50"', 'x="twelve"'), 9, 9, "attribute x='twelve' is not a number"),
    (lambda s: s.replace(' speed="30.00" pos="3.50"', ' pos="3.50"'), 13, 9, "lacks the attribute 'speed'"),
    (lambda s: s.replace('lane="main1_0" slope="0.00"/>\n        <vehicle id="h1" x="30.00"', 'lane="main1" slope="0.00"/>\n        <vehicle id="h1" x="30.00"'), 4, 9,
     "lane 'main1' does not end in '_<index>'"),
    (lambda s: s.replace('<timestep time="0.10">', '<timestep>'), 8, 5, "lacks the attribute 'time'"),
    (lambda s: s.replace("fcd-export", "netstate"), 1, None, "root element is <netstate>"),
    (lambda s: s.replace('id="h1" x="33.00"', 'id="h0" x="33.00"'), 10, 9, "second, different row for step 1 and id 'h0' \\(first at line 9\\)"),
])
def test_read_fcd_malformed(tmp_path, edit, line, col, message):
    p = tmp_path / "bad.xml"
    p.write_text(edit(FCD))
    with pytest.raises(TrajectoryFormatError, match=message) as exc:
        read_fcd(p)
    assert exc.value.line == line
    if col is not None:
        assert exc.value.column == col and str(exc.value).startswith(f"{p}:{line}:{col}: ")
    assert "\n" not in str(exc.value)


def test_read_fcd_empty_file(tmp_path):
    p = tmp_path / "empty.xml"
    p.write_text("")
    with pytest.raises(TrajectoryFormatError, match="malformed XML|empty"):
        read_fcd(p)


# --------------------------------------------------------------------------------------------------
# NGSIM

NGSIM_HEADER = ("Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,"
                "v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,"
                "Space_Headway,Time_Headway,Location")


def ngsim_row(vid, frame, x_ft, y_ft, v_fts, lane, location="us-101", sep=","):
    fields = [vid, frame, 500, 1118846980200 + 100 * frame, x_ft, y_ft, 6042840.0, 2133117.0, 14.5, 4.9, 2, v_fts,
              0.0, lane, "", "", "", "", "", "", 0, 0, 0.0, 0.0, location]
    return sep.join(str(f) for f in fields)


def test_read_ngsim_csv_converts_feet(tmp_path):
    p = tmp_path / "ngsim.csv"
    p.write_text("\n".join([NGSIM_HEADER] + [ngsim_row(7, 100 + k, 6.0, 100.0 + 3.3 * k, 33.0, 2) for k in range(5)]
                           + [ngsim_row(9, 102, 18.0, 120.0, 40.0, 3)]) + "\n")
    log = read_ngsim(p)
    assert log.ids == ("7", "9") and log.dt == 0.1
    w = log.to_window()
    assert w.frames.tolist() == list(range(100, 105))
    assert w.xy[0, 0].tolist() == pytest.approx([6.0 * FEET, 100.0 * FEET])
    assert w.speed[0, 0] == pytest.approx(33.0 * FEET) and w.lane[0, 0] == 2
    assert w.present[:, 1].tolist() == [False, False, True, False, False]


def test_read_ngsim_original_text_without_header(tmp_path):
    p = tmp_path / "trajectories-0750am-0805am.txt"
    rows = [" ".join(ngsim_row(3, 10 + k, 5.5, 50.0 + k, 30.0, 1).split(",")[:14] + ["0", "0", "0.0", "0.0"])
            for k in range(3)]
    p.write_text("\n".join(rows) + "\n")
    w = read_ngsim(p).to_window()
    assert w.xy[:, 0, 1].tolist() == pytest.approx([(50.0 + k) * FEET for k in range(3)])


def test_read_ngsim_several_locations(tmp_path):
    p = tmp_path / "ngsim.csv"
    p.write_text("\n".join([NGSIM_HEADER, ngsim_row(1, 1, 0, 0, 10, 1, "us-101"), ngsim_row(1, 1, 0, 0, 10, 1, "i-80")])
                 + "\n")
    with pytest.raises(TrajectoryFormatError, match="several locations \\(i-80, us-101\\); choose one"):
        read_ngsim(p)
    assert read_ngsim(p, location="I-80").n_rows == 1


@pytest.mark.parametrize("row, line, message", [
    (ngsim_row(1, 1, "x", 0, 10, 1), 3, "column 'Local_X': cannot parse 'x'"),
    (",".join(ngsim_row(1, 1, 0, 0, 10, 1).split(",")[:5]), 3, "expected 25 fields, found 5"),
    (ngsim_row(1, 1, 0, 0, 10, 1.5), 3, "column 'Lane_ID': '1.5' is not an integer"),
])
def test_read_ngsim_malformed(tmp_path, row, line, message):
    p = tmp_path / "ngsim.csv"
    p.write_text("\n".join([NGSIM_HEADER, ngsim_row(1, 0, 0, 0, 10, 1), row]) + "\n")
    with pytest.raises(TrajectoryFormatError, match=message) as exc:
        read_ngsim(p)
    assert exc.value.line == line


def test_read_trajectories_rejects_unknown_kind(tmp_path):
    with pytest.raises(ValueError, match="unknown trajectory file kind 'csv'"):
        read_trajectories(tmp_path / "x", "csv")


# --------------------------------------------------------------------------------------------------
# score_file


def test_score_file_json_shape(tmp_path):
    p = write_log(tmp_path / "trajectories.csv", highway_rows(80) + [log_row(0, "blip", 500.0, 0.0, 20.0, 0)])
    out = score_file(p, kind="log", window_s=5.0, params=CMetricParams(definition="paper"))
    assert list(out) == ["blip", "ego", "h1", "h2"]
    json.dumps(out)  # serialisable as is
    for vid in ("ego", "h1", "h2"):
        entry = out[vid]
        assert set(entry) == {"cmetric", "theta", "class", "confidence", "windows", "parts", "indicators"}
        assert entry["windows"] == 4 and 3.0 <= entry["cmetric"] <= 8.0
        assert set(entry["parts"]) == set(STYLES)
        assert set(entry["parts"]["overtaking"]) == {"likelihood", "intensity"}
        assert entry["class"] in ("very conservative", "conservative", "aggressive", "very aggressive")
    assert out["h2"]["cmetric"] > out["h1"]["cmetric"]  # h2 passes the others at +7 m/s
    assert out["blip"] == {"cmetric": None, "theta": 0.0, "class": "neutral", "confidence": 0.0, "windows": 0,
                           "parts": {}, "indicators": {}}
