"""Planner settings from TOML: round trip of the defaults, errors that name the key."""

import subprocess
import sys

import pytest

from riskgame.planner.config import ConfigError, apply_settings, defaults_toml, load_config
from riskgame.planner.core import PlannerConfig


def test_defaults_round_trip(tmp_path):
    f = tmp_path / "planner.toml"
    f.write_text(defaults_toml())
    assert load_config(f) == PlannerConfig()


def test_values_apply_nested_and_coerce(tmp_path):
    f = tmp_path / "planner.toml"
    f.write_text("horizon = 20\nradius_m = 60\n[weights]\nspeed = 2\n[ileq]\nmax_iter = 10\n")
    cfg = load_config(f)
    assert (cfg.horizon, cfg.radius_m, cfg.weights.speed, cfg.ileq.max_iter) == (20, 60.0, 2.0, 10)
    assert isinstance(cfg.radius_m, float)
    assert cfg.weights.lane == PlannerConfig().weights.lane  # untouched keys keep their default
    assert load_config(f, base=PlannerConfig(theta_ego=1.0)).theta_ego == 1.0


@pytest.mark.parametrize("data,key", [
    ({"horizn": 3}, "'horizn'"),
    ({"weights": {"sped": 1.0}}, "'weights.sped'"),
    ({"horizon": 2.5}, "horizon: expected int"),
    ({"radius_m": "far"}, "radius_m: expected float"),
    ({"weights": 3}, "weights: expected a table"),
    ({"ileq": {"tol": float("nan")}}, "ileq.tol: must be finite"),
])
def test_errors_name_the_key(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("(", r"\(")):
        apply_settings(PlannerConfig(), data)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("horizon = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_cli_config_and_serve_reject_unknown_key(tmp_path):
    out = subprocess.run([sys.executable, "-m", "riskgame.service.cli", "config", "--defaults"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "[weights]" in out.stdout
    bad = tmp_path / "planner.toml"
    bad.write_text("[weights]\nspeeed = 1.0\n")
    out = subprocess.run([sys.executable, "-m", "riskgame.service.cli", "serve", "--config", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "weights.speeed" in out.stderr and "Traceback" not in out.stderr
