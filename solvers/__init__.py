"""riskgame.solvers: the LQ/LEQ game carriers, the Riccati core, the iterative LEQ game and the
CasADi best-response verifier.

The compiled kernels (numba) are cached in the user's cache directory
(``$XDG_CACHE_HOME/riskgame/numba``, default ``~/.cache/riskgame/numba``), not in the source tree;
``NUMBA_CACHE_DIR`` set in the environment wins. While a cold cache compiles them (the first run,
about 40 s) one line on stderr says so (``solvers/_compile_notice.py``).
"""

import os as _os
from pathlib import Path as _Path

_os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    str(_Path(_os.environ.get("XDG_CACHE_HOME") or _Path.home() / ".cache") / "riskgame" / "numba"),
)

from . import _compile_notice

_compile_notice.arm()  # one line on stderr while a cold cache compiles the kernels (not numba's import)
_compile_notice.arm("riskgame.models._cost_kernels")  # the cost models' kernels (the same one line)
