"""Run a list of cells on Dask (``dask.distributed``), each result cached as one JSON file.

``run_sweep(cells, cache_dir)`` returns the results in the order of ``cells`` whatever order they
finish in, so the output depends on the cells only, not on the number of workers or the scheduler.

* Engine: a ``LocalCluster`` of ``workers`` processes with one thread each (default), or an
  existing scheduler (``scheduler="tcp://host:8786"``: its workers need ``riskgame`` installed),
  or a ``client`` the caller owns. Each cell is one task, ``cells.execute(kind, params)``; a worker
  runs one cell at a time and closes its SUMO simulation before the next (``isolate=True``: every
  cell in a fresh subprocess instead).
* Cache: ``<cache_dir>/<cell key>.json`` holds the cell and its result, written atomically when the
  result arrives. A sweep first loads every cell it finds there (the stored cell must equal the
  requested one), so an interrupted sweep resumes where it stopped and two experiments sharing
  cells run them once. Non-finite numbers are stored as ``null``; a fresh result goes through the
  same JSON round trip, so a cached and a fresh result are identical.
* A failing cell does not stop the others; after all have run, ``SweepError`` lists the failures
  (the successes are cached).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from riskgame.models.json_file import write_json

from .cells import Cell, execute


class SweepError(RuntimeError):
    """Some cells failed; ``failures`` maps cell key -> error text."""

    def __init__(self, failures: dict[str, str]):
        self.failures = failures
        first = next(iter(failures.items()))
        super().__init__(f"{len(failures)} cell(s) failed; first {first[0]}: {first[1]}")


@dataclass(frozen=True)
class SweepStats:
    """What a sweep did. ``cell_wall_s``: summed run time of the cells computed now [s];
    ``computed_keys``: their keys (the others came from the cache)."""

    cells: int
    cached: int
    computed: int
    wall_s: float
    cell_wall_s: float
    workers: int
    computed_keys: frozenset = frozenset()


def clean(obj):
    """JSON-able copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def _cache_path(cache_dir: Path, cell: Cell) -> Path:
    return cache_dir / f"{cell.key}.json"


def load_cached(cache_dir: Path, cell: Cell) -> dict | None:
    """The cached result of ``cell``, or None (missing, unreadable, or another cell's)."""
    path = _cache_path(cache_dir, cell)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("cell") != cell.to_json():
        return None
    return data["result"]


def _store(cache_dir: Path, cell: Cell, result: dict) -> dict:
    result = json.loads(json.dumps(clean(result), allow_nan=False))
    path = _cache_path(cache_dir, cell)
    write_json(path, {"cell": cell.to_json(), "result": result}, sort_keys=True)
    return result


def run_sweep(cells: Sequence[Cell], cache_dir: str | os.PathLike, *, scheduler: str | None = None,
              workers: int = 2, client=None, isolate: bool = False, progress: bool = True,
              desc: str = "cells") -> tuple[list[dict], SweepStats]:
    """Results of ``cells`` (in their order) and the sweep's statistics; see the module docstring."""
    t0 = time.perf_counter()
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    pending: dict[str, Cell] = {}
    for c in cells:
        if c.key in results or c.key in pending:
            continue
        hit = load_cached(cache, c)
        if hit is not None:
            results[c.key] = hit
        else:
            pending[c.key] = c
    cached = len(results)
    cell_wall = 0.0
    n_workers = 0
    if pending:
        cell_wall, n_workers = _compute(pending, cache, results, scheduler=scheduler, workers=workers,
                                        client=client, isolate=isolate, progress=progress, desc=desc)
    stats = SweepStats(cells=len(results), cached=cached, computed=len(results) - cached,
                       wall_s=time.perf_counter() - t0, cell_wall_s=cell_wall, workers=n_workers,
                       computed_keys=frozenset(pending))
    return [results[c.key] for c in cells], stats


def _compute(pending: dict[str, Cell], cache: Path, results: dict, *, scheduler, workers, client, isolate,
             progress, desc) -> tuple[float, int]:
    from distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    cluster = own = None
    if client is None:
        if scheduler:
            client = own = Client(scheduler)
        else:
            if workers < 1:
                raise ValueError(f"workers must be at least 1, got {workers}")
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0")  # a free port: never clash with another cluster
            client = own = Client(cluster)
    failures: dict[str, str] = {}
    cell_wall = 0.0
    try:
        n_workers = len(client.scheduler_info()["workers"])
        futures = {client.submit(execute, c.kind, c.params, isolate, key=f"cell-{k}", pure=False): k
                   for k, c in pending.items()}
        with tqdm(total=len(futures), desc=desc, unit="cell", disable=not progress, file=sys.stderr) as bar:
            for fut in as_completed(futures):
                k = futures[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - reported with the cell, the sweep goes on
                    failures[k] = f"{type(exc).__name__}: {exc}"
                else:
                    cell_wall += float(res.get("wall_s") or 0.0)
                    results[k] = _store(cache, pending[k], res)
                fut.release()
                bar.update()
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()
    if failures:
        raise SweepError(failures)
    return cell_wall, n_workers
