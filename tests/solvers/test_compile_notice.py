"""The one-line notice while numba compiles (``solvers/_compile_notice.py``): printed when the cache
is cold, not when it is warm, once per process. Real numba compilations in fresh processes with
their own ``NUMBA_CACHE_DIR``."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from riskgame.solvers._compile_notice import NOTICE

PREFIX = NOTICE.split("{")[0]  # the line up to the cache folder

PROBE = textwrap.dedent('''
    from numba import njit

    @njit(cache=True)
    def f(x):
        return 2.0 * x

    @njit(cache=True)
    def g(x):
        return f(x) + 1.0
''')


def _run(code: str, cache, path=None) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    if path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(path), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)


def test_notice_once_on_a_cold_cache_and_none_on_a_warm_one(tmp_path):
    (tmp_path / "probe_kernels.py").write_text(PROBE)
    code = ("import riskgame.solvers._compile_notice as c; c.arm('probe_kernels'); import probe_kernels as p; "
            "print(p.g(1.0), p.f(2.0))")
    cold = _run(code, tmp_path / "cache", tmp_path)
    assert cold.returncode == 0, cold.stderr
    assert cold.stdout.split() == ["3.0", "4.0"]
    lines = [line for line in cold.stderr.splitlines() if line.startswith(PREFIX)]
    assert lines == [NOTICE.format(cache=tmp_path / "cache")], cold.stderr  # two functions compiled, one line
    warm = _run(code, tmp_path / "cache", tmp_path)
    assert warm.returncode == 0, warm.stderr
    assert PREFIX not in warm.stderr


def test_no_notice_for_another_module(tmp_path):
    (tmp_path / "probe_kernels.py").write_text(PROBE)
    code = "import riskgame.solvers._compile_notice as c; c.arm('elsewhere'); import probe_kernels as p; p.g(1.0)"
    out = _run(code, tmp_path / "cache", tmp_path)
    assert out.returncode == 0, out.stderr
    assert PREFIX not in out.stderr


def test_importing_the_solvers_does_not_import_numba(tmp_path):
    out = _run("import sys, riskgame.solvers.lq_game; print('numba' in sys.modules)", tmp_path / "cache")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_the_solver_kernels_announce_their_compilation(tmp_path):
    """The real kernels: a fresh cache compiles them (about 40 s) with the notice; the second run loads them."""
    code = "from riskgame.solvers.riccati import warm_up; warm_up()"
    cold = _run(code, tmp_path / "cache")
    assert cold.returncode == 0, cold.stderr
    assert [line for line in cold.stderr.splitlines() if line.startswith(PREFIX)] == \
        [NOTICE.format(cache=tmp_path / "cache")]
    warm = _run(code, tmp_path / "cache")
    assert warm.returncode == 0, warm.stderr
    assert PREFIX not in warm.stderr
