"""``make bench``: every benchmark, one after the other, results in ``benchmarks/results/``."""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = ("bench_riccati", "bench_loop", "bench_bridge", "bench_cmetric", "bench_multi_ego")


def main(argv: list[str]) -> int:
    names = argv or BENCHMARKS
    for name in names:
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
        except ModuleNotFoundError as exc:
            print(f"== {name}: not available ({exc})")
            continue
        print(f"\n== {name}")
        mod.main([])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
