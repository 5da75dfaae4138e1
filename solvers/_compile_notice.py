"""One line on stderr while numba compiles the solver kernels (a cold cache: the first run).

numba compiles ``solvers/_kernels.py`` (and ``models/_cost_kernels.py``, under the same one
notice) on the first call of each kernel unless its on-disk cache
(``NUMBA_CACHE_DIR``, see ``solvers/__init__.py``) holds them: about 40 s on a first run (measured on 2 idle cores), which
otherwise passes in silence. numba announces a real compilation (not a load from the cache) as a
``numba:compile`` event (``numba.core.event``, its event API); a listener prints the notice on
the first such event for a function of the watched module, once per process. With a warm cache
there is no event and no line.

The listener is installed when the kernels module is first imported (a one-shot import hook), so
importing ``riskgame.solvers`` does not import numba.
"""

from __future__ import annotations

import importlib.abc
import os
import sys

KERNELS = "riskgame.solvers._kernels"
NOTICE = "riskgame: compiling the solver kernels (first run only, about 40 s; cached in {cache})..."


def _notice() -> str:
    return NOTICE.format(cache=os.environ.get("NUMBA_CACHE_DIR", "numba's default cache"))


_listening: set[str] = set()  # the watched modules (one listener for all of them)


def install_listener(module: str = KERNELS) -> None:
    """Print :data:`NOTICE` to stderr on the first compilation of a function of ``module`` (or of
    another watched module: one notice per process)."""
    if module in _listening:
        return
    first = not _listening
    _listening.add(module)
    if not first:
        return
    from numba.core import event

    class _Notice(event.Listener):
        said = False

        def on_start(self, ev: event.Event) -> None:
            dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            func = getattr(dispatcher, "py_func", None)
            if not self.said and getattr(func, "__module__", None) in _listening:
                self.said = True
                print(_notice(), file=sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            pass

    event.register("numba:compile", _Notice())


class _OnImport(importlib.abc.MetaPathFinder):
    """Calls :func:`install_listener` when ``module`` is about to be imported, then leaves."""

    def __init__(self, module: str):
        self.module = module

    def find_spec(self, fullname, path, target=None):
        if fullname == self.module:
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            install_listener(self.module)
        return None  # the ordinary finders import it


def arm(module: str = KERNELS) -> None:
    """Install the notice for ``module`` when it is first imported (now, if it already is)."""
    if module in sys.modules:
        install_listener(module)
    elif not any(isinstance(f, _OnImport) and f.module == module for f in sys.meta_path):
        sys.meta_path.insert(0, _OnImport(module))
