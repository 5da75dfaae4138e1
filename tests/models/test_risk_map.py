"""The zeta -> theta map: fit on synthetic data, classes, clamping, JSON round trip, the shipped default."""

from __future__ import annotations

import json

import numpy as np
import pytest

from riskgame.models.risk_map import (CLASS_NAMES, RiskMap, default_risk_map, fit_risk_map, load_risk_map)


@pytest.fixture
def rng():
    return np.random.default_rng(2022)


@pytest.fixture
def synthetic(rng):
    """Four groups of drivers on theta = 3.65 - 0.76 zeta with noise 0.1."""
    zeta = np.concatenate([rng.normal(c, 0.2, 30) for c in (3.5, 4.6, 5.9, 7.3)])
    theta = 3.65 - 0.76 * zeta + rng.normal(0, 0.1, zeta.size)
    return zeta, theta


def test_fit_recovers_slope_and_intercept(synthetic):
    zeta, theta = synthetic
    m = fit_risk_map(zeta, theta, {"seeds": list(range(8))}, command="pytest")
    # 120 points, noise 0.1 over a zeta spread of ~1.5: the standard errors are ~0.005 and ~0.03
    assert m.beta1 == pytest.approx(-0.76, abs=0.03)
    assert m.beta0 == pytest.approx(3.65, abs=0.15)
    assert m.r2 > 0.98
    exact = fit_risk_map(zeta, 3.65 - 0.76 * zeta, None)
    assert exact.beta1 == pytest.approx(-0.76, abs=1e-12) and exact.beta0 == pytest.approx(3.65, abs=1e-12)
    assert exact.r2 == pytest.approx(1.0)


@pytest.mark.parametrize("features", ["zeta", "zeta_theta"])
def test_classes_are_ordered_by_zeta(synthetic, features):
    zeta, theta = synthetic
    m = fit_risk_map(zeta, theta, None, features=features)
    assert m.classes == CLASS_NAMES
    assert list(m.thresholds) == sorted(m.thresholds)
    centre_z = [c[0] for c in m.centers]
    assert centre_z == sorted(centre_z)
    assert [m.classify(z) for z in centre_z] == list(CLASS_NAMES)
    assert np.allclose(m.thresholds, 0.5 * (np.array(centre_z[1:]) + centre_z[:-1]))
    # the four generating groups come back as the four classes
    for k, c in enumerate((3.5, 4.6, 5.9, 7.3)):
        assert m.classify(c) == CLASS_NAMES[k]


def test_fit_is_reproducible(synthetic):
    zeta, theta = synthetic
    a, b = (fit_risk_map(zeta, theta, None, random_state=3, n_init=4) for _ in range(2))
    assert a.thresholds == b.thresholds and a.centers == b.centers


def test_theta_is_clamped_to_the_solvable_range():
    m = RiskMap(beta1=-0.76, beta0=3.65, r2=None, theta_min=-2.0, theta_max=1.0, thresholds=(3.9, 4.8, 6.4))
    assert m.theta(4.0) == (pytest.approx(0.61), False)
    assert m.theta(2.0) == (1.0, True)  # the line says 2.13
    assert m.theta(9.0) == (-2.0, True)  # the line says -3.19
    with pytest.raises(ValueError):
        m.theta(float("nan"))


def test_classify_boundaries():
    m = RiskMap(beta1=-1.0, beta0=0.0, r2=None, theta_min=-5, theta_max=5, thresholds=(4.0, 5.0, 6.0))
    assert [m.classify(z) for z in (0.0, 3.999, 4.0, 5.5, 6.0, 100.0)] == [
        "very conservative", "very conservative", "conservative", "aggressive", "very aggressive", "very aggressive"]


def test_save_load_round_trip(tmp_path, synthetic):
    zeta, theta = synthetic
    m = fit_risk_map(zeta, theta, {"seeds": [1, 2, 3], "scenario": "highway"}, command="riskgame calibrate --seeds 3")
    path = m.save(tmp_path / "map.json")
    back = load_risk_map(path)
    assert back == m
    prov = json.loads(path.read_text())["provenance"]
    assert prov["command"] == "riskgame calibrate --seeds 3" and prov["seeds"]["seeds"] == [1, 2, 3]
    assert prov["n_points"] == zeta.size and prov["source"] == "calibration"
    assert set(prov) >= {"date", "package_version"}


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(schema="riskgame.risk_map/0"), "schema"),
    (lambda d: d.update(slope=1.0), "unknown key.*slope"),
    (lambda d: d.pop("thresholds"), "missing key.*thresholds"),
    (lambda d: d.update(thresholds=[5.0, 4.0, 6.0]), "ascending"),
    (lambda d: d.update(theta_min=9.0), "theta_min"),
])
def test_load_rejects_bad_files(tmp_path, edit, message):
    data = default_risk_map().to_json()
    edit(data)
    p = tmp_path / "map.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        load_risk_map(p)


def test_load_rejects_non_json(tmp_path):
    p = tmp_path / "map.json"
    p.write_text("{beta1: 1}")
    with pytest.raises(ValueError, match=r"map.json:1:2: not JSON"):
        load_risk_map(p)


def test_fit_needs_enough_distinct_points():
    with pytest.raises(ValueError, match="at least 4 distinct"):
        fit_risk_map([4.0, 4.0, 5.0, 6.0], [0.0, 0.1, -0.5, -1.0], None)
    with pytest.raises(ValueError, match="same length"):
        fit_risk_map([4.0, 5.0], [0.0], None)


def _paper_prior():
    from importlib import resources

    return load_risk_map(resources.files("riskgame.models").joinpath("data/risk_map_paper_prior.json"))


def test_paper_prior_ships_beside_the_calibrated_map():
    m = _paper_prior()
    assert m.beta1 == -0.76 and m.beta0 == 3.65 and m.r2 is None
    assert m.provenance["source"] == "paper prior, not yet calibrated"
    assert m.classify(3.0) == "very conservative" and m.classify(8.0) == "very aggressive"
    assert m.theta(3.0)[0] > 0 > m.theta(8.0)[0]  # theta falls as zeta rises (DESIGN claim 1)
    assert m.theta(8.0) == (pytest.approx(3.65 - 0.76 * 8.0), False)


def test_default_map_is_a_calibration_with_provenance():
    m = default_risk_map()
    p = m.provenance
    assert p["source"] == "population calibration" and p["command"].startswith("riskgame calibrate --source population")
    assert m.cmetric_definition == "driver" and m.beta1 < 0
    assert p["n_points"] > 0 and p["seeds"]["train_seeds"] and p["package_version"]
    assert m.r2 is not None and 0.0 <= m.r2 <= 1.0
    assert len(m.thresholds) == len(m.classes) - 1
    for z in (3.0, 4.0, 8.0):  # predicts for any zeta, within the solvable range
        theta, _ = m.theta(z)
        assert m.theta_min <= theta <= m.theta_max and m.classify(z) in m.classes