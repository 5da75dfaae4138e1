"""The Python API: ``import riskgame`` is light, exposes the entry points, has a version, and
``python -m riskgame`` is the command."""

import subprocess
import sys

import riskgame


def test_import_is_light_and_lists_entry_points():
    code = "import sys, riskgame; print(sorted(m for m in ('zenoh', 'casadi', 'libsumo', 'matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd="/")
    assert out.returncode == 0 and out.stdout.strip() == "[]"
    assert riskgame.__version__ and riskgame.__version__ != "0+unknown"
    for name in riskgame.__all__:
        assert getattr(riskgame, name) is not None
    assert riskgame.PlannerConfig().horizon >= 1


def test_unknown_attribute_is_an_attribute_error():
    try:
        riskgame.no_such_thing  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("expected AttributeError")


def test_python_dash_m_riskgame():
    out = subprocess.run([sys.executable, "-m", "riskgame", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "serve" in out.stdout
