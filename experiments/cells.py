"""A sweep's unit of work: a cell, ``(kind, params) -> metrics dict``, a pure function of its
parameters.

``Cell.key`` hashes the kind, the parameters and ``CELL_VERSION`` (bump it when a runner's
metrics change, so old cached results are not reused). ``execute(kind, params)`` runs the cell
in this process, one at a time (a lock: libsumo holds one simulation per process, so a worker with
several threads still runs one cell after another), after making sure no simulation is left
loaded; with ``isolate=True`` it runs the cell in a fresh Python subprocess instead
(``python -m riskgame.experiments.cells``, parameters on stdin, metrics on stdout).
"""

from __future__ import annotations

import hashlib
import json
import logging
import subprocess
import sys
import threading
from dataclasses import dataclass

CELL_VERSION = 2  # 2: closed-loop results carry collision attribution, SSM, headway, drivability

_LOCK = threading.Lock()


def _runners() -> dict:
    from .calibration import run_sweep_cell as run_calibration
    from .closed_loop import run_closed_loop, run_sumo_only
    from .cmetric_validation import run_cell as run_cmetric_validation
    from .exp_equilibrium import run_cell as run_equilibrium
    from .two_egos import run_two_egos

    return {"closed_loop": run_closed_loop, "sumo_only": run_sumo_only, "equilibrium": run_equilibrium,
            "two_egos": run_two_egos, "calibration": run_calibration,
            "cmetric_validation": run_cmetric_validation}


KINDS = ("closed_loop", "sumo_only", "equilibrium", "two_egos", "calibration", "cmetric_validation")


def canonical(obj) -> str:
    """The JSON text a cell is hashed by (sorted keys, no spaces)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True)
class Cell:
    """One task of a sweep. ``params`` must be JSON-able (``canonical`` checks)."""

    kind: str
    params: dict

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"cell kind must be one of {KINDS}, got {self.kind!r}")
        canonical(self.params)

    @property
    def key(self) -> str:
        """16 hex digits of the SHA-256 of the cell (kind, params, CELL_VERSION)."""
        text = canonical({"kind": self.kind, "params": self.params, "version": CELL_VERSION})
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_json(self) -> dict:
        return {"kind": self.kind, "params": self.params, "version": CELL_VERSION}


def _close_leftover_simulation() -> None:
    import libsumo

    if libsumo.simulation.isLoaded():  # a previous cell died between start and close
        libsumo.close()


def execute(kind: str, params: dict, isolate: bool = False) -> dict:
    """Run one cell and return its metrics (see the module docstring)."""
    if isolate:
        proc = subprocess.run([sys.executable, "-m", "riskgame.experiments.cells"], input=canonical(
            {"kind": kind, "params": params}), capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise RuntimeError(f"cell {kind} failed in its subprocess (status {proc.returncode}): {tail}")
        return json.loads(proc.stdout)
    run = _runners()[kind]
    bridge_log = logging.getLogger("riskgame.sumo_scenarios.bridge")
    with _LOCK:
        _close_leftover_simulation()
        level = bridge_log.level
        bridge_log.setLevel(logging.ERROR)  # collisions, fallbacks: in the metrics, not on the console
        try:
            return run(params)
        finally:
            bridge_log.setLevel(level)


def main() -> int:
    """Subprocess entry: one job on stdin, its metrics as JSON on stdout (whatever the cell itself
    prints, e.g. SUMO, goes to stderr)."""
    import os

    job = json.loads(sys.stdin.read())
    out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    res = execute(job["kind"], job["params"])
    out.write(json.dumps(res))
    out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
