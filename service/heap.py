"""The garbage collector of a live service process.

After start-up (modules, compiled kernels, the road, a started simulation), everything alive is
moved out of the collector's reach (:func:`gc.freeze`), so that a full collection walks only
what the service allocated since. Measured on this machine: a full collection in a warmed
planner process (about 125 000 tracked objects) took 60-95 ms, a stall in the middle of
whichever plan Python ran it in; after the freeze, well under 1 ms. The frozen objects are the
process's own for its whole life (modules, kernels, configuration); nothing else changes.
"""

from __future__ import annotations

import gc


def freeze_heap() -> int:
    """Collect once, then exempt every object alive from later collections; the number frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
